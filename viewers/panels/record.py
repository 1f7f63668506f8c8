"""The "Record" tab: record demonstrations in the studio's scene with the browser gizmo, the
browser keyboard (viser hotkeys) or a VR pose stream, through :class:`recorders.session.RecordingSession`.

Start opens (or continues) the dataset and starts the session; it then steps on the sim worker
as a ticker at the control rate, states first. Save / Discard / Re-record / Reset drive its state
machine, and so do the source's own events (VR buttons, the P/F/R/Y keys). Stop ends the session
and queues the existing render job, which fills in the point clouds from the stored states; a
line under the status shows that job while it runs (:class:`viewers.studio.jobs_view.TabJobs`).
The tab shows the episode list, the loop jitter, the stream address, its connection state and
the rejected-message counts. "Live point clouds" shows the clouds of the current state at
:data:`LIVE_CLOUD_HZ`, for display only: the sim worker only copies the state (microseconds), and
a separate render env on the compute worker turns it into clouds, so recording never waits on
rendering and a frame still rendering when the next is due is skipped, not queued. The end-effector target is drawn in the scene: a gizmo you drag
(gizmo input) or a frame that follows the target (other inputs).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from viewers.panels.base import Panel, md_escape
from viewers.studio.jobs_view import TabJobs

TICKER = "record"
INPUTS = ("gizmo", "keyboard", "vr")
LIVE_CLOUD_HZ = 2.0
"""Rate of the live point-cloud display while recording [Hz] (display only, never stored)."""


class RecordPanel(Panel):
    """Record tab. Attributes (read anywhere): ``session`` (or None), ``source``, ``hotkeys``
    (key -> viser command handle), ``gizmo`` (transform controls handle)."""

    title = "Record"

    def build(self) -> None:
        from recorders.sources.keyboard import KeyboardConfig

        gui = self.server.gui
        self.session = None
        self.source = None
        self.key_config = KeyboardConfig()
        self._last_tick: float | None = None
        self._seen_resets = -1
        self._ticks = 0
        self.max_steps: int | None = None
        """Step limit of an episode for the next session (None: the session's default, 3 × the
        task's episode length); at the limit the episode is saved by itself."""
        self.input = gui.add_dropdown("Input", INPUTS, initial_value="gizmo",
                                      hint="gizmo: drag the target in the scene; keyboard: the keys below; vr: a pose stream")
        self.out = gui.add_text("Dataset", initial_value=str(Path(self.ctx.data_dir) / "teleop.zarr"),
                                hint="Created, or continued when it exists (same task).")
        self.vr_port = gui.add_number("VR port", initial_value=8765, min=0, max=65535, step=1,
                                      hint="Port of ws://127.0.0.1:PORT/ws and of the WebXR page (0: any free port).")
        self.live_clouds = gui.add_checkbox("Live point clouds", initial_value=False,
                                            hint=f"Show the cameras' point clouds of the current state at {LIVE_CLOUD_HZ:g} Hz "
                                                 "(display only; rendered on the compute worker, never stored).")
        self._render_env = None
        self._cloud_pending = False
        self.live_cloud_frames = 0
        """Live cloud frames drawn so far (for tests and the status line)."""
        self.render_after = gui.add_checkbox("Render point clouds after", initial_value=True,
                                             hint="When the session stops, queue the job that renders point clouds from the stored states.")
        self.start_button = gui.add_button("Start recording", hint="Open the dataset and record from the chosen input.")
        self.save_button = gui.add_button("Save episode", disabled=True)
        self.discard_button = gui.add_button("Discard episode", disabled=True)
        self.rerecord_button = gui.add_button("Re-record", disabled=True, hint="Restart the episode in progress from its placement; right after a save, remove the episode just saved and record it again.")
        self.reset_button = gui.add_button("Reset scene", disabled=True, hint="Drop this episode and reset to a new placement.")
        self.success_button = gui.add_button("Mark success", disabled=True)
        self.stop_button = gui.add_button("Stop session", disabled=True, hint="Close the dataset and queue the point-cloud render job.")
        self.add_status("Choose an input and press **Start recording**.")
        # the point-cloud render jobs this tab queued: one progress line each while it runs
        self.job_lines = TabJobs(gui, lambda r: r.kind == "render")
        self.stream_md = gui.add_markdown("")
        self.episodes_md = gui.add_markdown("")
        with gui.add_folder("Key map (keyboard input)", expand_by_default=False):
            gui.add_markdown("  \n".join(f"`{k}` {md_escape(line[6:].strip())}"
                                         for k, line in zip(self.key_config.keys(), self.key_config.help_lines())))
        self.hotkeys = {}
        for key, action in self.key_config.keymap:
            cmd = gui.add_command(f"Record: {action}", description=f"Record tab, keyboard input: {action}", hotkey=key)
            cmd.on_trigger(lambda _e, k=key: self._key(k))
            self.hotkeys[key] = cmd
        self.gizmo = self.server.scene.add_transform_controls("/record/gizmo", scale=0.15, visible=False, depth_test=False)
        self.target_frame = self.server.scene.add_frame("/record/target", axes_length=0.08, axes_radius=0.004, visible=False)

        @self.gizmo.on_update
        def _(event) -> None:
            from recorders.sources.gizmo import GizmoSource

            if isinstance(self.source, GizmoSource):
                self.source.set_target(np.asarray(self.gizmo.position), np.asarray(self.gizmo.wxyz))

        @self.live_clouds.on_update
        def _(_) -> None:
            if not self.live_clouds.value:  # hide what was drawn; a frame in flight redraws nothing after
                self.compute(self._hide_live_clouds)

        @self.start_button.on_click
        def _(_) -> None:
            self.ctx.activate(self)
            self.submit(self.open, str(self.input.value), str(self.out.value), int(self.vr_port.value))

        for button, name in ((self.save_button, "save"), (self.discard_button, "discard"), (self.rerecord_button, "rerecord"),
                             (self.reset_button, "reset"), (self.success_button, "success")):
            button.on_click(lambda _e, n=name: self.command(n))

        @self.stop_button.on_click
        def _(_) -> None:
            self.ctx.sim.set_ticker(TICKER, None)
            self.submit(self.finish)

    # --- any thread ------------------------------------------------------------------------------
    def command(self, name: str) -> None:
        if self.session is not None:
            self.session.command(name)

    def _key(self, key: str) -> None:
        from recorders.sources.keyboard import KeyboardSource

        if isinstance(self.source, KeyboardSource) and self.session is not None:
            self.source.press(key)

    def pause(self) -> None:
        """Another panel takes the simulator: stop stepping (the session stays open, unsaved steps kept)."""
        self.ctx.sim.set_ticker(TICKER, None)

    def close(self) -> None:
        self.pause()
        if self.session is not None:
            try:
                self.ctx.sim.submit(self.finish).result(timeout=10)
            except Exception:  # the worker is already gone: close here
                self._close_session()
        if self._render_env is not None:
            self._render_env.close()
            self._render_env = None

    # --- compute worker --------------------------------------------------------------------------
    def _hide_live_clouds(self) -> None:
        for name, handle in list(self.server.scene._handle_from_node_name.items()):
            if name.startswith("/record/live_cloud/"):
                handle.remove()

    def _draw_live_clouds(self, state: np.ndarray) -> int:
        """Render the point clouds of ``state`` in the render env and draw them (compute worker).

        Returns the number of points drawn. The render env is built on first use (a few
        seconds) with the datasets' model seed, so its clouds match what ``dataset render``
        stores later.
        """
        from fgo_studio.config import is_point_cloud_key
        from fgo_studio.data.sim_env import make_dataset_env

        try:
            if self._render_env is None:
                self._render_env = make_dataset_env(self.ctx.env.spec.name, obs_mode="pointcloud")
            env = self._render_env
            env.set_state(state)
            obs = env.observe()
            n = 0
            for i, key in enumerate(sorted(k for k in obs if is_point_cloud_key(k))):
                pts = np.asarray(obs[key], dtype=np.float32)
                colour = np.array([(40, 160, 230), (240, 140, 40), (90, 200, 90)][i % 3], dtype=np.uint8)
                self.server.scene.add_point_cloud(f"/record/live_cloud/{key}", points=pts,
                                                  colors=np.broadcast_to(colour, pts.shape).copy(), point_size=0.004)
                n += len(pts)
            self.live_cloud_frames += 1
            return n
        finally:
            self._cloud_pending = False

    # --- sim worker ------------------------------------------------------------------------------
    def open(self, kind: str, out: str, port: int) -> None:
        """Start a session from input ``kind`` into dataset ``out`` (sim worker); ``out`` is a client's
        path: inside the workspace, a bare name in its ``data/`` (:mod:`viewers.studio.paths`)."""
        from recorders.session import RecordingSession, SessionConfig
        from viewers.studio.paths import client_new_dataset

        out = str(client_new_dataset(self.ctx.workspace, out))  # before a session or a server starts
        if self.session is not None:
            self.finish()
        source = self._make_source(kind, port)
        source.start()
        try:
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            session = RecordingSession(self.ctx.env, source, SessionConfig(out=out, realtime=True, max_steps=self.max_steps),
                                       log=lambda line: self.ctx.notify("Record", line))
            if hasattr(source, "session_state"):  # the pose stream tells its clients what the session does
                source.session_state = lambda: session.state
        except Exception:
            source.close()
            raise
        # Everything the tab shows for the session is set up before the session is published, so a
        # reader that sees `self.session` also sees its gizmo or target frame.
        self.gizmo.visible = kind == "gizmo"
        self.target_frame.visible = kind != "gizmo"
        self.source = source
        self._seen_resets = -1
        self.session = session
        self._enable(True)
        self._last_tick = None
        self._follow_target(force=True)
        self.refresh()
        self.ctx.sim.set_ticker(TICKER, self._tick)

    def _make_source(self, kind: str, port: int):
        if kind == "gizmo":
            from recorders.sources.gizmo import GizmoSource

            return GizmoSource()
        if kind == "keyboard":
            from recorders.sources.keyboard import KeyboardSource

            return KeyboardSource(self.key_config)
        if kind == "vr":
            from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource

            return PoseStreamSource(PoseStreamConfig(port=port))
        from fgo_studio.errors import ConfigError

        raise ConfigError(f"input must be one of {INPUTS}, got {kind!r}")

    def _tick(self) -> bool:
        s = self.session
        if s is None:
            return False
        now = time.monotonic()
        if self._last_tick is not None:  # the worker paces the ticks: jitter = |interval − period|
            interval = now - self._last_tick
            s.timing.jitter.append(abs(interval - s.spec.dt))
            s.timing.dropped += max(0, int(round(interval / s.spec.dt)) - 1)  # whole periods with no step
        self._last_tick = now
        alive = s.step(now)
        self.ctx.push_scene()
        self._ticks += 1
        if self.live_clouds.value and not self._cloud_pending and self._ticks % max(1, round(1 / (LIVE_CLOUD_HZ * s.spec.dt))) == 0:
            self._cloud_pending = True  # at most one frame in flight: a slow render skips frames
            self.compute(self._draw_live_clouds, self.ctx.env.get_state())
        self._follow_target(force=s.resets != self._seen_resets)
        if self._ticks % 5 == 0:
            self.refresh()
        if not alive:
            self.finish()
            return False
        return True

    def _follow_target(self, force: bool = False) -> None:
        from recorders.sources.gizmo import wxyz_from_matrix

        s = self.session
        pos, R, _ = s.target
        q = wxyz_from_matrix(R)
        if force:  # a new episode: the gizmo starts at the robot's pose
            self._seen_resets = s.resets
            self.gizmo.position, self.gizmo.wxyz = pos, q
        if self.target_frame.visible and (force or self._ticks % 4 == 0):
            self.target_frame.position, self.target_frame.wxyz = pos, q

    def finish(self) -> None:
        """End the session: close the dataset and the source, queue the render job (sim worker)."""
        s = self.session
        if s is None:
            return
        saved, out = len(s.saved), s.config.out
        self._close_session()
        if saved and self.render_after.value:
            try:
                rec = self.ctx.jobs.submit("render", {"argv": [out]})
                self.ctx.notify("Record", f"{saved} episodes saved; point clouds queued as job {rec.id}")
                threading.Thread(target=self._follow_jobs, name="studio-record-jobs", daemon=True).start()
            except Exception as e:
                self.show_error(e)
        self.refresh()

    def _follow_jobs(self, interval_s: float = 1.0) -> None:
        """Update the render jobs' progress lines every ``interval_s`` until none is queued or running."""
        while True:
            try:
                if not self.job_lines.update(self.ctx.jobs.list()):
                    return
            except Exception:  # noqa: BLE001 - a display thread: log, stop
                import logging

                logging.getLogger(__name__).exception("Record: job progress failed")
                return
            time.sleep(interval_s)

    def _close_session(self) -> None:
        s, src = self.session, self.source
        self.session = None
        try:
            if s is not None:
                s.close()
        finally:
            if src is not None:
                src.close()
            self.source = None
            self._enable(False)
            self.gizmo.visible = self.target_frame.visible = False
        self._final = s

    def _enable(self, on: bool) -> None:
        for b in (self.save_button, self.discard_button, self.rerecord_button, self.reset_button, self.success_button, self.stop_button):
            b.disabled = not on
        self.start_button.disabled = on
        self.input.disabled = self.out.disabled = self.vr_port.disabled = self.render_after.disabled = on

    # --- display ---------------------------------------------------------------------------------
    def refresh(self) -> None:
        s = self.session if self.session is not None else getattr(self, "_final", None)
        if s is None:
            return
        st = s.status()
        t = st["timing"]
        jit = t["jitter_ms"]
        jtxt = "n/a" if jit["p99"] is None else f"p50 {jit['p50']:.1f} ms · p99 {jit['p99']:.1f} ms"
        state = st["state"] if self.session is not None else "closed"
        self.set_status(
            f"Task `{s.spec.name}` · input **{s.source.name}** · **{state}**  \n"
            f"Episode steps **{st['episode_steps']}** · saved **{st['saved']}** (dataset: {st['dataset_episodes']}) · "
            f"discarded {st['discarded']}  \nLoop jitter {jtxt} · dropped steps {t['dropped']} · limited steps {st['limited_steps']}"
        )
        src = st["source"]
        if src.get("source") == "vr":
            rej = ", ".join(f"{k} {v}" for k, v in sorted(src["rejected"].items())) or "none"
            self.stream_md.content = (
                f"Stream `{md_escape(src['address'])}` · page `{md_escape(src['page'])}`  \n"
                f"{'connected' if src['connected'] else 'not connected'} · stream {src['stream']} · "
                f"{'**engaged**' if src['engaged'] else 'disengaged'}  \n"
                f"Messages: {src['accepted']} accepted · rejected: {md_escape(rej)}"
            )
        else:
            self.stream_md.content = ""
        rows = [f"{r.index}: {r.steps} steps · {'success' if r.success else 'no success'} · {r.source}" for r in s.saved[-8:]]
        self.episodes_md.content = ("Saved this session:  \n" + "  \n".join(rows)) if rows else ""
