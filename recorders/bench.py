"""``fgo-studio bench record``: the recorder's real-time figures over loopback.

A client thread streams ``pose`` messages (grip held, a slow loop) at a headset's rate over a
real WebSocket to the pose-stream server, while a :class:`~recorders.session.RecordingSession`
records at the task's control rate (20 Hz). Each phase reports:

- pose message → applied action latency (the message's send time to the ``env.step`` that
  carries it), p50 / p99;
- loop jitter (|step start − schedule|), p50 / p99 / max;
- control periods dropped (the loop fell a whole period behind).

Phase ``plain`` records alone. Phase ``pointclouds`` adds what a live display costs: a second
env of the same task in the same process renders the recorded states' point clouds at
``--display-hz``, as the studio's live view would (the recorder itself never renders).
Prints a table, then with ``--json`` one JSON line last (the table goes to stderr).

``--load N`` starts N busy processes (pure-Python spin loops at the bench's own priority, each in
its own session, as programs started from other terminals are: with the kernel's autogroup
scheduling each session is one group sharing the cores fairly) for the run, and reports the load
average (``os.getloadavg``, 1 minute) at the end of each phase. They stop when the bench ends, by
their own deadline or when the bench dies.

Every phase also prints where the time goes (:class:`recorders.session.PhaseLog`): per-phase
p50 / p99 of the periods that *missed* (their step ended after the next period began) beside the
on-time ones. A period's wall time is split into the sleep's wake-up (``late``: run-queue wait
``wake_runq`` and the rest, ``wake_other``: waiting for the GIL or the timer; or ``backlog``, the
step before overran), the step's phases
and, across them, on-CPU, run-queue and blocked time and GC pauses.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass

import numpy as np
import tyro

from fgo_studio.sim.tasks import DEFAULT_TASK


@dataclass(frozen=True)
class RecordBenchConfig:
    """Benchmark the recorder's latency, jitter and dropped steps over loopback."""

    task: str = DEFAULT_TASK
    """Task registry key."""
    duration: float = 120.0
    """Seconds recorded per phase."""
    send_hz: float = 72.0
    """Pose messages per second from the client (a Quest's frame rate)."""
    display_hz: float = 5.0
    """Point-cloud renders per second in the 'pointclouds' phase (0 skips that phase)."""
    load: int = 0
    """Busy processes (spin loops) started beside the recording for the whole run (0: none)."""
    rt_priority: int = 10
    """The recording loop's SCHED_RR priority where allowed, as ``fgo-studio record`` runs it (0: the
    normal policy, to measure what it buys)."""
    json: bool = False
    """Print one machine-readable JSON line last (the table then goes to stderr)."""


_SPIN = """
import os, sys, time
end, parent = time.monotonic() + float(sys.argv[1]), os.getppid()
while time.monotonic() < end and os.getppid() == parent:
    for _ in range(20000):
        pass
"""
"""A busy process: spins until its deadline or until the bench (its parent) is gone."""


def start_load(n: int, seconds: float) -> list[subprocess.Popen]:
    """Start ``n`` spin processes that stop by themselves after ``seconds`` [s] at the latest."""
    return [subprocess.Popen([sys.executable, "-c", _SPIN, str(seconds)], start_new_session=True,
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for _ in range(n)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    """Kill the spin processes and reap them."""
    for p in procs:
        if p.poll() is None:
            p.kill()
    for p in procs:
        p.wait(timeout=10)


BREAKDOWN = ("late", "backlog", "wake_runq", "wake_other", "poll", "handle", "observe", "env_step", "post", "listeners",
             "busy", "cpu", "runq", "blocked", "gc")
"""The columns of the per-phase breakdown (see :class:`recorders.session.PhaseLog`). ``late`` is
either ``backlog`` (no sleep: the step before ran past this period's start) or a late wake-up
from the sleep, ``wake_runq`` (runnable, no core) + ``wake_other`` (the GIL, the timer);
``blocked = busy − cpu − runq`` (the GIL, a lock, I/O)."""


def breakdown(rows: list[dict], dt: float) -> dict:
    """Per-phase p50 / p99 [ms] of the periods that missed (``late + busy > dt``) and the on-time ones.

    Returns ``{"missed": {"n": k, phase: {"p50", "p99"}, ...}, "on_time": {...}}``.
    """
    out = {}
    for group in ("missed", "on_time"):
        sel = [r for r in rows if (r["late"] + r["busy"] > dt) == (group == "missed")]
        g = {"n": len(sel)}
        for k in BREAKDOWN:
            if k == "backlog":
                v = [0.0 if r["slept"] > 0 else r["late"] for r in sel]
            elif k == "wake_other":
                v = [max(0.0, r["late"] - r["wake_runq"]) if r["slept"] > 0 else 0.0 for r in sel]
            elif k == "blocked":
                v = [max(0.0, r["busy"] - r["cpu"] - r["runq"]) for r in sel]
            else:
                v = [r[k] for r in sel]
            g[k] = ({"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3)} if v
                    else {"p50": None, "p99": None})
        out[group] = g
    return out


def _client(url: str, hz: float, stop: threading.Event, sent: list[int]) -> None:
    from websockets.sync.client import connect

    period = 1.0 / hz
    with connect(url, max_queue=None) as ws:
        t0 = time.monotonic()
        k = 0
        next_t = t0
        while not stop.is_set():
            a = 2 * math.pi * k / (hz * 8.0)  # one 8-second loop of 10 cm
            pos = [0.1 * math.sin(a), 1.1 + 0.05 * math.sin(2 * a), -0.3 + 0.1 * math.cos(a)]
            grip = 0.0 if k % int(2 * hz) == 0 else 1.0  # a re-grip every 2 s ends any stale-stream hold
            ws.send(json.dumps({"type": "pose", "t": time.monotonic(), "hand": "right", "pos": pos,
                                "quat": [1.0, 0.0, 0.0, 0.0], "trigger": 0.0, "grip": grip}))
            k += 1
            sent[0] = k
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))


def _display(env, session, hz: float, stop: threading.Event, renders: list[int], ready: threading.Event) -> None:
    from fgo_studio.data.schema import SIM_STATE_KEY

    env.pipeline.ensure_renderer()  # the GL context belongs to the thread that makes it
    env.pipeline.point_clouds()
    ready.set()
    while not stop.is_set():
        t = time.monotonic()
        buf = session._buf.get(SIM_STATE_KEY) or []
        if buf:
            env.set_state(np.asarray(buf[-1]))  # the latest recorded state
            env.pipeline.point_clouds()
            renders[0] += 1
        time.sleep(max(0.0, 1.0 / hz - (time.monotonic() - t)))


def _phase(cfg: RecordBenchConfig, env, display_env=None) -> dict:
    from recorders.session import PhaseLog, RecordingSession, SessionConfig
    from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource

    src = PoseStreamSource(PoseStreamConfig(port=0))
    src.start()
    out = tempfile.mkdtemp(prefix="fgo-bench-record-") + "/bench.zarr"
    session = RecordingSession(env, src, SessionConfig(out=out, realtime=True, max_steps=10**9, timing_window=10**6,
                                                            rt_priority=cfg.rt_priority))
    stop = threading.Event()
    sent, renders = [0], [0]
    threads = [threading.Thread(target=_client, args=(src.address, cfg.send_hz, stop, sent), daemon=True)]
    display = display_env is not None
    ready = threading.Event()
    if display:
        threads.append(threading.Thread(target=_display, args=(display_env, session, cfg.display_hz, stop, renders, ready), daemon=True))
    else:
        ready.set()
    for t in threads:
        t.start()
    time.sleep(1.0)  # the client connects
    ready.wait(timeout=120)  # the display's renderer is built
    for d in (session.timing.jitter, session.timing.latency, session.timing.latency_sent, session.timing.step_time):
        d.clear()
    session.timing.dropped = session.timing.steps = 0
    session.phases = PhaseLog()
    timer = threading.Timer(cfg.duration, stop.set)
    timer.start()
    try:
        session.run(stop)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=10)
        session.close()
        src.close()
        shutil.rmtree(os.path.dirname(out), ignore_errors=True)  # the recorded dataset is not kept
    lat = np.asarray(session.timing.latency_sent) * 1e3
    jit = np.asarray(session.timing.jitter) * 1e3
    if not len(lat) or not len(jit):
        from fgo_studio.errors import FGOStudioError

        raise FGOStudioError(f"phase recorded no engaged step ({session.timing.steps} steps, stream {src.counts()}); the machine may be overloaded")
    return {"phase": "pointclouds" if display else "plain", "seconds": cfg.duration, "steps": session.timing.steps,
            "expected_steps": int(cfg.duration * env.spec.control_freq), "dropped": session.timing.dropped,
            "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p99": float(np.percentile(lat, 99)),
            "jitter_ms_p50": float(np.percentile(jit, 50)), "jitter_ms_p99": float(np.percentile(jit, 99)),
            "jitter_ms_max": float(jit.max()), "messages": src.counts()["accepted"], "sent": sent[0],
            "renders": renders[0], "rejected": src.counts()["rejected"], "engaged_steps": int(len(lat)),
            "stale_disengages": src.counts()["stale_disengages"], "load": cfg.load, "loop_priority": session.loop_priority,
            "loadavg_1min": float(os.getloadavg()[0]), "gc_runs": session.phases.gc_runs,
            "breakdown": breakdown(session.phases.rows, env.spec.dt)}


def main(argv: list[str], prog: str = "fgo-studio bench record") -> int:
    cfg = tyro.cli(RecordBenchConfig, args=argv, prog=prog)
    from fgo_studio.data.sim_env import make_dataset_env
    from fgo_studio.errors import ConfigError
    from fgo_studio.sim.tasks import get_task

    if cfg.duration <= 0 or cfg.send_hz <= 0 or cfg.display_hz < 0 or not 0 <= cfg.load <= 64 or not 0 <= cfg.rt_priority <= 99:
        raise ConfigError(f"need duration > 0, send_hz > 0, display_hz >= 0, 0 <= load <= 64, 0 <= rt_priority <= 99; got "
                          f"{cfg.duration=} {cfg.send_hz=} {cfg.display_hz=} {cfg.load=} {cfg.rt_priority=}")
    out = sys.stderr if cfg.json else sys.stdout
    n_phases = 1 + (cfg.display_hz > 0)
    load = start_load(cfg.load, n_phases * (cfg.duration + 180.0))  # + setup; killed at the end anyway
    env = display_env = None
    try:
        env = make_dataset_env(get_task(cfg.task), obs_mode="lowdim")
        rows = [_phase(cfg, env)]
        if cfg.display_hz > 0:
            display_env = make_dataset_env(get_task(cfg.task), obs_mode="lowdim", render=False)
            rows.append(_phase(cfg, env, display_env))
    finally:
        stop_load(load)
        for e in (env, display_env):
            if e is not None:
                e.close()
    print(f"bench record: task {cfg.task}, {cfg.duration:.0f} s per phase, poses at {cfg.send_hz:.0f} Hz, control at 20 Hz, "
          f"load: {cfg.load} busy processes, load average (1 min) at the end of each phase "
          + ", ".join(f"{r['loadavg_1min']:.2f}" for r in rows) + f" on {os.cpu_count()} cores; loop thread {rows[0]['loop_priority']}",
          file=out)
    print(f"{'phase':<12} {'latency p50':>12} {'latency p99':>12} {'jitter p50':>11} {'jitter p99':>11} {'jitter max':>11} "
          f"{'steps':>7} {'dropped':>8} {'stale':>6}", file=out)
    for r in rows:
        print(f"{r['phase']:<12} {r['latency_ms_p50']:>9.1f} ms {r['latency_ms_p99']:>9.1f} ms {r['jitter_ms_p50']:>8.1f} ms "
              f"{r['jitter_ms_p99']:>8.1f} ms {r['jitter_ms_max']:>8.1f} ms {r['steps']:>7} {r['dropped']:>8} "
              f"{r['stale_disengages']:>6}", file=out)
    for r in rows:
        b = r["breakdown"]
        print(f"\nwhere the time goes, phase {r['phase']} [ms, p50 / p99]: {b['missed']['n']} periods missed "
              f"(step ended after the next period began), {b['on_time']['n']} on time; {r['gc_runs']} GC runs", file=out)
        print(f"{'':<13}" + "".join(f"{k:>13}" for k in ("missed", "on time")), file=out)
        for k in BREAKDOWN:
            cells = [b[g][k] for g in ("missed", "on_time")]
            print(f"{k:<13}" + "".join(f"{'-':>13}" if c["p50"] is None else f"{c['p50']:>6.1f} /{c['p99']:>5.1f}" for c in cells), file=out)
    if cfg.json:
        print(json.dumps({"task": cfg.task, "load": cfg.load, "phases": rows}))
    return 0
