"""SIGKILL in the middle of store appends (real subprocess): the store always opens with a
consistent prefix of intact episodes, and appending resumes it."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import zarr

from fgo_studio.data.store import ReplayStore
from _data_helpers import synthetic_episode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

WRITER = textwrap.dedent(
    """
    import os, sys
    sys.path.insert(0, {tests!r})
    from fgo_studio.data.store import ReplayStore
    from _data_helpers import ATTRS, synthetic_episode
    path, total = sys.argv[1], int(sys.argv[2])
    s = ReplayStore.open(path, "a") if os.path.exists(path) else ReplayStore.create(path, ATTRS)
    print("ready", flush=True)
    while s.n_episodes < total:
        i = s.n_episodes
        s.append_episode(synthetic_episode(i, 3 + (i * 7) % 11, points=512))
    """
)


def _length(i: int) -> int:
    return 3 + (i * 7) % 11


def _check_prefix(path: str) -> int:
    r = ReplayStore.open(path)
    for i in range(r.n_episodes):
        ep = r.get_episode(i)
        want = synthetic_episode(i, _length(i), points=512)
        for k in want:
            np.testing.assert_array_equal(ep[k], want[k])
    return r.n_episodes


def test_sigkill_during_appends_keeps_a_consistent_prefix(tmp_path):
    path = str(tmp_path / "crash.zarr")
    script = tmp_path / "writer.py"
    script.write_text(WRITER.format(tests=os.path.join(ROOT, "tests")))
    rng = random.Random(1234)
    total, seen, kills, torn = 150, [], 0, 0
    for _ in range(12):
        proc = subprocess.Popen([sys.executable, str(script), path, str(total)], stdout=subprocess.PIPE, cwd=ROOT)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.1))
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
        raw = zarr.open(path, "r")
        if "action" in raw["data"]:
            torn += raw["data"]["action"].shape[0] != (raw["meta"]["episode_ends"][-1:].tolist() or [0])[0] or raw["meta"]["episode_ends"].shape[0] != raw.attrs["n_episodes"]
        n = _check_prefix(path)  # read-only open sees only committed, intact episodes
        seen.append(n)
        if n == total:
            break
    assert kills >= 6, f"the writer finished too fast to be killed: {seen}"
    assert seen == sorted(seen)
    print(f"kills={kills} torn={torn} committed={seen}")
    assert torn >= 2, "no kill landed inside an append; the test did not exercise a torn store"
    # Resume to completion, then the DP3 view is consistent too.
    subprocess.run([sys.executable, str(script), path, str(total)], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    assert _check_prefix(path) == total
    root = zarr.open(path, "r")
    ends = root["meta"]["episode_ends"][:]
    assert ends.tolist() == np.cumsum([_length(i) for i in range(total)]).tolist()
    assert all(root["data"][k].shape[0] == ends[-1] for k in root["data"])
    leftovers = [f for d, _, fs in os.walk(path) for f in fs if f.endswith(".partial")]
    assert leftovers == []
