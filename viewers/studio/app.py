"""``StudioApp``: the viser server, the task's MuJoCo scene in the browser, and the panels.

The app owns one :class:`~fgo_studio.sim.env.SimEnv` and two :class:`~viewers.studio.workers.Worker`
threads: the **sim worker**, the only thread that touches the env and pushes the scene, paced at
the task's control rate; and the **compute worker** for policy inference, denoising traces and
file I/O, so a trace that takes seconds on a CPU never stalls playback. Panels live in tabs of
one tab group in the control panel, built in the order of :data:`viewers.panels.PANELS`; each
receives a :class:`~viewers.studio.context.StudioContext`, not the app.

The scene is mjviser's :class:`ViserMujocoScene` of robosuite's compiled model. robosuite puts
collision geoms in group 0, visual meshes in group 1 and controller target markers in group 2;
only group 1 is shown, and no sites.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fgo_studio.sim.tasks import DEFAULT_TASK

if TYPE_CHECKING:
    from fgo_studio.sim.env import SimEnv

log = logging.getLogger(__name__)

VISUAL_GEOM_GROUPS = (1,)
"""MuJoCo geom groups drawn in the browser (robosuite: 0 collision, 1 visual, 2 target markers)."""

CAMERA_POSITION = (0.95, -0.8, 1.45)
"""Initial browser camera position, world frame [m]: in front of the table, to the robot's right."""
CAMERA_LOOK_AT = (-0.2, 0.0, 0.95)
"""Initial point the browser camera looks at, world frame [m] (above the table centre)."""


class StudioApp:
    """The studio: a viser server showing one task, with the panels of :data:`viewers.panels.PANELS`.

    Args:
        task: task registry key (``fgo_studio.sim.TASKS``).
        host: interface to bind (``127.0.0.1`` = this machine only).
        port: port to bind; 0 picks a free one; a busy port makes viser try the next ones.
        dataset: optional dataset folder that the Replay panel opens at start.
        env: an already built env to use instead of building one (it is closed by :meth:`close`).
        verbose: let viser print its own start-up banner.
        workspace: the studio's folder (datasets in ``data/``, runs and jobs in ``runs/``; created).
        panels: panel classes to build, in tab order (default :data:`viewers.panels.PANELS`).
        token: token browsers must present (``?token=``); ``None``: none on loopback, generated
            otherwise; empty: ``ConfigError``. Checked by :class:`~viewers.studio.auth.AuthFront`.
        certfile, keyfile: PEM certificate and key: serve https/wss (through the front).
        light_scene: start with the light scene (:mod:`viewers.studio.light_scene`: no shadows,
            no environment map, collision meshes for fine bodies); the Display folder toggles it.
    """

    def __init__(
        self,
        task: str = DEFAULT_TASK,
        host: str = "127.0.0.1",
        port: int = 8080,
        dataset: str | os.PathLike | None = None,
        env: "SimEnv | None" = None,
        verbose: bool = True,
        workspace: str | os.PathLike = "fgo-workspace",
        panels: "list[type] | None" = None,
        token: str | None = None,
        certfile: str | None = None,
        keyfile: str | None = None,
        light_scene: bool = False,
    ) -> None:
        import viser
        from mjviser import ViserMujocoScene

        from fgo_studio.data.sim_env import make_dataset_env
        from trainers.jobs.manager import JobManager
        from viewers.studio.context import StudioContext
        from viewers.panels import PANELS
        from viewers.studio.light_scene import LightScene, prepare_model
        from viewers.studio.scene_colors import scene_model
        from viewers.studio.tab_layers import TabLayers
        from viewers.studio.workers import Worker
        from viewers.studio.auth import AuthFront, studio_token, tls_context

        # Before anything is built: a bad token or certificate is a configuration error.
        self.token = studio_token(host, token)
        tls = tls_context(certfile, keyfile)
        self.front: AuthFront | None = None
        # The model's random parameters (Lift's cube size) come from the datasets' model seed, so an
        # episode recorded here renders and replays in the same model as generated ones.
        self.env = env if env is not None else make_dataset_env(task, obs_mode="lowdim")
        fronted = self.token is not None or tls is not None  # viser stays on loopback behind the front
        self.server = viser.ViserServer(host="127.0.0.1" if fronted else host, port=0 if fronted else port,
                                        label="FGO Studio", verbose=verbose)
        self.host = host
        self._closed = False
        self.scene_updates = 0
        self._scene_lock = threading.Lock()
        try:
            if fronted:
                self.front = AuthFront(self.server.get_port(), host, port, self.token, tls)
                self.front.start()
            self.server.gui.configure_theme(control_width="large")  # plots and tables need the room (issue #27: ~300 px plots at "medium")
            # a copy of the model whose textured boxes carry their texture's colour (viewers.studio.scene_colors)
            model = scene_model(self.env.raw.sim.model._model)
            coarse = prepare_model(model)  # collision geoms of fine-mesh bodies coloured for the light scene
            self.scene = ViserMujocoScene(self.server, model, num_envs=1)
            self._show_only_visual_geoms()
            self.light = LightScene(self.server, self.scene, coarse)
            if light_scene:
                self.light.apply(True)
            view = getattr(self.env, "studio_view", None)  # an env's own viewpoint (the Adroit tasks: table at z = 0)
            self.server.initial_camera.position = view[0] if view else CAMERA_POSITION
            self.server.initial_camera.look_at = view[1] if view else CAMERA_LOOK_AT
            self.worker = Worker(rate_hz=self.env.spec.control_freq, on_error=self._on_worker_error, name="studio-sim")
            self.compute = Worker(rate_hz=self.env.spec.control_freq, on_error=self._on_worker_error, name="studio-compute")
            self.workspace = Path(workspace).expanduser().resolve()
            (self.workspace / "data").mkdir(parents=True, exist_ok=True)
            self.ctx = StudioContext(
                server=self.server, env=self.env, sim=self.worker, compute=self.compute,
                jobs=JobManager(self.workspace / "runs"), workspace=self.workspace,
                push_scene=self.push_scene, notify=self.notify, scene=self.scene,
                options={"dataset": dataset},
            )
            self.server.gui.add_markdown(f"**FGO Studio** · task `{self.env.spec.name}`")
            self.light.attach_gui(light_scene)  # the software-WebGL notice and Display ▸ Light scene
            tabs = self.server.gui.add_tab_group()
            classes = PANELS if panels is None else panels
            # each tab's scene layer (/replay, /inspect, ...) exists before its panel draws (viewers.studio.tab_layers)
            self.layers = TabLayers(self.server, [cls.title for cls in classes])
            for cls in classes:
                self.ctx.panels.append(cls(self.ctx, tabs))
            self.layers.attach(self.ctx.panels)
            for p in self.ctx.panels:  # in tab order: Simulation's first reset comes before Replay opens
                p.start()
        except BaseException:
            self.close()
            raise

    # --- scene ---------------------------------------------------------------------------------
    def _show_only_visual_geoms(self) -> None:
        scene = self.scene
        scene.camera_tracking_enabled = False  # the world frame stays put; the table is the reference
        groups = getattr(self.env, "visual_geom_groups", VISUAL_GEOM_GROUPS)  # Adroit: 0-2 (objects in group 0)
        scene.geom_groups_visible = [g in groups for g in range(6)]
        scene.site_groups_visible = [False] * 6
        # mjviser has no public setter for the group lists; this is what its own group GUI calls.
        with scene._update_lock:
            scene._sync_visibilities()

    def push_scene(self) -> None:
        """Send the env's current body poses to the browsers (call on the worker thread)."""
        with self._scene_lock:
            self.scene.update_from_mjdata(self.env.raw.sim.data._data)
            self.scene_updates += 1

    def body_handle_name(self, body: str, group: int = 1) -> str:
        """Scene node name of a moving body's geoms in ``group`` (``/bodies/<body>/group<g>``)."""
        return f"/bodies/{body}/group{group}"

    def scene_node(self, name: str):
        """The viser scene handle named ``name``; raise ``KeyError`` listing the body nodes."""
        nodes = self.server.scene._handle_from_node_name
        if name not in nodes:
            bodies = sorted(n for n in nodes if n.startswith("/bodies/"))
            raise KeyError(f"scene node {name!r} not found; available: {bodies}")
        return nodes[name]

    def scene_position(self, body: str) -> np.ndarray:
        """World position ``(3,)`` [m] of ``body`` as last sent to the browsers."""
        return np.asarray(self.scene_node(self.body_handle_name(body)).batched_positions[0], dtype=np.float64).copy()

    # --- panels --------------------------------------------------------------------------------
    @property
    def panels(self) -> list:
        """The built panels in tab order."""
        ctx = getattr(self, "ctx", None)
        return [] if ctx is None else ctx.panels

    def panel(self, key):
        """The panel of class ``key`` or titled ``key`` (see :meth:`StudioContext.panel`)."""
        return self.ctx.panel(key)

    @property
    def simulation(self):
        return self.ctx.panel("Simulation")

    @property
    def replay(self):
        return self.ctx.panel("Replay")

    def activate(self, panel) -> None:
        """``panel`` takes over the simulator: every other panel stops playing."""
        self.ctx.activate(panel)

    def notify(self, title: str, body: str, color: str | None = None) -> None:
        """Show a notification in every connected browser."""
        for client in self.server.get_clients().values():
            try:
                client.add_notification(title, body, color=color, auto_close_seconds=10.0)
            except Exception:  # pragma: no cover - a client that just left
                log.debug("notification to client %s failed", client.client_id, exc_info=True)

    def _on_worker_error(self, label: str, e: BaseException) -> None:
        from fgo_studio.errors import FGOStudioError

        # one line; a panel's own error (FGOStudioError) already had its line from Panel.show_error
        log.log(logging.DEBUG if isinstance(e, FGOStudioError) else logging.WARNING, "studio: %s failed: %s", label,
                f"{type(e).__name__}: {e}" if not isinstance(e, FGOStudioError) else e)

    # --- life cycle ----------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port browsers connect to (the front's when there is one)."""
        return self.front.port if self.front is not None else self.server.get_port()

    def url_for(self, host: str | None = None) -> str:
        """The URL to open, with ``?token=`` when one is required; ``host`` replaces the bound one."""
        if host is None:
            host = "127.0.0.1" if self.host in ("0.0.0.0", "") else ("::1" if self.host == "::" else self.host)
        host = f"[{host}]" if ":" in host else host
        scheme = "https" if self.front is not None and self.front.ssl_context is not None else "http"
        return f"{scheme}://{host}:{self.port}" + (f"/?token={self.token}" if self.token else "")

    @property
    def url(self) -> str:
        """The URL to open on this machine (loopback for a wildcard bind), with the token."""
        return self.url_for()

    def close(self) -> None:
        """Stop the workers, close the panels and the env, stop the server (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for name in ("worker", "compute"):
            w = getattr(self, name, None)
            if w is not None:
                log.debug("studio close: %s worker", name)
                w.close()
        for p in reversed(self.panels):
            log.debug("studio close: panel %s", p.title)
            try:
                p.close()
            except Exception:  # noqa: BLE001 - one panel's failure must not keep the rest open
                log.exception("studio: closing panel %s failed", p.title)
        try:
            if self.front is not None:
                log.debug("studio close: auth front")
                self.front.stop()
            log.debug("studio close: viser server")
            self.server.stop()
        finally:
            log.debug("studio close: env")
            self.env.close()
            log.debug("studio close: done")

    def __enter__(self) -> "StudioApp":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
