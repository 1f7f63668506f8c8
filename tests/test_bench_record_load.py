"""The recorder under load: ``bench record --load N`` (its busy processes run for the whole bench
and are gone after it), and the per-period phase breakdown of the recording loop
(:class:`recorders.session.PhaseLog`): the phases add up to the step's busy time, GC pauses and
blocked time land in the period and phase they happened in, and the loop's real-time priority is
given back when the loop ends."""

from __future__ import annotations

import gc
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from fgo_studio.errors import ConfigError
from recorders import bench
from recorders.session import PHASES, PhaseLog, RecordingSession, SessionConfig
from recorders.sources.scripted import ScriptedSource
from tests._record_helpers import lift_env


def test_bench_record_load_runs_busy_processes_and_reports_the_breakdown(monkeypatch, capsys):
    started: list = []
    real_start = bench.start_load
    monkeypatch.setattr(bench, "start_load", lambda n, s: started.extend(real_start(n, s)) or started)
    assert bench.main(["--duration", "2", "--display-hz", "0", "--load", "2", "--json"]) == 0
    out = capsys.readouterr()
    res = json.loads(out.out.strip().splitlines()[-1])
    row = res["phases"][0]
    assert res["load"] == row["load"] == 2 and row["loadavg_1min"] >= 0.0
    assert "2 busy processes" in out.err and "where the time goes, phase plain" in out.err
    # the two spinners ran to the end of the bench and were killed by it, not found dead
    assert len(started) == 2
    for p in started:
        assert p.returncode == -signal.SIGKILL
        assert not os.path.exists(f"/proc/{p.pid}")  # reaped
    b = row["breakdown"]
    assert b["missed"]["n"] + b["on_time"]["n"] in (row["steps"], row["steps"] + 1)  # the last period may stop early
    # at least one period ran; how many of the 40 depends on what else the machine runs (a fresh-clone
    # CI run once got 1: the loop thread waited for the GIL, held by a thread the spinners kept off a core)
    assert 1 <= row["steps"] <= 41
    on = b["on_time"] if b["on_time"]["n"] else b["missed"]
    assert on["env_step"]["p50"] > 0 and on["busy"]["p50"] >= on["env_step"]["p50"]
    assert row["loop_priority"].startswith(("SCHED_RR", "normal"))


def test_bench_record_refuses_a_negative_load():
    with pytest.raises(ConfigError, match="load"):
        bench.main(["--duration", "1", "--load", "-1"])


def test_phases_add_up_and_gc_and_blocked_time_land_where_they_happened(tmp_path):
    env = lift_env()
    s = RecordingSession(env, ScriptedSource("lift"), SessionConfig(out=str(tmp_path / "p.zarr"), realtime=True, max_steps=10**6))
    s.phases = PhaseLog()
    stop = threading.Event()
    hit: dict[str, int] = {}
    policies = set()

    def listener(sess):
        n = sess.timing.steps
        policies.add(os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0))
        if n == 10:
            hit["gc"] = len(sess.phases.rows)
            for _ in range(3):
                gc.collect()
        elif n == 20:
            hit["sleep"] = len(sess.phases.rows)
            time.sleep(0.12)  # off-CPU and not runnable: blocked, and the next periods are dropped
        elif n >= 30:
            stop.set()

    s.listeners.append(listener)
    policy_before = os.sched_getscheduler(0)
    try:
        s.run(stop)
    finally:
        s.close()
        env.close()
    assert os.sched_getscheduler(0) == policy_before  # the real-time policy is given back
    if s.loop_priority == "SCHED_RR 10":  # allowed here (root, CAP_SYS_NICE or an rtprio limit)
        assert policies == {os.SCHED_RR}
    else:
        assert s.loop_priority.startswith("normal (SCHED_RR not allowed") and policies == {policy_before}
    rows = s.phases.rows
    assert len(rows) == s.timing.steps == 30
    for r in rows:
        assert abs(sum(r[k] for k in PHASES) - r["busy"]) < 1e-9
        assert r["cpu"] + r["runq"] <= r["busy"] + 2e-3  # the kernel's per-thread clocks vs monotonic
        assert r["env_step"] > 0 and r["late"] >= 0 and r["gc"] >= 0
    g = rows[hit["gc"]]
    assert s.phases.gc_runs >= 3 and g["gc"] > 0 and g["listeners"] >= g["gc"]
    assert sum(r["gc"] for r in rows) - g["gc"] < g["gc"]  # the forced collections dominate
    z = rows[hit["sleep"]]
    assert z["listeners"] >= 0.12 and z["busy"] - z["cpu"] - z["runq"] >= 0.1
    nxt = rows[hit["sleep"] + 1]
    assert nxt["slept"] == 0 and nxt["late"] >= 0.12 - s.spec.dt - 5e-3  # backlog: no sleep before it
    assert s.timing.dropped >= 1  # 130 ms of step at 50 ms a period: one whole period passed
    if os.path.exists("/proc/thread-self/schedstat"):
        assert sum(r["cpu"] for r in rows) > 0


_NO_RT = """
import types
from recorders.session import RecordingSession, SessionConfig
lines = []
s = types.SimpleNamespace(config=SessionConfig(rt_priority=10), log=lines.append)
assert RecordingSession._raise_priority(s) is None, "SCHED_RR was allowed"
print(s.loop_priority)
print(lines[0])
"""


def test_without_the_privilege_the_loop_runs_normally_and_says_so_once():
    cmd = [sys.executable, "-c", _NO_RT]
    if os.geteuid() == 0:  # root may always: run the check without CAP_SYS_NICE
        if shutil.which("setpriv") is None:
            pytest.skip("running as root and no setpriv to drop CAP_SYS_NICE")
        cmd = ["setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice", *cmd]
    elif resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= 10:
        pytest.skip("this user may use SCHED_RR")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stderr[-2000:]
    status, line = r.stdout.strip().splitlines()[-2:]
    assert status == "normal (SCHED_RR not allowed: Operation not permitted)"
    assert line.startswith("real-time priority not allowed") and "rtprio" in line
