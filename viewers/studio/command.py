"""``fgo-studio studio``: open the FGO Studio in the browser.

    .venv/bin/fgo-studio studio                       # lift task on http://127.0.0.1:8080, ./fgo-workspace
    .venv/bin/fgo-studio studio --workspace ~/fgo     # datasets in ~/fgo/data, runs and jobs in ~/fgo/runs
    .venv/bin/fgo-studio studio --task stack --dataset data/stack.zarr
    .venv/bin/fgo-studio studio --host 0.0.0.0        # reachable from other machines, with a login token
    .venv/bin/fgo-studio studio --host 0.0.0.0 --certfile cert.pem --keyfile key.pem   # over https
    .venv/bin/fgo-studio studio --light-scene         # for a browser without a GPU (software WebGL)

The terminal shows the URL, the workspace and job progress (a line when a job of the workspace
starts or ends) and real warnings. robosuite's own start-up chatter (the private macro file, the
controller components a Panda lacks, optional packages) goes to ``WORKSPACE/studio.log`` at
debug level instead, unless ``--verbose``. It serves until Ctrl-C or SIGTERM; jobs keep running after it.

Off loopback every browser needs a token (``--token``, or one generated and printed in the URL
to open); it is checked by :mod:`viewers.studio.auth` before viser's protocol is spoken.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import threading
from dataclasses import dataclass
from pathlib import Path

from fgo_studio.sim.tasks import DEFAULT_TASK

log = logging.getLogger("viewers.studio.command")

ROBOSUITE_LOGGER = "robosuite_logs"
"""The logger robosuite writes its console messages to (``robosuite.utils.log_utils``)."""


class _ToDebugLog(logging.Filter):
    """On robosuite's logger: re-log each record at debug level under ``viewers.studio.command.robosuite``, drop the original."""

    def __init__(self) -> None:
        super().__init__()
        self.target = logging.getLogger("viewers.studio.command.robosuite")
        self.routed = 0

    def filter(self, record: logging.LogRecord) -> bool:
        self.routed += 1
        self.target.debug("[robosuite %s] %s", record.levelname, record.getMessage())
        return False


def setup_logging(workspace: Path, verbose: bool) -> _ToDebugLog | None:
    """Terminal: warnings (everything with ``verbose``); ``workspace/studio.log``: everything.

    Call before robosuite is imported: its import-time warnings are then routed too. Returns the
    filter installed on robosuite's logger (``None`` with ``verbose``).
    """
    root = logging.getLogger()
    root.setLevel(logging.DEBUG)
    console = logging.StreamHandler()
    console.setLevel(logging.DEBUG if verbose else logging.WARNING)
    console.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    workspace.mkdir(parents=True, exist_ok=True)
    logfile = logging.FileHandler(workspace / "studio.log")
    logfile.setLevel(logging.DEBUG)
    logfile.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.addHandler(console)
    root.addHandler(logfile)
    for noisy in ("websockets", "asyncio", "PIL", "matplotlib", "urllib3", "httpx"):
        logging.getLogger(noisy).setLevel(logging.INFO)
    if verbose:
        from fgo_studio.sim.env import VERBOSE_ENV

        os.environ[VERBOSE_ENV] = "1"  # SimEnv lets robosuite's warnings through
        logging.getLogger(ROBOSUITE_LOGGER).propagate = False  # robosuite prints them itself
        return None
    flt = _ToDebugLog()
    logging.getLogger(ROBOSUITE_LOGGER).addFilter(flt)
    return flt


@contextlib.contextmanager
def quiet_stdout(on: bool):
    """While ``on``: what is printed to stdout goes to the debug log instead."""
    if not on:
        yield
        return
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            yield
    finally:
        for line in buf.getvalue().splitlines():
            if line.strip():
                log.debug("stdout: %s", line)


def watch_jobs(jobs, stop: threading.Event, prog: str, interval_s: float = 2.0) -> threading.Thread:
    """A daemon thread printing one line whenever a job of ``jobs`` appears or changes state."""

    def loop() -> None:
        seen: dict[str, str] = {}
        first = True
        while not stop.is_set():
            try:
                for j in jobs.tick():  # the studio's heartbeat: settles ended jobs, starts queued ones
                    if seen.get(j.id) != j.state:
                        if not (first and j.state in ("finished", "failed", "cancelled")):
                            extra = f": {j.error}" if j.error else ""
                            print(f"{prog}: job {j.id} ({j.kind}) {j.state}{extra}", flush=True)
                        seen[j.id] = j.state
            except Exception:  # noqa: BLE001 - a torn job.json must not end the watcher
                log.debug("job watcher", exc_info=True)
            first = False
            stop.wait(interval_s)

    t = threading.Thread(target=loop, name="studio-job-watch", daemon=True)
    t.start()
    return t


@dataclass(frozen=True)
class StudioConfig:
    """Open the FGO Studio (simulation and dataset replay) in the browser."""

    host: str = "127.0.0.1"
    """Interface to bind: 127.0.0.1 serves this machine only; 0.0.0.0 serves the network."""
    port: int = 8080
    """Port to serve on (the next free one is taken when it is busy; 0 picks any free one)."""
    task: str = DEFAULT_TASK
    """Simulation task (a key of fgo_studio.sim.TASKS)."""
    dataset: str | None = None
    """Optional zarr dataset folder to open in the Replay panel at start."""
    workspace: str = "fgo-workspace"
    """The studio's folder: datasets in WORKSPACE/data, runs and background jobs in WORKSPACE/runs (created)."""
    verbose: bool = False
    """Show robosuite's start-up messages and debug logs in the terminal (otherwise they go to WORKSPACE/studio.log)."""
    token: str | None = None
    """Token browsers must pass as ?token= (generated and printed when binding off loopback; never empty)."""
    certfile: str | None = None
    """TLS certificate (PEM); with --keyfile the studio serves https and wss."""
    keyfile: str | None = None
    """TLS private key (PEM) of --certfile."""
    light_scene: bool = False
    """Start with the light 3-D scene for browsers without a GPU (no shadows or environment map, collision meshes,
    half pixel ratio in the printed URL); the studio's Display folder toggles it (viewers.studio.light_scene)."""

    def __post_init__(self) -> None:
        from fgo_studio.sim.tasks import get_task

        get_task(self.task)  # ConfigError listing the tasks
        if not 0 <= self.port <= 65535:
            from fgo_studio.errors import ConfigError

            raise ConfigError(f"port must be in [0, 65535], got {self.port=}")


SHUTDOWN_TIMEOUT_S = float(os.environ.get("FGO_STUDIO_SHUTDOWN_TIMEOUT_S", "20"))
"""Seconds Ctrl-C may take to close the studio (workers, panels, viser, the env) and leave the
process; after that the thread stacks go to ``studio.log`` and the process exits with 0.
Nothing is lost that way: jobs run in their own processes and every store commits atomically."""


def exit_watchdog(prog: str, log_path: Path, timeout: float = SHUTDOWN_TIMEOUT_S) -> threading.Thread:
    """Start a daemon thread that ends the process if it is still alive ``timeout`` s from now.

    It writes every thread's stack to ``log_path`` first (``faulthandler``), so a shutdown that hung
    says where. A process that exits in time takes the daemon thread with it.
    """
    import faulthandler
    import time

    def run() -> None:
        time.sleep(timeout)
        try:
            with open(log_path, "a") as f:
                f.write(f"\n{prog}: shutdown still running after {timeout:.0f} s; thread stacks:\n")
                f.flush()
                faulthandler.dump_traceback(file=f, all_threads=True)
            print(f"{prog}: shutdown took over {timeout:.0f} s; exiting (thread stacks in {log_path})", flush=True)
        finally:
            os._exit(0)

    t = threading.Thread(target=run, name="studio-exit-watchdog", daemon=True)
    t.start()
    return t


def install_stop_signals() -> None:
    """Ctrl-C (SIGINT) and SIGTERM both stop the studio the same way (``KeyboardInterrupt``).

    Set explicitly because a process started in the background by a non-interactive shell
    (``cmd &`` in a script) inherits SIGINT as *ignored*, and Python then installs no
    KeyboardInterrupt handler: such a studio never stopped on SIGINT (seen in CI). Call from the
    main thread.
    """
    import signal

    def interrupt(signum, frame) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, interrupt)


def main(argv: list[str], prog: str = "fgo-studio studio") -> int:
    """Parse ``argv``, start the studio, print its URL and serve until Ctrl-C."""
    import tyro

    cfg = tyro.cli(StudioConfig, args=argv, prog=prog)
    from viewers.studio.auth import studio_token, tls_context

    # Here, not in StudioConfig: the front door prints a ConfigError as one line (tyro would box it).
    studio_token(cfg.host, cfg.token)  # an empty token
    tls_context(cfg.certfile, cfg.keyfile)  # one of the two, or an unreadable certificate
    os.environ.setdefault("MUJOCO_GL", "egl")
    import time

    workspace = Path(cfg.workspace).expanduser().resolve()
    setup_logging(workspace, cfg.verbose)  # before robosuite is imported (by viewers.studio.app's imports)
    from viewers.studio.app import StudioApp

    # One try from the first statement on: a SIGINT between two blocks (right after a print, say,
    # on a loaded machine) used to escape both and end the studio with 130 instead of stopping it.
    stop = threading.Event()
    app = None
    try:
        # Before anything is built: the HTTP server answers while the scene is still being built,
        # and a SIGINT in that window was lost when the studio had inherited SIGINT as ignored.
        install_stop_signals()
        print(f"{prog}: workspace {workspace} (datasets in data/, runs and jobs in runs/)", flush=True)
        print(f"{prog}: building the {cfg.task!r} scene …", flush=True)
        with quiet_stdout(not cfg.verbose):  # viser prints its banner box whatever `verbose` says
            app = StudioApp(task=cfg.task, host=cfg.host, port=cfg.port, dataset=cfg.dataset, verbose=cfg.verbose,
                            workspace=workspace, token=cfg.token, certfile=cfg.certfile, keyfile=cfg.keyfile,
                            light_scene=cfg.light_scene)
        from viewers.studio.light_scene import light_url

        shown = light_url if cfg.light_scene else (lambda u: u)  # the light scene's URL halves the pixel ratio
        if cfg.host in ("0.0.0.0", "::", ""):
            from recorders.net import reachable_hosts

            others = ", ".join(shown(app.url_for(h)) for h in reachable_hosts(cfg.host))
            print(f"{prog}: FGO Studio is running at {shown(app.url)} (all interfaces; from other machines: {others}). "
                  f"Press Ctrl-C to stop.", flush=True)
        else:
            print(f"{prog}: FGO Studio is running at {shown(app.url)}"
                  f"{' (light scene)' if cfg.light_scene else ''}. Press Ctrl-C to stop.", flush=True)
        if app.token:
            print(f"{prog}: browsers need the token in that URL (it is set as a cookie on first open)", flush=True)
        watch_jobs(app.ctx.jobs, stop, prog)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print(f"\n{prog}: " + ("stopped while starting" if app is None else "stopping (background jobs keep running)"), flush=True)
    finally:
        stop.set()
        # covers app.close() and the interpreter's exit; threads of a half-built app must not keep it alive
        exit_watchdog(prog, workspace / "studio.log")
        if app is not None:
            with quiet_stdout(not cfg.verbose):
                app.close()
    return 0
