"""SIGKILL of a real ``fgo-studio record`` process in the middle of an episode: every episode saved
before is intact, and recording into the same dataset resumes it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

from fgo_studio.data.store import ReplayStore

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _record(out: str, episodes: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "fgo_studio.cli", "record", "--task", "lift", "--input", "scripted",
           "--no-realtime", "--out", out, "--episodes", str(episodes)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_sigkill_mid_episode_keeps_saved_episodes_and_resumes(tmp_path):
    out = str(tmp_path / "crash.zarr")
    proc = _record(out, episodes=50)
    saved_lines = []
    try:
        for line in proc.stdout:  # the CLI prints each saved episode; kill between two saves
            if "saved episode" in line:
                saved_lines.append(line)
                if len(saved_lines) == 2:
                    time.sleep(0.4)  # well inside the next episode (each takes ~40 steps)
                    break
        assert len(saved_lines) == 2, "the recorder ended before saving two episodes"
        before = ReplayStore.open(out)
        kept = before.n_episodes
        eps = [before.get_episode(i) for i in range(kept)]
        before.close()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert kept >= 2
    with ReplayStore.open(out, mode="a") as s:  # repairs a torn tail, if the kill hit an append
        assert s.n_episodes in (kept, kept + 1)
        after = s.n_episodes
        for i, ep in enumerate(eps):
            got = s.get_episode(i)
            for k, v in ep.items():
                np.testing.assert_array_equal(got[k], v)
    proc = _record(out, episodes=1)  # continue the dataset
    text, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, text
    assert f"({after} episodes already there)" in text
    with ReplayStore.open(out) as s:
        assert s.n_episodes == after + 1
        np.testing.assert_array_equal(s.get_episode(0)["action"], eps[0]["action"])
        assert [e["index"] for e in s.attrs["teleop"]["episodes"]] == list(range(after + 1))
