"""SIGKILL a real training process while it writes checkpoints: latest.pt still loads, and resume works."""

import os
import random
import signal
import subprocess
import sys
import time

from fgo_studio.checkpoint import load_checkpoint
from trainers.synthetic import make_synthetic_store


def test_sigkill_during_checkpoint_writes_leaves_loadable_latest(tmp_path):
    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=1)
    run = tmp_path / "run"
    latest = run / "checkpoints" / "latest.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    cmd = [sys.executable, "-m", "fgo_studio.cli", "train", "--dataset", ds, "--out", str(run), "--policy", "fgo",
           "--steps", "100000", "--batch-size", "2", "--down-dims", "8", "16", "--ckpt-every", "1", "--val-every", "0",
           "--log-every", "1", "--threads", "1", "--device", "cpu", "--resume"]
    rng = random.Random(0)
    steps = []
    for round_ in range(3):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 120
        start_mtime = latest.stat().st_mtime_ns if latest.exists() else 0
        while time.monotonic() < deadline:  # wait until this process has written a checkpoint
            if latest.exists() and latest.stat().st_mtime_ns != start_mtime:
                break
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.6))  # a random moment, most likely inside a checkpoint write
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
        ck = load_checkpoint(latest)  # must never be torn
        steps.append(ck.extra["step"])
        assert ck.config.policy == "fgo"
    assert steps[0] >= 1 and steps[1] > steps[0] and steps[2] > steps[1]  # each restart resumed
    leftovers = [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]
    for name in leftovers:  # a killed writer may leave its temp file, never a half 'latest.pt'
        assert name.endswith((".tmp", ".link")), leftovers
