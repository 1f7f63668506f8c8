"""The "Replay" panel: open a zarr dataset, pick an episode, scrub or play its frames.

Each frame restores the stored ``state`` (``env.set_state``) and redraws the scene, so a replay
shows exactly what was recorded, independent of the controller. A missing, corrupt or
mismatched dataset shows its error in the panel; the server keeps serving.
"""

from __future__ import annotations

import os

import numpy as np

from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.errors import DatasetError
from viewers.panels.base import PlayingPanel, md_escape

TICKER = "replay"


class ReplayPanel(PlayingPanel):
    """Dataset path, episode number, frame slider and Play/Pause.

    Attributes (written on the worker thread):
        store: the open :class:`~fgo_studio.data.store.ReplayStore`, or ``None``.
        episode: index of the loaded episode.
        states: ``(T, S)`` float64 states of the loaded episode.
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
        self.frame = 0
        self._want_frame: int | None = None
        self.path_input = gui.add_text("Dataset", initial_value=self._initial, hint="Path of a zarr dataset folder.")
        self.open_button = gui.add_button("Open")
        self.episode_input = gui.add_number("Episode", initial_value=0, min=0, max=0, step=1, disabled=True)
        self.frame_slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.play_button = gui.add_button("Play", disabled=True)
        self.add_status("No dataset open. Enter a path and press **Open**.")

        @self.open_button.on_click
        def _(_) -> None:
            self.stop()
            self.submit(self.open, self.path_input.value.strip())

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

        @self.play_button.on_click
        def _(_) -> None:
            if self.playing:
                self.stop()
            else:
                self.play()

    def start(self) -> None:
        if self._initial:  # after the Simulation panel's first reset, so the first frame stays shown
            self.submit(self.open, self._initial)

    # --- worker-thread work ----------------------------------------------------------------------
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
            task = store.attrs.get("task")
            if task != self.ctx.env.spec.name:
                raise DatasetError(
                    f"dataset {path!r} is for task {task!r} but the studio runs {self.ctx.env.spec.name!r}; "
                    f"restart with --task {task}"
                )
            if SIM_STATE_KEY not in store.keys():
                raise DatasetError(f"dataset {path!r} has no {SIM_STATE_KEY!r} key (simulator state) to replay; keys: {store.keys()}")
            if store.n_episodes == 0:
                raise DatasetError(f"dataset {path!r} has no episodes yet")
        except BaseException:
            store.close()
            raise
        self.store, self.last_error = store, None
        self.episode_input.max = store.n_episodes - 1
        self.load_episode(0)

    def load_episode(self, i: int) -> None:
        """Read episode ``i``'s states and show its first frame (worker thread)."""
        store = self.store
        if store is None:
            raise DatasetError("no dataset is open")
        if not 0 <= i < store.n_episodes:
            raise DatasetError(f"episode must be in [0, {store.n_episodes - 1}], got {i}")
        sl = store.episode_slice(i)
        states = np.asarray(store.read(SIM_STATE_KEY, sl.start, sl.stop), dtype=np.float64)
        expected = self.ctx.env.get_state().shape
        if states.ndim != 2 or states.shape[1:] != expected:
            raise DatasetError(f"episode {i} has states of shape {states.shape[1:]}, the {self.ctx.env.spec.name!r} env needs {expected}")
        self.episode, self.states = i, states
        with self.server.atomic():
            self.episode_input.value = i
            self.frame_slider.max = max(1, len(states) - 1)  # viser needs min < max
        self._set_enabled(True)
        self.show_frame(0)

    def show_frame(self, k: int) -> None:
        """Restore frame ``k`` of the loaded episode into the env and the scene (worker thread)."""
        k = int(np.clip(k, 0, len(self.states) - 1))
        self.ctx.activate(self)
        self.ctx.env.set_state(self.states[k])
        self.frame = k
        self.ctx.push_scene()
        self.frame_slider.value = k
        self.refresh()

    def _apply_wanted_frame(self) -> None:
        k, self._want_frame = self._want_frame, None
        if k is not None and self.store is not None:
            self.show_frame(k)

    def _tick(self) -> bool:
        if self.store is None or self.frame >= len(self.states) - 1:
            self._set_play_label("Play")
            return False
        self.show_frame(self.frame + 1)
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

    def _close_store(self) -> None:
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
            f"**{name}** · {store.n_episodes} episodes · task `{store.attrs.get('task')}`  \n"
            f"Episode **{self.episode}** · frame **{self.frame}** / {len(self.states) - 1}"
        )
