"""Job manager lifecycle with real worker processes running generic command jobs."""

import os
import signal
import sys
import time

import pytest

from fgo_studio.errors import ConfigError
from trainers.jobs.manager import JobError, JobManager
from trainers.run_folder import read_events

# A job that writes one "train" event every 50 ms; on SIGTERM it finishes its step, writes a
# "checkpoint" event and exits 0 (the contract of a training job).
CHILD = r"""
import json, os, signal, sys, time
run = os.environ["FGO_RUN_DIR"]; n = int(sys.argv[1]); stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
def ev(kind, step, **kw):
    with open(os.path.join(run, "events.jsonl"), "a") as f:
        f.write(json.dumps({"event": kind, "step": step, "time": time.time(), **kw}) + "\n")
for step in range(n):
    time.sleep(0.05)
    ev("train", step, loss=1.0 / (step + 1))
    if stop:
        ev("checkpoint", step, path="latest.pt"); sys.exit(0)
sys.exit(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
"""


def child(n, rc=0):
    return {"argv": [sys.executable, "-c", CHILD, str(n), str(rc)]}


def wait_for(pred, timeout=15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_job_runs_streams_progress_and_finishes(tmp_path):
    jm = JobManager(tmp_path)
    rec = jm.submit("command", child(5), name="a")
    assert rec.state == "running" and rec.pid
    done = jm.wait("a", timeout=30)
    assert done.state == "finished" and done.returncode == 0
    evs = jm.events("a")
    losses = [e["loss"] for e in evs if e["event"] == "train"]
    assert losses == pytest.approx([1.0, 1 / 2, 1 / 3, 1 / 4, 1 / 5])
    assert evs[-1]["event"] == "status" and evs[-1]["state"] == "finished"
    assert jm.events("a") == []  # tail: nothing new
    assert jm.progress("a")["step"] == 4


def test_failing_job_is_failed_with_error(tmp_path):
    jm = JobManager(tmp_path)
    jm.submit("command", child(1, rc=3), name="bad")
    rec = jm.wait("bad", timeout=30)
    assert rec.state == "failed"
    assert "code 3" in rec.error


def test_cancel_checkpoints_and_exits_cancelled(tmp_path):
    jm = JobManager(tmp_path)
    jm.submit("command", child(10_000), name="long")
    assert wait_for(lambda: len(read_events(tmp_path / "long" / "events.jsonl", "train")) >= 2)
    jm.cancel("long")
    rec = jm.wait("long", timeout=30)
    assert rec.state == "cancelled" and rec.returncode == 0
    kinds = [e["event"] for e in read_events(tmp_path / "long" / "events.jsonl")]
    assert "checkpoint" in kinds and kinds[-1] == "status"


def test_concurrency_limit_queues_then_starts(tmp_path):
    jm = JobManager(tmp_path, max_concurrent=1)
    jm.submit("command", child(10_000), name="j1")
    r2 = jm.submit("command", child(2), name="j2")
    assert r2.state == "queued" and r2.pid is None
    jm.submit("command", child(2), name="j3")
    jm.cancel("j3")  # a queued job is cancelled without ever starting
    assert jm.get("j3").state == "cancelled"
    jm.cancel("j1")
    jm.wait("j1", timeout=30)
    jm.tick()
    assert jm.get("j2").state in ("running", "finished")
    assert jm.wait("j2", timeout=30).state == "finished"
    assert jm.get("j3").pid is None


def test_rediscovery_after_restart_and_dead_process_marked_failed(tmp_path):
    jm = JobManager(tmp_path)
    rec = jm.submit("command", child(10_000), name="r")
    assert wait_for(lambda: len(read_events(tmp_path / "r" / "events.jsonl", "train")) >= 1)
    del jm
    jm2 = JobManager(tmp_path)  # the studio restarted: jobs come back from their folders
    [found] = jm2.list()
    assert found.id == "r" and found.state == "running" and found.pid == rec.pid
    os.kill(rec.pid, signal.SIGKILL)  # the worker dies without writing a final status
    assert wait_for(lambda: jm2.get("r").state == "failed" if jm2.tick() is not None else False)
    assert "died" in jm2.get("r").error


def test_rediscovered_job_can_be_cancelled(tmp_path):
    jm = JobManager(tmp_path)
    jm.submit("command", child(10_000), name="c")
    assert wait_for(lambda: len(read_events(tmp_path / "c" / "events.jsonl", "train")) >= 1)
    jm2 = JobManager(tmp_path)
    jm2.cancel("c")
    assert jm2.wait("c", timeout=30).state == "cancelled"


def test_bad_kind_and_unknown_id(tmp_path):
    jm = JobManager(tmp_path)
    with pytest.raises(ConfigError, match="unknown job kind"):
        jm.submit("sleep", {})
    with pytest.raises(ConfigError, match="folder name"):
        jm.submit("command", child(1), name="../escape")
    with pytest.raises(JobError, match="no job"):
        jm.get("nope")
    jm.submit("command", child(1), name="x")
    with pytest.raises(JobError, match="already exists"):
        jm.submit("command", child(1), name="x")
    jm.wait("x", timeout=30)


def test_event_reader_tails_and_holds_back_a_torn_line(tmp_path):
    from trainers.run_folder import EventLog, EventReader

    path = tmp_path / "events.jsonl"
    reader = EventReader(path)
    assert reader.read_new() == []  # no file yet
    log = EventLog(path)
    log.write("train", 1, loss=0.5)
    with open(path, "a") as f:
        f.write('{"event": "train", "step": 2, "lo')  # a write in progress
    assert [e["step"] for e in reader.read_new()] == [1]
    with open(path, "a") as f:
        f.write('ss": 0.25}\nnot json\n')
    log.write("val", 2, val_loss=0.3)
    new = reader.read_new()
    assert [(e["event"], e["step"]) for e in new] == [("train", 2), ("val", 2)] and new[0]["loss"] == 0.25
    with pytest.raises(Exception, match="unknown event kind"):
        log.write("nonsense", 0)
