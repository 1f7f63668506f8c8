"""``StudioContext``: the small set of things a studio panel may use.

A panel never sees the whole :class:`~viewers.studio.app.StudioApp`; it gets this context:

- ``server``: the viser server (GUI and scene);
- ``env``: the task's :class:`~fgo_studio.sim.env.SimEnv`, touched **only** on the sim worker;
- ``sim``: the sim worker (:class:`~viewers.studio.workers.Worker` paced at the control rate, 20 Hz):
  reset, step, replayed states, scene pushes;
- ``compute``: the compute worker: policy inference, denoising traces, file I/O, anything that
  may take seconds and must never stall playback;
- ``jobs``: the :class:`~trainers.jobs.manager.JobManager` over ``workspace/runs``;
- ``workspace``: the studio's folder, with datasets under ``data/`` and runs and jobs under
  ``runs/``;
- ``push_scene()``, ``notify()``, ``activate()`` and ``panel()`` (find another panel).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    import viser

    from fgo_studio.sim.env import SimEnv
    from trainers.jobs.manager import JobManager
    from viewers.panels.base import Panel
    from viewers.studio.workers import Worker


@dataclass
class StudioContext:
    """What a panel receives (see the module docstring)."""

    server: "viser.ViserServer"
    env: "SimEnv"
    sim: "Worker"
    compute: "Worker"
    jobs: "JobManager"
    workspace: Path
    push_scene: Callable[[], None]
    """Send the env's body poses to the browsers; call on the sim worker."""
    notify: Callable[..., None]
    """``notify(title, body, color=None)``: a notification in every connected browser."""
    panels: list["Panel"] = field(default_factory=list)
    """The built panels, in tab order (filled by the app while it builds them)."""
    scene: Any = None
    """mjviser's ``ViserMujocoScene`` of the env's model."""
    options: dict[str, Any] = field(default_factory=dict)
    """Start-up options of the studio command for the panels (``dataset``: open it in Replay)."""

    @property
    def data_dir(self) -> Path:
        """``workspace/data``: where datasets are made and looked for."""
        return self.workspace / "data"

    @property
    def runs_dir(self) -> Path:
        """``workspace/runs``: run folders and background jobs."""
        return self.workspace / "runs"

    def activate(self, panel: "Panel") -> None:
        """``panel`` takes over the simulator: every other panel stops playing."""
        for p in self.panels:
            if p is not panel:
                p.pause()

    def panel(self, key: "type | str") -> "Panel":
        """The built panel of class ``key`` or with title ``key``; ``KeyError`` lists the panels."""
        for p in self.panels:
            if (isinstance(key, str) and p.title == key) or (isinstance(key, type) and isinstance(p, key)):
                return p
        raise KeyError(f"no panel {key!r}; panels: {[p.title for p in self.panels]}")
