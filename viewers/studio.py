"""``fgo-studio studio``: open the FGO Studio in the browser.

    .venv/bin/fgo-studio studio                       # lift task on http://127.0.0.1:8080
    .venv/bin/fgo-studio studio --task stack --dataset data/stack.zarr
    .venv/bin/fgo-studio studio --host 0.0.0.0        # reachable from other machines

It prints the URL and serves until Ctrl-C.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class StudioConfig:
    """Open the FGO Studio (simulation and dataset replay) in the browser."""

    host: str = "127.0.0.1"
    """Interface to bind: 127.0.0.1 serves this machine only; 0.0.0.0 serves the network."""
    port: int = 8080
    """Port to serve on (the next free one is taken when it is busy; 0 picks any free one)."""
    task: str = "lift"
    """Simulation task (a key of fgo_studio.sim.TASKS)."""
    dataset: str | None = None
    """Optional zarr dataset folder to open in the Replay panel at start."""

    def __post_init__(self) -> None:
        from fgo_studio.sim.tasks import get_task

        get_task(self.task)  # ConfigError listing the tasks
        if not 0 <= self.port <= 65535:
            from fgo_studio.errors import ConfigError

            raise ConfigError(f"port must be in [0, 65535], got {self.port=}")


def main(argv: list[str], prog: str = "fgo-studio studio") -> int:
    """Parse ``argv``, start the studio, print its URL and serve until Ctrl-C."""
    import tyro

    cfg = tyro.cli(StudioConfig, args=argv, prog=prog)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import time

    from viewers.app import StudioApp

    print(f"{prog}: building the {cfg.task!r} scene …", flush=True)
    app = StudioApp(task=cfg.task, host=cfg.host, port=cfg.port, dataset=cfg.dataset, verbose=False)
    try:
        where = " (all interfaces)" if cfg.host in ("0.0.0.0", "::", "") else ""
        print(f"{prog}: FGO Studio is running at {app.url}{where}. Press Ctrl-C to stop.", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print(f"\n{prog}: stopping", flush=True)
    finally:
        app.close()
    return 0
