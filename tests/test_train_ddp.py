"""Two gloo processes under torchrun: DDP trains, rank 0 alone logs and checkpoints, weights stay in sync."""

import json
import os
import signal
import socket
import subprocess
import sys

import pytest

from fgo_studio.checkpoint import load_checkpoint
from trainers.run_folder import read_events
from trainers.synthetic import make_synthetic_store


def _run_bounded(cmd: list[str], env: dict, timeout: float) -> tuple[int, str, str]:
    """Run ``cmd`` in its own session; on timeout kill the whole group (torchrun *and* its ranks).

    ``subprocess.run(capture_output=True, timeout=...)`` only kills torchrun: a rank left behind
    keeps the pipes open, and the test would wait on them for ever.
    """
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        pytest.fail(f"torchrun did not finish within {timeout} s\n--- stdout\n{out[-2000:]}\n--- stderr\n{err[-4000:]}")
    return p.returncode, out, err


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
    rc, out, err = _run_bounded(cmd, env, timeout=150)
    assert rc == 0, err[-3000:]
    assert out.count("trained 4 steps") == 1  # only rank 0 reports
    assert "did not return within" not in err  # teardown finished by itself, not by its watchdog
    evs = read_events(run / "events.jsonl")
    train = [e for e in evs if e["event"] == "train"]
    assert [e["step"] for e in train] == [1, 2, 3, 4]  # one writer: no duplicated lines
    final = evs[-1]
    assert final["state"] == "finished" and len(final["param_checksums"]) == 2
    assert final["param_checksums"][0] == final["param_checksums"][1]  # gradients were all-reduced
    assert json.loads((run / "config.json").read_text())["world_size"] == 2
    ck = load_checkpoint(run / "checkpoints" / "latest.pt")
    assert ck.extra["step"] == 4 and ck.extra["world_size"] == 2
    assert {x.name for x in (run / "checkpoints").glob("*.pt")} == {"step_0000002.pt", "step_0000004.pt", "latest.pt", "best.pt",
                                                                 "latest.weights.pt", "best.weights.pt"}


@pytest.mark.slow
def test_ddp_train_job_cancels_cleanly(tmp_path):
    import time

    from trainers.jobs.manager import JobManager

    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=4, T=24, seed=0)
    jm = JobManager(tmp_path / "runs")
    config = dict(dataset=ds, policy="fgo", steps=100000, batch_size=2, down_dims=[8, 16], val_every=0, ckpt_every=0,
                  log_every=1, threads=1, device="cpu")
    jm.submit("train", {"config": config, "nproc": 2, "env": {"OMP_NUM_THREADS": "1"}}, name="ddp")
    events = tmp_path / "runs" / "ddp" / "events.jsonl"
    deadline = time.monotonic() + 150
    while len(read_events(events, "train")) < 2:
        assert time.monotonic() < deadline and jm.get("ddp").state == "running", (tmp_path / "runs" / "ddp" / "worker.log").read_text()[-3000:]
        time.sleep(0.2)
    jm.cancel("ddp")
    rec = jm.wait("ddp", timeout=120)
    assert rec.state == "cancelled", (tmp_path / "runs" / "ddp" / "worker.log").read_text()[-3000:]
    last = read_events(events, "status")[-1]
    assert last["state"] == "cancelled" and last["param_checksums"][0] == last["param_checksums"][1]
    ck = load_checkpoint(tmp_path / "runs" / "ddp" / "checkpoints" / "latest.pt")
    assert ck.extra["step"] == last["step"] and ck.extra["world_size"] == 2
