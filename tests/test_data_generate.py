"""generate: resumable and deterministic per episode; SIGKILL of the real CLI keeps finished episodes."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr

from fgo_studio.data.generate import episode_seed, generate_dataset
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import ConfigError, DatasetError

ENV = {**os.environ, "MUJOCO_GL": "egl"}


def _same(a: ReplayStore, b: ReplayStore, n: int) -> None:
    for i in range(n):
        ea, eb = a.get_episode(i), b.get_episode(i)
        assert ea.keys() == eb.keys()
        for k in ea:
            np.testing.assert_array_equal(ea[k], eb[k], err_msg=f"episode {i} key {k}")


def test_resume_gives_the_same_data_as_one_run(tmp_path):
    one = generate_dataset("lift", 2, noise="human", seed=5, out=tmp_path / "one.zarr", obs_mode="lowdim", progress=False)
    assert one["n_episodes"] == 2 and one["new_episodes"] == 2
    generate_dataset("lift", 1, noise="human", seed=5, out=tmp_path / "two.zarr", obs_mode="lowdim", progress=False)
    r = generate_dataset("lift", 2, noise="human", seed=5, out=tmp_path / "two.zarr", obs_mode="lowdim", progress=False)
    assert r["new_episodes"] == 1
    a, b = ReplayStore.open(tmp_path / "one.zarr"), ReplayStore.open(tmp_path / "two.zarr")
    assert a.keys() == ["action", "action_delta", "agent_pos", "joint_pos", "object_state", "sim_state", "timestamp"]
    _same(a, b, 2)
    assert a.attrs["noise"]["kind"] == "human" and a.attrs["noise"]["jitter_pos_m"] > 0
    assert a.attrs["source"] == "scripted" and a.attrs["control_rate"] == 20.0
    gen = a.attrs["generation"]
    assert len(gen["episode_seeds"]) == 2 and gen["episode_seeds"][0] in [episode_seed(5, 0, k) for k in range(10)]
    # Actions move the arm: the lift goes up by several centimetres.
    z = a.get_episode(0)["action"][:, 2]
    assert z.max() - z.min() > 0.03
    # Nothing to do when complete; other settings refuse to resume.
    assert generate_dataset("lift", 2, noise="human", seed=5, out=tmp_path / "one.zarr", obs_mode="lowdim", progress=False)["new_episodes"] == 0
    with pytest.raises(DatasetError, match="cannot resume"):
        generate_dataset("lift", 3, noise="none", seed=5, out=tmp_path / "one.zarr", obs_mode="lowdim", progress=False)
    with pytest.raises(DatasetError, match="cannot resume"):  # the default is point clouds: not the same settings
        generate_dataset("lift", 3, noise="human", seed=5, out=tmp_path / "one.zarr", progress=False)
    with pytest.raises(ConfigError, match="available"):
        generate_dataset("nope", 1, out=tmp_path / "x.zarr", progress=False)


def test_sigkill_during_generate_then_resume(tmp_path):
    out = str(tmp_path / "killed.zarr")
    # 6 episodes of about 0.5-1.3 s each: after the first commits, the rest take far longer than the
    # longest random delay below, so the kill always lands mid-run, even on an idle machine.
    cmd = [sys.executable, "-m", "fgo_studio.cli", "generate", "--task", "lift", "--episodes", "6", "--obs", "none",
           "--seed", "7", "--out", out, "--no-progress"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # Wait until the first episode is committed, then kill at a random moment of the next ones.
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(os.path.join(out, ".zattrs")) and zarr.open(out, "r").attrs.get("n_episodes", 0) >= 1:
            break
        time.sleep(0.05)
    delay = random.Random().uniform(0.0, 1.0)
    time.sleep(delay)
    assert proc.poll() is None, "generate finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed = ReplayStore.open(out)
    n = killed.n_episodes
    assert 1 <= n < 6, f"killed after {delay:.2f} s with {n} episodes"
    prefix = [killed.get_episode(i) for i in range(n)]
    for ep in prefix:
        T = len(ep["action"])
        assert ep["sim_state"].shape == (T, 32) and ep["action"].shape == (T, 10) and np.isclose(ep["timestamp"][-1], (T - 1) / 20)
    # Resume with the same command: it completes, and the finished episodes are untouched.
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "6 episodes" in done.stdout
    s = ReplayStore.open(out)
    assert s.n_episodes == 6
    for i, ep in enumerate(prefix):
        for k, v in ep.items():
            np.testing.assert_array_equal(s.get_episode(i)[k], v)
    root = zarr.open(out, "r")
    assert all(root["data"][k].shape[0] == root["meta"]["episode_ends"][-1] for k in root["data"])
    assert len(s.attrs["generation"]["episode_seeds"]) == 6
