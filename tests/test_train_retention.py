"""Checkpoint retention: the newest N step files stay, and so do the files latest.pt and best.pt name."""

from __future__ import annotations

import os


def test_prune_keeps_newest_latest_and_best(tmp_path):
    from trainers.train.retention import prune_checkpoints, step_files

    for s in (100, 200, 300, 400, 500):
        (tmp_path / f"step_{s:07d}.pt").write_bytes(b"x" * s)
    os.link(tmp_path / "step_0000500.pt", tmp_path / "latest.pt")
    os.link(tmp_path / "step_0000200.pt", tmp_path / "best.pt")  # an early best survives
    removed = prune_checkpoints(tmp_path, keep=2)
    assert sorted(p.name for p in removed) == ["step_0000100.pt", "step_0000300.pt"]
    assert [p.name for p in step_files(tmp_path)] == ["step_0000200.pt", "step_0000400.pt", "step_0000500.pt"]
    assert (tmp_path / "best.pt").read_bytes() == b"x" * 200 and (tmp_path / "latest.pt").stat().st_nlink == 2
    assert prune_checkpoints(tmp_path, keep=0) == [] and len(step_files(tmp_path)) == 3  # 0 = keep all
