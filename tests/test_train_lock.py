"""One writer per run folder: ``train`` holds RUN/.lock and a second writer is refused in one line."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import pytest

from fgo_studio.errors import ConfigError, FGOStudioError
from trainers.jobs.manager import JobManager
from trainers.run_folder import RunFolderLocked, RunLock, lock_holder, read_events, read_holder
from trainers.synthetic import make_synthetic_store
from trainers.train.loop import train
from trainers.train.config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONUNBUFFERED": "1"}
TINY = dict(policy="fgo", batch_size=4, down_dims=(16, 32), num_inference_steps=2, val_every=0, ckpt_every=5,
            log_every=1, warmup_steps=2, seed=3, device="cpu", threads=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_synthetic_store(tmp_path_factory.mktemp("ds") / "ds.zarr", n_episodes=4, T=30, seed=0)


def _argv(dataset, out, steps, *more):
    return [sys.executable, "-m", "fgo_studio.cli", "train", "--dataset", str(dataset), "--out", str(out),
            "--policy", "fgo", "--steps", str(steps), "--batch-size", "4", "--down-dims", "16", "32",
            "--num-inference-steps", "2", "--val-every", "0", "--ckpt-every", "5", "--log-every", "1",
            "--warmup-steps", "2", "--seed", "3", "--device", "cpu", "--threads", "1", *more]


def _wait_for(cond, timeout, what, proc=None):
    deadline = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the process ended first (code {proc.returncode})")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not after {timeout} s")
        time.sleep(0.1)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_run_lock_refuses_a_second_holder_and_names_the_first():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        with RunLock(run, what="fgo-studio train") as first:
            assert first.held and (run / ".lock").exists()
            rec = read_holder(run)
            assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname()
            with pytest.raises(RunFolderLocked) as excinfo:
                RunLock(run).acquire(wait_s=0.1)
            msg = str(excinfo.value)
            assert isinstance(excinfo.value, ConfigError) and isinstance(excinfo.value, FGOStudioError)
            assert "\n" not in msg and f"pid {os.getpid()} on {socket.gethostname()}" in msg and str(run) in msg
            assert lock_holder(run) == msg
            assert first.held  # the probe did not take it away
        assert lock_holder(run) is None and (run / ".lock").exists()  # released; the file stays
        with RunLock(run):
            pass


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    run = tmp_path / "run"
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from trainers.run_folder import RunLock
        RunLock({str(run)!r}, what="holder").acquire()
        print("held", flush=True)
        time.sleep(120)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderLocked, match=f"pid {p.pid} on "):
            RunLock(run).acquire(wait_s=0.1)
    finally:
        p.kill()  # SIGKILL: no clean-up code runs
        p.wait()
    with RunLock(run):  # the kernel released it with the process
        assert read_holder(run)["pid"] == os.getpid()


@pytest.mark.parametrize("existing", [False, True])
def test_train_is_refused_before_it_touches_the_run_folder(dataset, tmp_path, existing):
    out = tmp_path / "run"
    if existing:
        train(TrainConfig(dataset=str(dataset), out=str(out), steps=2, **TINY), progress=False)
    before = {p.relative_to(out): (p.stat().st_ino, p.stat().st_mtime_ns) for p in out.rglob("*") if p.name != ".lock"} if existing else {}
    with RunLock(out, what="another writer"):
        for resume in (False, True):
            with pytest.raises(RunFolderLocked, match=f"in use by pid {os.getpid()} on "):
                train(TrainConfig(dataset=str(dataset), out=str(out), steps=4, resume=resume, **TINY), progress=False)
        after = {p.relative_to(out): (p.stat().st_ino, p.stat().st_mtime_ns) for p in out.rglob("*") if p.name != ".lock"}
        assert after == before  # not a file created, replaced or appended to
    res = train(TrainConfig(dataset=str(dataset), out=str(out), steps=4, resume=True, **TINY), progress=False)
    assert res.status == "finished" and res.step == 4 and lock_holder(out) is None


def test_a_second_train_process_is_refused_while_the_first_runs(dataset, tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(_argv(dataset, out, 100_000), cwd=ROOT, env=ENV,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        events = out / "events.jsonl"
        _wait_for(events.exists, 240, "the first train's events.jsonl", first)
        _wait_for(lambda: (out / "checkpoints" / "step_0000005.pt").exists(), 240, "a first checkpoint", first)
        second = subprocess.run(_argv(dataset, out, 100_000, "--resume"), cwd=ROOT, env=ENV,
                                capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr[-3000:]
        lines = [ln for ln in second.stderr.splitlines() if ln.strip()]
        assert lines[-1].startswith("fgo-studio train: error: run folder ") and "Traceback" not in second.stderr
        assert f"in use by pid {first.pid} on {socket.gethostname()}" in lines[-1]
        assert first.poll() is None  # the first was not disturbed
        # a train job on the same folder is not even started
        jm = JobManager(tmp_path)
        rec = jm.submit("train", {"config": {"dataset": str(dataset), **TINY, "steps": 100_000, "resume": True}}, name="run")
        assert rec.state == "failed" and rec.pid is None and f"in use by pid {first.pid}" in rec.error
        assert not (out / "worker.log").exists() and not (out / "status.json").exists()
    finally:
        first.send_signal(signal.SIGTERM)  # finish the step, checkpoint, exit 0
        try:
            _, err = first.communicate(timeout=120)
        except subprocess.TimeoutExpired:  # pragma: no cover
            first.kill()
            raise
    assert first.returncode == 0, err[-3000:]
    evs = read_events(out / "events.jsonl")
    statuses = [e["state"] for e in evs if e["event"] == "status"]
    assert statuses == ["started", "cancelled"]  # no 'resumed' from the refused one, no worker status
    for kind in ("train", "checkpoint"):
        steps = [e["step"] for e in evs if e["event"] == kind]
        assert steps and not [s for s, n in Counter(steps).items() if n > 1], (kind, steps)
        assert steps == sorted(steps)
    assert lock_holder(out) is None  # released on exit
    last = max(e["step"] for e in evs if e["event"] == "checkpoint")

    # the folder is free again: resume it here for two more steps; the step files already written stay as they were
    ck = out / "checkpoints"
    steps_before = {p.name: _sha(p) for p in ck.glob("step_*.pt")}
    assert os.stat(ck / "latest.pt").st_ino == os.stat(ck / f"step_{last:07d}.pt").st_ino  # a hard link
    cfg = TrainConfig(dataset=str(dataset), out=str(out), steps=100_000, resume=True, **TINY)
    res = train(cfg, stop_at=last + 2, progress=False)
    assert res.step == last + 2 and res.status == "stopped"
    assert {p.name: _sha(p) for p in ck.glob("step_*.pt") if p.name in steps_before} == steps_before
    assert os.stat(ck / "latest.pt").st_ino == os.stat(ck / f"step_{last + 2:07d}.pt").st_ino
    assert json.loads((out / ".lock").read_text())["pid"] == os.getpid()  # the last holder's record
