"""Torch threads shared between processes (fgo_studio.cpu): real claim files, real processes, real jobs."""

import os
import subprocess
import sys
import time

import pytest
import torch

from fgo_studio.cpu import (ThreadBudget, cpu_count, fair_share, keep_freed_memory, other_claims, pick_threads,
                            write_claim)
from trainers.jobs.manager import JobManager
from trainers.run_folder import read_events
from trainers.synthetic import make_synthetic_store

HOLDER = """
import sys, time
from fgo_studio.cpu import ThreadBudget
n = ThreadBudget(None, label="holder").apply()
print(n, flush=True)
time.sleep(float(sys.argv[1]))
"""


@pytest.fixture
def claims(tmp_path, monkeypatch):
    folder = tmp_path / "claims"
    monkeypatch.setenv("FGO_STUDIO_THREAD_DIR", str(folder))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    return folder


def _holder(seconds: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(seconds)], stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    assert int(p.stdout.readline()) >= 1  # it has claimed
    return p


def test_fair_share_arithmetic():
    assert fair_share(2, 1) == 2 and fair_share(2, 2) == 1 and fair_share(2, 3) == 1
    assert fair_share(16, 3) == 5 and fair_share(16, 3, cap=4) == 4 and fair_share(1, 0) == 1


def test_claims_of_live_processes_count_and_dead_ones_are_dropped(claims):
    alone = pick_threads(None)
    assert alone == cpu_count()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    write_claim(dead.pid, 2, "gone", claims)
    assert other_claims() == {} and not (claims / f"{dead.pid}.json").exists()  # stale claim removed
    p = _holder(60)
    try:
        assert other_claims() == {p.pid: cpu_count()}  # it was alone, so it took every core
        assert pick_threads(None) == fair_share(cpu_count(), 2)
        assert pick_threads(3) == 3  # an explicit count is used as given
    finally:
        p.kill()
        p.wait()
    assert pick_threads(None) == alone  # the killed holder no longer counts


def test_budget_follows_processes_starting_and_ending(claims, monkeypatch):
    before = torch.get_num_threads()
    b = ThreadBudget(None, label="me", interval_s=0.0)
    try:
        assert b.apply() == cpu_count() == torch.get_num_threads()
        assert (claims / f"{os.getpid()}.json").exists()
        p = _holder(60)
        try:
            assert b.refresh() == fair_share(cpu_count(), 2) == torch.get_num_threads()
        finally:
            p.kill()
            p.wait()
        assert b.refresh() == cpu_count() == torch.get_num_threads()
        monkeypatch.setenv("OMP_NUM_THREADS", "1")  # the environment caps the automatic choice
        assert b.refresh() == 1
    finally:
        b.release()
        torch.set_num_threads(before)
    assert not (claims / f"{os.getpid()}.json").exists()


def test_keep_freed_memory_takes_effect_on_glibc():
    assert keep_freed_memory() is True and keep_freed_memory() is True


@pytest.mark.slow  # two real training processes: about 40 s on a busy 2-core CPU
def test_two_train_jobs_started_in_one_tick_share_the_cores(claims, tmp_path):
    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=2)
    jm = JobManager(tmp_path / "runs", max_concurrent=2)
    config = dict(dataset=ds, policy="dp3", steps=20, batch_size=2, down_dims=[8, 16], val_every=0, ckpt_every=0,
                  log_every=1, device="cpu", num_inference_steps=2)  # threads not given: automatic
    for name in ("a", "b"):
        jm.submit("train", {"config": config}, name=name, start=False)
    jm.tick()  # starts both at once: the manager claims for each before its worker imports torch
    assert {r.id: r.state for r in jm.list(refresh=False)} == {"a": "running", "b": "running"}
    for name in ("a", "b"):
        rec = jm.wait(name, timeout=180)
        assert rec.state == "finished", (tmp_path / "runs" / name / "worker.log").read_text()[-3000:]
        started = [e for e in read_events(tmp_path / "runs" / name / "events.jsonl", "status") if e["state"] == "started"]
        assert started[0]["threads"] == fair_share(cpu_count(), 2)
    time.sleep(0.2)
    assert other_claims() == {}  # the workers removed their claims on exit
