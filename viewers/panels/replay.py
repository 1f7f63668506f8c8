"""The "Replay" panel: open a zarr dataset, pick an episode, scrub or play its frames.

Each frame restores the stored ``sim_state`` (``env.set_state``) and redraws the scene, so a replay
shows exactly what was recorded, independent of the controller. A dataset without a simulator
state (DP3's own zarrs) replays without the simulator: each frame shows its point cloud (with
``pc_color`` when present) in the scene instead. A missing, corrupt or
mismatched dataset shows its error in the panel; the server keeps serving.
"""

from __future__ import annotations

import os

import numpy as np

from fgo_studio.config import is_point_cloud_key
from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.errors import DatasetError
from viewers.panels.base import PlayingPanel, md_escape

TICKER = "replay"
CLOUD_NODE = "/replay/point_cloud"
"""Scene node of the point cloud shown when a dataset has no simulator state."""


class ReplayPanel(PlayingPanel):
    """Dataset path, episode number, frame slider and Play/Pause.

    Attributes (written on the worker thread):
        store: the open :class:`~fgo_studio.data.store.ReplayStore`, or ``None``.
        episode: index of the loaded episode.
        states: ``(T, S)`` float64 states of the loaded episode (``(T, 0)`` when it has none).
        clouds, colors: ``(T, P, 3)`` points and uint8 colours shown instead when the dataset has
            no simulator state (DP3's own zarrs), else ``None``.
        frame: index of the frame shown.
    """

    ticker = TICKER

    title = "Replay"

    def build(self) -> None:
        gui = self.server.gui
        dataset = self.ctx.options.get("dataset")
        self._initial = "" if dataset is None else os.fspath(dataset)
        self.store = None
        self.episode = 0
        self.states = np.zeros((0, 0))
        self.cloud_key: str | None = None  # the cloud shown when the dataset has no simulator state
        self.clouds: np.ndarray | None = None  # (T, P, 3) when replaying without the simulator
        self.colors: np.ndarray | None = None  # (T, P, 3) uint8
        self._cloud_node = None
        self.frame = 0
        self._want_frame: int | None = None
        self.path_input = gui.add_text("Dataset", initial_value=self._initial, hint="Path of a zarr dataset folder.")
        self.open_button = gui.add_button("Open")
        self.episode_input = gui.add_number("Episode", initial_value=0, min=0, max=0, step=1, disabled=True)
        self.frame_slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.play_button = gui.add_button("Play", disabled=True)
        self.add_status("No dataset open. Enter a path and press **Open**.")
        from viewers.panels.replay_extras import ReplayExtras

        self.extras = ReplayExtras(self)  # episode list, speed, clouds, trail, plots, low-pass preview

        @self.open_button.on_click
        def _(_) -> None:
            self.stop()
            self.submit(self.open_typed, self.path_input.value.strip())

        # Server-side assignments (``event.client is None``) come from this panel's own updates.
        @self.episode_input.on_update
        def _(event) -> None:
            if event.client is not None and self.store is not None:
                self.stop()
                self.submit(self.load_episode, int(self.episode_input.value))

        @self.frame_slider.on_update
        def _(event) -> None:
            if event.client is None or self.store is None:
                return
            pending = self._want_frame is not None
            self._want_frame = int(self.frame_slider.value)
            if not pending:  # coalesce a fast drag into one job
                self.submit(self._apply_wanted_frame)

        self.play_button.on_click(lambda _: self.toggle_play())

    def start(self) -> None:
        if self._initial:  # after the Simulation panel's first reset, so the first frame stays shown
            self.submit(self.open, self._initial)

    # --- worker-thread work ----------------------------------------------------------------------
    def open_typed(self, typed: str) -> None:
        """Open the dataset a client typed: inside the workspace only, relative to it or its ``data/``
        (:mod:`viewers.studio.paths`); the ``--dataset`` of the command line goes to :meth:`open`."""
        from viewers.studio.paths import client_dataset

        if not typed:
            raise DatasetError("no dataset path given; enter the folder of a zarr dataset")
        self.open(str(client_dataset(self.ctx.workspace, typed)))

    def open(self, path: str) -> None:
        """Open the dataset at ``path`` read-only and show its first episode (worker thread)."""
        from fgo_studio.data.store import ReplayStore

        self._close_store()
        self._set_enabled(False)
        if not path:
            raise DatasetError("no dataset path given; enter the folder of a zarr dataset")
        self.set_status(f"Opening {md_escape(path)} …")
        store = ReplayStore.open(path, mode="r")
        try:
            self.cloud_key = None
            clouds = sorted(k for k in store.keys() if is_point_cloud_key(k))
            if SIM_STATE_KEY not in store.keys() and (clouds or store.format == "dp3"):
                # no simulator state (DP3's own zarrs): replay its point clouds alone
                if not clouds:
                    raise DatasetError(f"dataset {path!r} has neither a {SIM_STATE_KEY!r} key (simulator state) nor a point cloud "
                                       f"to replay; keys: {store.keys()}")
                self.cloud_key = clouds[0]
            task = store.attrs.get("task")
            if self.cloud_key is None and task != self.ctx.env.spec.name:
                raise DatasetError(
                    f"dataset {path!r} is for task {task!r} but the studio runs {self.ctx.env.spec.name!r}; "
                    f"restart with --task {task}"
                )
            if self.cloud_key is None and store.n_episodes and SIM_STATE_KEY not in store.keys():
                raise DatasetError(f"dataset {path!r} has no {SIM_STATE_KEY!r} key (simulator state) to replay; keys: {store.keys()}")
            if store.n_episodes == 0:
                raise DatasetError(f"dataset {path!r} has no episodes yet")
        except BaseException:
            store.close()
            raise
        self.store, self.last_error = store, None
        self.episode_input.max = store.n_episodes - 1
        self.extras.on_open(store)
        self.load_episode(0)

    def load_episode(self, i: int) -> None:
        """Read episode ``i``'s states and show its first frame (worker thread)."""
        store = self.store
        if store is None:
            raise DatasetError("no dataset is open")
        if not 0 <= i < store.n_episodes:
            raise DatasetError(f"episode must be in [0, {store.n_episodes - 1}], got {i}")
        sl = store.episode_slice(i)
        if self.cloud_key is not None:
            self._load_clouds(store, i, sl)
            return
        self.clouds = self.colors = None
        self._remove_cloud()
        states = np.asarray(store.read(SIM_STATE_KEY, sl.start, sl.stop), dtype=np.float64)
        expected = self.ctx.env.get_state().shape
        if states.ndim != 2 or states.shape[1:] != expected:
            raise DatasetError(f"episode {i} has states of shape {states.shape[1:]}, the {self.ctx.env.spec.name!r} env needs {expected}")
        self.episode, self.states = i, states
        with self.server.atomic():
            self.episode_input.value = i
            self.frame_slider.max = max(1, len(states) - 1)  # viser needs min < max
        self._set_enabled(True)
        self.frame = 0
        self.extras.on_episode(store, i, sl)
        self.show_frame(0)

    def _load_clouds(self, store, i: int, sl: slice) -> None:
        clouds = np.asarray(store.read(self.cloud_key, sl.start, sl.stop), dtype=np.float32)
        colors = None
        color_key = "pc_color" + self.cloud_key[len("point_cloud"):]
        if color_key in store.keys():
            c = np.asarray(store.read(color_key, sl.start, sl.stop), dtype=np.float32)[..., :3]
            if c.shape[-1] == 3:
                colors = np.clip(c if c.max() > 1.0 else c * 255.0, 0, 255).astype(np.uint8)
        if colors is None:
            colors = np.broadcast_to(np.array([40, 110, 220], np.uint8), clouds.shape).copy()
        self.episode, self.clouds, self.colors = i, clouds, colors
        self.states = np.zeros((len(clouds), 0))  # frame count; there is no simulator state
        with self.server.atomic():
            self.episode_input.value = i
            self.frame_slider.max = max(1, len(clouds) - 1)
        self._set_enabled(True)
        self.show_frame(0)

    def _remove_cloud(self) -> None:
        if self._cloud_node is not None:
            self._cloud_node.remove()
            self._cloud_node = None

    def show_frame(self, k: int) -> None:
        """Restore frame ``k`` of the loaded episode into the env and the scene (worker thread)."""
        k = int(np.clip(k, 0, len(self.states) - 1))
        if self.clouds is not None:  # no simulator state: draw the frame's cloud
            self._cloud_node = self.server.scene.add_point_cloud(CLOUD_NODE, points=self.clouds[k], colors=self.colors[k],
                                                                 point_size=0.006)
            self.frame = k
            self.frame_slider.value = k
            self.refresh()
            return
        self.ctx.activate(self)
        self.ctx.env.set_state(self.states[k])
        self.frame = k
        self.ctx.push_scene()
        self.frame_slider.value = k
        self.extras.on_frame(k)
        self.refresh()

    def _apply_wanted_frame(self) -> None:
        k, self._want_frame = self._want_frame, None
        if k is not None and self.store is not None:
            self.show_frame(k)

    def _tick(self) -> bool:
        if self.store is None or self.frame >= len(self.states) - 1:
            self._set_play_label("Play")
            return False
        n = self.extras.frames_to_advance()  # the Speed slider: 0.25 × … 4 × the control rate
        if n:
            self.show_frame(self.frame + n)
        return True

    # --- control (any thread) --------------------------------------------------------------------
    def play(self) -> None:
        """Play from the current frame (from the start when at the last frame)."""
        if self.store is None:
            return
        self.ctx.activate(self)
        if self.frame >= len(self.states) - 1:
            self.submit(self.show_frame, 0)
        self._start_playing()

    def close(self) -> None:
        self.stop()
        self._close_store()
        self.extras.close()

    def _close_store(self) -> None:
        self._remove_cloud()
        self.clouds = self.colors = None
        if self.store is not None:
            self.store.close()
            self.store = None

    def _set_enabled(self, on: bool) -> None:
        with self.server.atomic():
            for h in (self.episode_input, self.frame_slider, self.play_button):
                h.disabled = not on

    def refresh(self) -> None:
        store = self.store
        if store is None:
            return
        name = md_escape(os.path.basename(os.path.normpath(store.path)))
        self.set_status(
            f"**{name}** · {store.n_episodes} episodes · task `{store.attrs.get('task')}`"
            + (f" · `{self.cloud_key}` without the simulator (no simulator state)" if self.clouds is not None else "") + "  \n"
            f"Episode **{self.episode}** · frame **{self.frame}** / {len(self.states) - 1}"
        )
