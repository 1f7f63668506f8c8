"""Two gloo processes under torchrun: DDP trains, rank 0 alone logs and checkpoints, weights stay in sync."""

import json
import os
import socket
import subprocess
import sys

import pytest

from fgo_studio.checkpoint import load_checkpoint
from trainers.run_folder import read_events
from trainers.synthetic import make_synthetic_store


@pytest.mark.slow
def test_torchrun_two_gloo_processes(tmp_path):
    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=4, T=24, seed=0)
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with socket.socket() as s:  # a free port for the rendezvous
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={port}", "--master_addr=127.0.0.1",
           "-m", "fgo_studio.cli", "train", "--dataset", ds, "--out", str(run), "--policy", "fgo", "--steps", "4",
           "--batch-size", "2", "--down-dims", "8", "16", "--val-every", "2", "--ckpt-every", "2", "--log-every", "1",
           "--threads", "1", "--device", "cpu"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("trained 4 steps") == 1  # only rank 0 reports
    evs = read_events(run / "events.jsonl")
    train = [e for e in evs if e["event"] == "train"]
    assert [e["step"] for e in train] == [1, 2, 3, 4]  # one writer: no duplicated lines
    final = evs[-1]
    assert final["state"] == "finished" and len(final["param_checksums"]) == 2
    assert final["param_checksums"][0] == final["param_checksums"][1]  # gradients were all-reduced
    assert json.loads((run / "config.json").read_text())["world_size"] == 2
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ck.extra["step"] == 4 and ck.extra["world_size"] == 2
    assert {x.name for x in (run / "checkpoints").glob("*.pt")} == {"step_0000002.pt", "step_0000004.pt", "latest.pt", "best.pt"}
