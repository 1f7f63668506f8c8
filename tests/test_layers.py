"""scripts/check_layers.py: the repository's imports point one way, and an upward import fails it."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "check_layers.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    return root


def test_the_repository_passes():
    r = _run()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "OK (4 packages" in r.stdout


def test_allowed_imports_pass(tmp_path):
    _tree(tmp_path, {
        "fgo_studio/__init__.py": "import os\nfrom fgo_studio import errors\n",
        "fgo_studio/errors.py": "",
        "recorders/a.py": "from fgo_studio.errors import x\nfrom . import b\n",
        "trainers/a.py": "import fgo_studio.errors\nfrom .b import c\n",
        "viewers/a.py": "import recorders.a, trainers.a\nfrom fgo_studio import errors\n",
    })
    r = _run(str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr


def test_an_upward_import_fails_naming_the_file_and_line(tmp_path):
    _tree(tmp_path, {
        "fgo_studio/__init__.py": "",
        "fgo_studio/data/store.py": """\
            import os


            def helper():
                from viewers.studio.app import App  # function level counts too
                return App
            """,
        "recorders/session.py": "import importlib\nm = importlib.import_module('trainers.jobs.manager')\n",
        "trainers/jobs/worker.py": "from recorders import session\n",
        "viewers/studio/app.py": "from trainers.jobs.manager import manager as jobs\n",  # allowed
    })
    r = _run(str(tmp_path))
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert any(line.startswith("fgo_studio/data/store.py:5: fgo_studio may not import viewers.studio.app") for line in lines), lines
    assert any(line.startswith("recorders/session.py:2: recorders may not import trainers.jobs.manager") for line in lines), lines
    assert any(line.startswith("trainers/jobs/worker.py:1: trainers may not import recorders") for line in lines), lines
    assert not any(line.startswith("viewers/") for line in lines), lines
    assert len(lines) == 3, lines


def test_relative_imports_are_resolved(tmp_path):
    # Relative imports resolve against the file's package: ``from ...x`` in fgo_studio/a/b/c.py is
    # fgo_studio.x, and ``from .recorders`` in trainers/__init__.py is trainers.recorders, not recorders.
    _tree(tmp_path, {
        "fgo_studio/__init__.py": "",
        "fgo_studio/a/__init__.py": "from . import b\n",
        "fgo_studio/a/b/__init__.py": "",
        "fgo_studio/a/b/c.py": "from ...x import y\nfrom .. import b\n",
        "trainers/__init__.py": "from .recorders import z\n",  # trainers.recorders: its own subpackage
    })
    r = _run(str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_file_that_does_not_parse_fails(tmp_path):
    _tree(tmp_path, {"viewers/broken.py": "def f(:\n"})
    r = _run(str(tmp_path))
    assert r.returncode == 1 and "viewers/broken.py:1" in r.stdout, r.stdout + r.stderr
