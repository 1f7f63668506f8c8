"""The data CLI through the real front door (subprocesses): info, JSON line, clear errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from fgo_studio.data.store import ReplayStore
from _data_helpers import ATTRS, synthetic_episode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fgo_studio.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_dataset_info_json(tmp_path):
    p = tmp_path / "d.zarr"
    with ReplayStore.create(p, ATTRS) as s:
        s.append_episode(synthetic_episode(0, 5))
        s.append_episode(synthetic_episode(1, 7))
    r = _cli("dataset", "info", str(p), "--json")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    d = json.loads(lines[-1])
    assert d["n_episodes"] == 2 and d["n_steps"] == 12 and d["task"] == "lift" and d["noise"] == "none"
    assert d["keys"]["point_cloud_front"] == {"shape": [8, 3], "dtype": "float32"}
    assert d["episode_length"] == {"min": 5, "max": 7, "mean": 6.0}
    assert any("episodes" in line and "2" in line for line in lines[:-1])  # the human table


def test_bad_path_and_corrupt_dataset_give_one_line_errors(tmp_path):
    r = _cli("dataset", "info", str(tmp_path / "missing.zarr"))
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr
    p = tmp_path / "d.zarr"
    with ReplayStore.create(p, ATTRS) as s:
        s.append_episode(synthetic_episode(0, 5))
    (p / "meta" / "episode_ends" / ".zarray").write_text("{broken")
    r = _cli("dataset", "render", str(p))
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(p) in r.stderr
    r = _cli("dataset", "import-robosuite", str(tmp_path / "none.hdf5"), str(tmp_path / "o.zarr"))
    assert r.returncode == 2 and "no robosuite demo file" in r.stderr
