"""Checkpoint retention: a run folder keeps ``latest.pt``, ``best.pt`` and the newest few
``step_XXXXXXX.pt`` files, and deletes the older step files.

``latest.pt`` and ``best.pt`` are hard links to step files (``trainers.train.loop``), so the step
files they name are kept whatever their age (deleting one would only drop a name, not free its
disk, and the listing would lose the step it came from). A cpu-small checkpoint holds the weights,
the EMA weights and AdamW's two moments, about 4× the parameters (~90 MB at cpu-small); a run
that wrote 7–10 of them took about 0.7 GB (issue #27).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["prune_checkpoints", "step_files"]


def step_files(ckpt_dir: str | os.PathLike) -> list[Path]:
    """The ``step_XXXXXXX.pt`` files of ``ckpt_dir``, oldest step first."""
    return sorted(Path(ckpt_dir).glob("step_[0-9]*.pt"))


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def prune_checkpoints(ckpt_dir: str | os.PathLike, keep: int) -> list[Path]:
    """Delete all but the newest ``keep`` step files, sparing those ``latest.pt``/``best.pt`` name.

    Args:
        ckpt_dir: a run folder's ``checkpoints/``.
        keep: step files to keep besides latest and best (``0`` = keep every file: no pruning).

    Returns:
        The deleted paths.
    """
    if keep <= 0:
        return []
    d = Path(ckpt_dir)
    files = step_files(d)
    links = [p for p in (d / "latest.pt", d / "best.pt") if p.exists()]
    removed = []
    for f in files[:-keep]:
        if any(_same(f, link) for link in links):
            continue
        try:
            f.unlink()
            removed.append(f)
        except FileNotFoundError:
            pass
    if removed:
        log.debug("retention: removed %s", [p.name for p in removed])
    return removed
