"""``fgo-studio record``: headless recording from a VR pose stream, the terminal keyboard or a
scripted expert (entry point in ``pyproject.toml``).

Prints the stream address (VR) or the key map (keyboard), then one line per saved or discarded
episode. Ctrl-C, SIGTERM, Esc (keyboard) or a ``stop`` event ends it cleanly: saved episodes are
committed, the episode in progress is dropped.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from dataclasses import dataclass
from typing import Literal

import tyro

from fgo_studio.sim.tasks import DEFAULT_TASK


@dataclass(frozen=True)
class RecordConfig:
    """Record demonstrations by hand (VR controller, terminal keyboard) or by a scripted expert."""

    task: str = DEFAULT_TASK
    """Task name (fgo_studio.sim.TASKS)."""
    input: Literal["vr", "keyboard", "scripted"] = "keyboard"
    """Input source: the VR pose stream (WebSocket + WebXR page), the terminal keyboard, or the task's scripted expert."""
    out: str = "data/teleop.zarr"
    """Dataset folder (created, or continued when it exists with the same task)."""
    episodes: int = 0
    """Stop after this many saved episodes (0: until stopped)."""
    host: str = "127.0.0.1"
    """VR: address to bind; anything but loopback requires a token."""
    port: int = 8765
    """VR: TCP port of the WebSocket server and the WebXR page."""
    token: str | None = None
    """VR: token clients pass as ?token= (generated and printed when binding off loopback)."""
    hand: Literal["right", "left"] = "right"
    """VR: the controller that drives the robot."""
    axes: str = "-z,-x,y"
    """VR: robot x,y,z from signed stream axes (default: WebXR Y-up, -Z forward, operator behind the robot)."""
    pos_scale: float = 1.0
    """VR: robot metres per controller metre."""
    rot_scale: float = 1.0
    """VR: robot radians per controller radian."""
    certfile: str | None = None
    """VR: TLS certificate (PEM) to serve https/wss (WebXR needs a secure context off localhost)."""
    keyfile: str | None = None
    """VR: TLS private key (PEM)."""
    pos_step: float = 0.01
    """Keyboard: metres per key press."""
    rot_step_deg: float = 5.0
    """Keyboard: degrees per key press."""
    realtime: bool = True
    """Pace at the task's control rate (--no-realtime runs a scripted expert as fast as the sim)."""
    max_steps: int = 0
    """Step limit of an episode (0: 3 x the task's episode length); the episode is saved at the limit."""
    seed: int = 0
    """Base seed of the scene placements."""
    render: bool = False
    """After recording, render the task's point clouds from the stored states (fgo-studio dataset render)."""
    json: bool = False
    """Print a JSON summary as the last stdout line."""


def make_source(cfg: RecordConfig):
    """The input source ``cfg.input`` describes (not started)."""
    if cfg.input == "vr":
        from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource

        return PoseStreamSource(PoseStreamConfig(host=cfg.host, port=cfg.port, token=cfg.token, hand=cfg.hand, axes=cfg.axes,
                                                 pos_scale=cfg.pos_scale, rot_scale=cfg.rot_scale,
                                                 certfile=cfg.certfile, keyfile=cfg.keyfile))
    if cfg.input == "keyboard":
        from recorders.sources.keyboard import KeyboardConfig
        from recorders.sources.terminal_keyboard import TerminalKeyboardSource

        return TerminalKeyboardSource(KeyboardConfig(pos_step=cfg.pos_step, rot_step_deg=cfg.rot_step_deg))
    from recorders.sources.scripted import ScriptedSource

    return ScriptedSource(cfg.task, seed=cfg.seed)


def record_main(argv: list[str], prog: str = "fgo-studio record") -> int:
    cfg = tyro.cli(RecordConfig, args=argv, prog=prog)
    from fgo_studio.errors import ConfigError

    if cfg.episodes < 0 or cfg.max_steps < 0:
        raise ConfigError(f"--episodes and --max-steps must be >= 0, got {cfg.episodes=} {cfg.max_steps=}")
    from fgo_studio.data.sim_env import make_dataset_env
    from fgo_studio.sim.tasks import get_task
    from recorders.session import RecordingSession, SessionConfig

    spec = get_task(cfg.task)
    source = make_source(cfg)  # validates the VR settings before the slow env build

    def say(line: str) -> None:
        print(line, flush=True)

    source.start()  # a busy port or a bad certificate fails here, before the slow scene build
    stop = threading.Event()
    session = env = None
    try:
        say(f"[record] building the {cfg.task} scene ...")
        env = make_dataset_env(spec, obs_mode="lowdim")
        session = RecordingSession(env, source, SessionConfig(
            out=cfg.out, realtime=cfg.realtime, episodes=cfg.episodes or None, max_steps=cfg.max_steps or None,
            seed=cfg.seed), log=lambda line: say(f"[record] {line}"))
        if hasattr(source, "session_state"):  # the pose stream tells its clients what the session does
            source.session_state = lambda: session.state
        st = source.status()
        if cfg.input == "vr":
            say(f"[record] pose stream: {source.address}")
            say(f"[record] WebXR page:  {source.page_url}   (on a Quest: adb reverse tcp:{source.port} tcp:{source.port}, then open http://localhost:{source.port}/)")
            if source.token:
                say(f"[record] token: {source.token}")
            if cfg.host in ("0.0.0.0", "::", ""):  # a wildcard is no address a headset can use
                from recorders.net import reachable_hosts

                bound = f"//[{cfg.host}]:" if ":" in cfg.host else f"//{cfg.host}:"
                pages = [source.page_url.replace(bound, f"//{h}:", 1) for h in reachable_hosts(cfg.host)]
                say(f"[record] from another machine open: {', '.join(pages)}")
            say("[record] hold the grip to drive the robot; trigger closes the gripper; A saves as a success, B discards")
        elif cfg.input == "keyboard":
            say("[record] key map:")
            for line in st.get("keys", []):
                say(f"[record]   {line}")
            say("[record] Ctrl-C also stops")
        say(f"[record] recording into {cfg.out} ({session.store.n_episodes} episodes already there); episode {session.store.n_episodes} started")

        def on_term(signum, frame):
            stop.set()

        old = signal.signal(signal.SIGTERM, on_term)
        try:
            session.run(stop)
        except KeyboardInterrupt:
            say("[record] interrupted")
        finally:
            signal.signal(signal.SIGTERM, old)
        summary = {"path": cfg.out, "saved": len(session.saved), "n_episodes": session.store.n_episodes,
                   "discarded": session.discarded, "timing": session.timing.summary()}
        if cfg.input == "vr":
            summary["messages"] = source.counts()
    finally:
        if session is not None:
            session.close()
        source.close()
        if env is not None:
            env.close()
    say(f"[record] done: {summary['saved']} saved this session, {summary['n_episodes']} in {cfg.out}; "
        f"loop jitter p99 {_ms(summary['timing']['jitter_ms']['p99'])}, dropped steps {summary['timing']['dropped']}")
    if cfg.render and summary["saved"]:
        from fgo_studio.data.render import render_dataset

        say("[record] rendering point clouds from the stored states ...")
        render_dataset(cfg.out)
    elif summary["saved"]:
        say(f"[record] point clouds: fgo-studio dataset render {cfg.out}")
    if cfg.json:
        print(json.dumps(summary), flush=True)
    return 0


def _ms(v) -> str:
    return "n/a" if v is None else f"{v:.1f} ms"


def bench_main(argv: list[str], prog: str = "fgo-studio bench record") -> int:
    from recorders.bench import main

    return main(argv, prog)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(record_main(sys.argv[1:]))
