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
"""

from __future__ import annotations

import json
import math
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
    json: bool = False
    """Print one machine-readable JSON line last (the table then goes to stderr)."""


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
    from recorders.session import RecordingSession, SessionConfig
    from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource

    src = PoseStreamSource(PoseStreamConfig(port=0))
    src.start()
    out = tempfile.mkdtemp(prefix="fgo-bench-record-") + "/bench.zarr"
    session = RecordingSession(env, src, SessionConfig(out=out, realtime=True, max_steps=10**9, timing_window=10**6))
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
            "stale_disengages": src.counts()["stale_disengages"]}


def main(argv: list[str], prog: str = "fgo-studio bench record") -> int:
    cfg = tyro.cli(RecordBenchConfig, args=argv, prog=prog)
    from fgo_studio.data.sim_env import make_dataset_env
    from fgo_studio.errors import ConfigError
    from fgo_studio.sim.tasks import get_task

    if cfg.duration <= 0 or cfg.send_hz <= 0 or cfg.display_hz < 0:
        raise ConfigError(f"need duration > 0, send_hz > 0, display_hz >= 0; got {cfg.duration=} {cfg.send_hz=} {cfg.display_hz=}")
    out = sys.stderr if cfg.json else sys.stdout
    env = make_dataset_env(get_task(cfg.task), obs_mode="lowdim")
    display_env = None
    try:
        rows = [_phase(cfg, env)]
        if cfg.display_hz > 0:
            display_env = make_dataset_env(get_task(cfg.task), obs_mode="lowdim", render=False)
            rows.append(_phase(cfg, env, display_env))
    finally:
        env.close()
        if display_env is not None:
            display_env.close()
    print(f"bench record: task {cfg.task}, {cfg.duration:.0f} s per phase, poses at {cfg.send_hz:.0f} Hz, control at 20 Hz", file=out)
    print(f"{'phase':<12} {'latency p50':>12} {'latency p99':>12} {'jitter p50':>11} {'jitter p99':>11} {'jitter max':>11} "
          f"{'steps':>7} {'dropped':>8} {'stale':>6}", file=out)
    for r in rows:
        print(f"{r['phase']:<12} {r['latency_ms_p50']:>9.1f} ms {r['latency_ms_p99']:>9.1f} ms {r['jitter_ms_p50']:>8.1f} ms "
              f"{r['jitter_ms_p99']:>8.1f} ms {r['jitter_ms_max']:>8.1f} ms {r['steps']:>7} {r['dropped']:>8} "
              f"{r['stale_disengages']:>6}", file=out)
    if cfg.json:
        print(json.dumps({"task": cfg.task, "phases": rows}))
    return 0
