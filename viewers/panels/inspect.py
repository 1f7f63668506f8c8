"""The "Inspect" tab: scrub the reverse steps of two or more policies, all from the same ``x_T``.

Inputs: the default view's two checkpoints, the registry's baseline (DP3) and its default method
(FGO) (none: freshly initialised "untrained weights"), any number of extra checkpoints of any
registered method (*Add checkpoint*; the entry is named after the checkpoint's method, ``_2``,
``_3`` appended when the name is taken), an observation (the Simulation tab's live state or a
dataset frame) and a noise seed. The traces are computed on the **compute worker** (playback on
the sim worker keeps its rate) and cached per (checkpoints, observation, seed), so scrubbing
never recomputes.

For the selected step the tab shows, entry by entry in order (the first is the reference): the
four chunks as 3-D paths in the scene (executed part highlighted), per-dimension uPlot curves, the
DCT energy bars with ``f_base`` and ``f_t`` shaded and the energy fraction above ``f_t``, Haar
components, the band diagram with both branch outputs and their blend (entries whose method
``has_branches``), the schedules, and the numbers. Labels and colours come from
:mod:`fgo_studio.registry`. "Save .rrd" writes the same traces with :mod:`viewers.rerun.log`.

The per-entry widgets (path toggles, plots, schedules) are rebuilt when the set of traced entries
changes; the scene paths too.

A step change renders in the slider's callback: the per-step data is a few (16, 10) arrays per
entry, so computing and sending it takes milliseconds (``render_ms`` keeps the times for the
benchmark).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, get_method, method_label
from viewers.widgets.plot_scales import asinh_scale, cursor_line
from viewers.panels.base import Panel
from viewers.widgets.path_picker import PathPicker
from viewers.widgets.status import md_escape

log = logging.getLogger(__name__)

SIM_SOURCE = "Simulation tab (live state)"
DATASET_SOURCE = "Dataset frame"
ALL_DIMS = "all dimensions (energy sum)"
PLAY_TICKER = "inspect-play"
PLAY_PERIOD_S = 0.4
PATH_THICKNESS_M = 0.006
"""World thickness [m] of a chunk's path (x̂0's is 1.5×): visible beside the ~0.1 m wide gripper
(issue #27 found 2–3 mm paths too thin to see at the studio's camera distance)."""
NODE_SIZE_M = 0.022
"""World diameter [m] of a chunk's action nodes."""
"""Seconds per reverse step while playing."""
CACHE_SIZE = 8
DEFAULT_ENTRIES = ((DEFAULT_BASELINE, DEFAULT_BASELINE), (DEFAULT_METHOD, DEFAULT_METHOD))
"""``(entry name, method)`` of the default view: the baseline (reference) beside the default method."""
POLICIES = tuple(name for name, _ in DEFAULT_ENTRIES)
"""Entry names of the default view (each has its own checkpoint picker)."""
EXTRA = "extra"
"""Key of :meth:`InspectPanel.inputs` holding the added checkpoints, ``[(entry name, path), ...]``."""


def _css(rgb: tuple[int, int, int], alpha: float | None = None) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})" if alpha is None else f"rgba({rgb[0]},{rgb[1]},{rgb[2]},{alpha})"


def path_color(chunk: str, index: int = 1) -> tuple[int, int, int]:
    """Scene colour of a chunk's path for the entry at ``index``: the chunk's colour, darker for
    the reference (index 0), as is for the next entry, lighter for each further one."""
    from viewers.inspect.plots import lighten
    from viewers.rerun.log import COLORS

    c = np.asarray(COLORS[chunk], np.float64)
    if index == 0:
        return tuple(int(v) for v in c * 0.55)
    return lighten(COLORS[chunk], min(0.7, 0.35 * (index - 1))) if index > 1 else tuple(int(v) for v in c)


class InspectPanel(Panel):
    """Inputs, step slider with play/pause/first/last, view toggles, numbers, plots and Save .rrd.

    Attributes:
        traces: the shown :class:`~viewers.inspect.traces.TraceSet`, or ``None``.
        step: the shown reverse step (0 = first, noisiest).
        render_ms: recent step-change render times [ms] (slider change → scene and plots sent).
        computing: whether a trace computation is queued or running.
        pickers: the default view's checkpoint pickers by entry name (also attributes ``<name>_picker``).
        extras: the added checkpoints, ``[(entry name, path), ...]``, traced after the default two.
        entries: ``((entry name, method), ...)`` the per-entry widgets are built for.
        policy_toggles, plots: the per-entry "Show … paths" checkboxes and uPlot handles by entry name.
    """

    title = "Inspect"

    def build(self) -> None:
        from viewers.inspect.traces import CHUNK_LABELS, CHUNKS, action_dim_names

        gui = self.server.gui
        self.traces = None
        self.step = 0
        self.render_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self.computing = False
        self.computed = 0
        self._pairs: dict[tuple, Any] = {}
        self._cache: collections.OrderedDict[tuple, Any] = collections.OrderedDict()
        self._render_lock = threading.RLock()
        self._extras_lock = threading.Lock()
        self._nodes: dict[str, Any] = {}
        self._nodes_for: tuple = ()
        self._next_play = 0.0
        self.dims = action_dim_names(10)
        self.extras: list[tuple[str, str]] = []
        self._extra_methods: dict[str, str] = {}
        self.entries: tuple[tuple[str, str], ...] = ()
        self._widgets_for: tuple = ()
        self.policy_toggles: dict[str, Any] = {}
        self.plots: dict[str, dict[str, Any]] = {}
        self.schedule_plot = self.kfc_plot = None

        with gui.add_folder("Inputs"):
            self.pickers = {name: PathPicker(gui, f"{method_label(method)} checkpoint", self.ctx.runs_dir, "checkpoint")
                            for name, method in DEFAULT_ENTRIES}
            for name, picker in self.pickers.items():  # also attributes: the Train tab refreshes every PathPicker attribute
                setattr(self, f"{name}_picker", picker)
            self.extra_picker = PathPicker(gui, "Extra checkpoint", self.ctx.runs_dir, "checkpoint",
                                           hint="A checkpoint of any registered method to trace beside the two above.")
            self.add_button = gui.add_button("Add checkpoint", hint="Trace the extra checkpoint too (named after its method).")
            self.remove_button = gui.add_button("Remove extra checkpoints", disabled=True)
            self.extras_md = gui.add_markdown("", visible=False)
            self.source = gui.add_dropdown("Observation", options=(SIM_SOURCE, DATASET_SOURCE), initial_value=SIM_SOURCE)
            self.dataset_picker = PathPicker(gui, "Dataset", self.ctx.data_dir, "dataset")
            self.episode_input = gui.add_number("Episode", initial_value=0, min=0, step=1)
            self.frame_input = gui.add_number("Frame", initial_value=0, min=0, step=1)
            self.seed_input = gui.add_number("Noise seed", initial_value=0, min=0, step=1, hint="Seed of x_T (the same for all).")
            self.compute_button = gui.add_button("Compute traces", hint="Trace every checkpoint on the compute worker.")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.add_status("Choose checkpoints (none: untrained weights) and press **Compute traces**.")
        with gui.add_folder("Step"):
            self.slider = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0, disabled=True,
                                         hint="Reverse step: 0 = first (noisiest).")
            self.first_button = gui.add_button("First step", disabled=True)
            self.play_button = gui.add_button("Play steps", disabled=True)
            self.last_button = gui.add_button("Last step", disabled=True)
            self.step_md = gui.add_markdown("")
        with gui.add_folder("Show", expand_by_default=False) as self.show_folder:
            self.dim_dropdown = gui.add_dropdown("Dimension", options=tuple(self.dims), initial_value=self.dims[0])
            self.spectrum_of = gui.add_dropdown("Spectrum of", options=("chosen dimension", ALL_DIMS), initial_value="chosen dimension")
            self.chunk_toggles = {c: gui.add_checkbox(f"Show {CHUNK_LABELS[c]}", initial_value=True) for c in CHUNKS}
        with gui.add_folder("Numbers"):
            self.numbers_md = gui.add_markdown("")
        tabs = gui.add_tab_group()
        self.plot_tabs = {name: tabs.add_tab(name) for name in ("Chunks", "Spectrum", "Haar", "Bands", "Schedules")}
        with self.plot_tabs["Haar"]:
            self.haar_md = gui.add_markdown("")
        with self.plot_tabs["Bands"]:
            self.band_md = gui.add_markdown("")
        self._build_entry_widgets(DEFAULT_ENTRIES)
        self.save_path = gui.add_text("Save to", initial_value=str(self.ctx.workspace / "traces" / "trace.rrd"))
        self.save_button = gui.add_button("Save .rrd", disabled=True, hint="Write this trace with the Rerun logger.")
        self._wire()

    # --- per-entry widgets -----------------------------------------------------------------------
    def _build_entry_widgets(self, entries, horizon: int = 16) -> None:
        """(Re)build the toggles, plots and schedule plots for ``entries`` ``((name, method), ...)``
        of chunks of ``horizon`` steps; the old ones are removed (a toggle keeps its value for an
        entry that stays). Nothing is rebuilt when neither changed."""
        from viewers.inspect import plots as ip
        from viewers.inspect.chunk_views import haar_band_names
        from viewers.inspect.ladder import is_ladder_method
        from viewers.inspect.traces import CHUNKS, chunk_labels

        entries = tuple(entries)
        if (entries, horizon) == self._widgets_for:
            return
        gui = self.server.gui
        shown = {name: bool(h.value) for name, h in self.policy_toggles.items()}
        with self.server.atomic():
            for h in (*self.policy_toggles.values(), *(p for d in self.plots.values() for p in d.values()),
                      self.schedule_plot, self.kfc_plot):
                if h is not None:
                    h.remove()
            self.policy_toggles, self.plots = {}, {name: {} for name, _ in entries}
            with self.show_folder:
                for name, method in entries:
                    h = gui.add_checkbox(f"Show {ip.entry_label(name, method)} paths", initial_value=shown.get(name, True))
                    h.on_update(lambda _: self.show_step(self.step))
                    self.policy_toggles[name] = h
            bands = haar_band_names(horizon)
            for i, (name, method) in enumerate(entries):
                label, plots = ip.entry_label(name, method), self.plots[name]
                with self.plot_tabs["Chunks"]:
                    plots["chunks"] = self._uplot(f"{label} chunk (action units)", "chunk index",
                                                  [chunk_labels(method)[c] for c in CHUNKS],
                                                  # each entry has its own chart: full colours (the scene lightens 3rd+ entries)
                                                  [_css(path_color(c, min(i, 1))) for c in CHUNKS])
                with self.plot_tabs["Spectrum"]:
                    plots["dct"] = self._uplot(f"{label} DCT energy (normalised)", "frequency index",
                                               ["x_t", "x̂0", "< f_base", "≥ f_t"] if not is_ladder_method(method)
                                               else ["tokens in (x_t)", "handed on (x̂0)", "(no base band)", "≥ core[s]"],
                                               ["rgb(120,120,120)", "rgb(46,160,90)", "rgba(66,135,245,0.5)", "rgba(231,76,60,0.5)"],
                                               fills=["rgba(120,120,120,0.7)", "rgba(46,160,90,0.7)", "rgba(66,135,245,0.12)", "rgba(231,76,60,0.12)"],
                                               y_scale=asinh_scale(0.05))  # x̂0's DC (~11) beside bars < 1
                with self.plot_tabs["Haar"]:
                    plots["haar"] = self._uplot(f"{label} Haar components of x̂0 (action units)", "chunk index", bands)
                if get_method(method).has_branches:
                    with self.plot_tabs["Bands"]:
                        plots["branches"] = self._uplot(f"{label} branch outputs (normalised)", "chunk index",
                                                        ip.branch_series(method), ["rgb(66,135,245)", "rgb(245,166,35)", "rgb(20,20,20)"])
            with self.plot_tabs["Schedules"]:
                series, methods = ip.schedule_series(entries), dict(entries)
                names = [f"{ip.entry_label(n, methods[n])} {'f_t' if kind == 'f_t' else 'ω_t·N'}" for n, kind, _ in series]
                self.schedule_plot = self._uplot("f_t and ω_t·N per reverse step", "reverse step",
                                                 [*names, "current step"], [*(_css(c) for _, _, c in series), "rgb(120,120,120)"])
                kfc = next(((n, m) for n, m in entries if get_method(m).uses_cutoff), None)
                color = _css(ip.entry_colors(entries)[kfc[0]]) if kfc else "rgb(120,120,120)"
                self.kfc_plot = self._uplot(f"KFC bound f_max(k) over training timesteps{f' ({ip.entry_label(*kfc)})' if kfc else ''}",
                                            "k", ["f_max(k)", "this step's t"], [color, "rgb(120,120,120)"])
        self.entries, self._widgets_for = entries, (entries, horizon)

    # --- widgets ---------------------------------------------------------------------------------
    def _uplot(self, title: str, x_label: str, series: list[str], colors: list[str] | None = None,
               fills: list[str] | None = None, y_scale: Any = None) -> Any:
        import viser.uplot as uplot

        from viewers.widgets.live_plot import PALETTE

        colors = colors or list(PALETTE)
        ys = []
        for i, name in enumerate(series):
            s = uplot.Series(label=name, stroke=colors[i % len(colors)], width=2)
            if fills is not None:
                s["fill"] = fills[i]
                s["width"] = 1
            ys.append(s)
        return self.server.gui.add_uplot(
            data=tuple(np.zeros(1) for _ in range(len(series) + 1)), series=(uplot.Series(label=x_label), *ys),
            title=title, aspect=2.0, height=170,
            scales={"x": uplot.Scale(time=False, auto=True), "y": y_scale if y_scale is not None else uplot.Scale(auto=True)},
            legend=uplot.Legend(show=True))

    def _wire(self) -> None:
        self.compute_button.on_click(lambda _: self.request())
        self.add_button.on_click(lambda _: self.add_checkpoint())
        self.remove_button.on_click(lambda _: self.remove_extras())
        self.slider.on_update(lambda _: self.show_step(int(self.slider.value)))
        self.first_button.on_click(lambda _: self.set_step(0))
        self.last_button.on_click(lambda _: self.set_step(self.n_steps - 1))
        self.play_button.on_click(lambda _: self.toggle_play())
        self.save_button.on_click(lambda _: self.compute(self.save, self.save_path.value))
        for h in (self.dim_dropdown, self.spectrum_of, *self.chunk_toggles.values()):
            h.on_update(lambda _: self.show_step(self.step))

    @property
    def n_steps(self) -> int:
        return 0 if self.traces is None else self.traces.n_steps

    # --- extra checkpoints -----------------------------------------------------------------------
    def add_checkpoint(self, path: str | None = None):
        """Append ``path`` (default: the *Extra checkpoint* picker's) to the traced entries, named
        after its method (``_2``, ``_3`` when taken); reads it on the compute worker. Returns the
        future of the entry name; the next *Compute traces* traces it."""
        return self.compute(self._add_checkpoint, path if path is not None else self.extra_picker.value)

    def _add_checkpoint(self, path: str | None) -> str:
        from fgo_studio.checkpoint import load_checkpoint
        from viewers.studio.paths import client_checkpoint
        from fgo_studio.errors import CheckpointError
        from viewers.inspect.plots import entry_label, unique_entry_name

        if not path:
            raise CheckpointError("choose a checkpoint under Extra checkpoint (or type its path) before Add checkpoint")
        path = str(client_checkpoint(self.ctx.workspace, path))  # inside the workspace, a checkpoint file
        method = load_checkpoint(path).config.policy
        with self._extras_lock:
            name = unique_entry_name(method, [n for n, _ in DEFAULT_ENTRIES] + [n for n, _ in self.extras])
            self.extras.append((name, str(path)))
            self._extra_methods[name] = method
        self._show_extras()
        self.set_status(f"Added {md_escape(entry_label(name, method))} ({md_escape(str(path))}); "
                        "press **Compute traces** to trace it.")
        return name

    def remove_extras(self) -> None:
        """Forget every added checkpoint (the next *Compute traces* traces the default two)."""
        with self._extras_lock:
            self.extras.clear()
            self._extra_methods.clear()
        self._show_extras()
        self.set_status("Extra checkpoints removed; press **Compute traces** to trace the default two.")

    def _show_extras(self) -> None:
        from viewers.inspect.plots import entry_label

        with self._extras_lock:
            extras = list(self.extras)
        lines = [f"- **{md_escape(entry_label(n, self._extra_methods.get(n, n)))}**: {md_escape(str(p))}" for n, p in extras]
        with self.server.atomic():
            self.extras_md.content = ("Extra checkpoints (traced after the two above):  \n" + "\n".join(lines)) if extras else ""
            self.extras_md.visible = bool(extras)
            self.remove_button.disabled = not extras

    # --- computing (compute worker) --------------------------------------------------------------
    def inputs(self) -> dict[str, Any]:
        """What the input widgets say now: a path (or ``None``) per default entry, the added
        checkpoints under :data:`EXTRA`, the observation and the seed."""
        with self._extras_lock:
            extras = list(self.extras)
        return {**{name: picker.value for name, picker in self.pickers.items()}, EXTRA: extras,
                "source": "dataset" if self.source.value == DATASET_SOURCE else "sim",
                "dataset": self.dataset_picker.value, "episode": int(self.episode_input.value),
                "frame": int(self.frame_input.value), "seed": int(self.seed_input.value)}

    def request(self, **overrides: Any):
        """Queue a trace computation of the current inputs (``overrides`` replace some); returns the future."""
        args = {**self.inputs(), **overrides}
        self.computing = True
        self.compute_button.disabled = True
        self.progress.visible, self.progress.value = True, 0.0
        self.set_status("Queued on the compute worker…")
        fut = self.compute(self.compute_traces, args)

        def done(f) -> None:
            self.computing = False
            self.compute_button.disabled = False
            self.progress.visible = False

        fut.add_done_callback(done)
        return fut

    @staticmethod
    def specs(a: dict[str, Any]) -> list[tuple[str, str | None, str | None]]:
        """The :func:`~viewers.inspect.traces.load_policies` specs of inputs ``a``: the default entries
        (their method checked), then the added checkpoints (their method read from the file)."""
        return [*((name, a.get(name) or None, method) for name, method in DEFAULT_ENTRIES),
                *((name, path, None) for name, path in a.get(EXTRA) or ())]

    def _pair(self, a: dict[str, Any]):
        from fgo_studio.errors import DatasetError
        from viewers.inspect import traces as ins

        specs = self.specs(a)
        key = (tuple(specs), a["source"], a["dataset"] if a["source"] == "dataset" else None)
        for _, path, _ in specs:
            if path:
                key += ins._file_key(path)
        if key in self._pairs:
            return self._pairs[key]
        shapes = stats = None
        action_dim = 10
        if not any(path for _, path, _ in specs):
            if a["source"] == "dataset":
                if not a["dataset"]:
                    raise DatasetError("choose a dataset for the observation (or switch to the Simulation tab's live state)")
                shapes, stats, action_dim = ins.untrained_inputs_from_dataset(a["dataset"])
            else:
                shapes, stats, action_dim = self.ctx.sim.submit(ins.untrained_inputs_from_env, self.ctx.env).result(timeout=60)
        pair = ins.load_policies(specs, obs_shapes=shapes, action_dim=action_dim, stats=stats)
        self._pairs = {key: pair}  # keep one loaded set: checkpoints can be large
        return pair

    def _observation(self, a: dict[str, Any], pair):
        from fgo_studio.errors import DatasetError
        from viewers.inspect import traces as ins

        keys, to = list(pair.cfg.obs_shape_dict), pair.cfg.n_obs_steps
        if a["source"] == "dataset":
            if not a["dataset"]:
                raise DatasetError("choose a dataset for the observation (or switch to the Simulation tab's live state)")
            return ins.observation_from_dataset(a["dataset"], a["episode"], a["frame"], keys, to)
        sim = self.ctx.panel("Simulation")
        label = f"sim {self.ctx.env.spec.name} seed {getattr(sim, 'seed', '?')} step {getattr(sim, 't', '?')}"
        return self.ctx.sim.submit(ins.observation_from_env, self.ctx.env, keys, to, label).result(timeout=60)

    def _checked_paths(self, a: dict[str, Any]) -> dict[str, Any]:
        """``a`` with its client-typed paths checked and resolved (:mod:`viewers.studio.paths`):
        checkpoints and the dataset inside the workspace (relative: to it, its ``runs/`` or ``data/``)."""
        from viewers.studio.paths import client_checkpoint, client_dataset

        ws, out = self.ctx.workspace, dict(a)
        for name, _ in DEFAULT_ENTRIES:
            if out.get(name):
                out[name] = str(client_checkpoint(ws, out[name]))
        out[EXTRA] = [(n, str(client_checkpoint(ws, p))) for n, p in out.get(EXTRA) or ()]
        if out.get("source") == "dataset" and out.get("dataset"):
            out["dataset"] = str(client_dataset(ws, out["dataset"], (self.ctx.options.get("dataset"),)))
        return out

    def compute_traces(self, a: dict[str, Any]):
        """Load, observe, trace (or take the cached traces) and show step 0 (compute worker)."""
        from viewers.inspect.traces import UNTRAINED, compute_traces

        t0 = time.perf_counter()
        a = self._checked_paths(a)
        self.set_status("Loading checkpoints…")
        pair = self._pair(a)
        obs = self._observation(a, pair)
        key = (pair.key, obs.key, a["seed"])
        cached = key in self._cache
        if cached:
            self._cache.move_to_end(key)
            tp = self._cache[key]
        else:
            def progress(frac: float, msg: str) -> None:
                self.progress.value = 100.0 * (0.1 + 0.9 * frac)
                self.set_status(f"{md_escape(msg)}… ({obs.label})")

            tp = compute_traces(pair, obs, a["seed"], progress)
            self._cache[key] = tp
            while len(self._cache) > CACHE_SIZE:
                self._cache.popitem(last=False)
        self.computed += 0 if cached else 1
        self._show_robot(obs)
        self._install(tp)
        untrained = f" · **{UNTRAINED}**" if any(t.label == UNTRAINED for t in tp.traces.values()) else ""
        self.set_status(f"Traces of {md_escape(obs.label)}, seed {tp.seed}, {len(tp.traces)} entries{untrained} · "
                        f"{'from the cache' if cached else f'{time.perf_counter() - t0:.2f} s'}")
        return tp

    def _show_robot(self, obs) -> None:
        """Stand the robot at the observation's state when it belongs to this task."""
        if obs.key[:1] == ("sim",) or obs.state is None or obs.task != self.ctx.env.spec.name:
            return
        self.ctx.activate(self)

        def put() -> None:
            self.ctx.env.set_state(obs.state)
            self.ctx.push_scene()

        self.submit(put)

    def _install(self, tp) -> None:
        from viewers.inspect.plots import trace_entries

        with self._render_lock:
            self.traces = tp
            n = tp.n_steps
            self._build_entry_widgets(trace_entries(tp), tp.reference.horizon)
            with self.server.atomic():
                self.slider.max = max(1, n - 1)
                self.slider.disabled = n < 2
                for b in (self.first_button, self.play_button, self.last_button, self.save_button):
                    b.disabled = False
            self._ensure_nodes()
            if int(self.slider.value) == 0:
                self.show_step(0)
            else:
                self.slider.value = 0  # the callback shows step 0

    def save(self, path: str) -> Path:
        """Write the shown traces to ``path`` (.rrd) with the Rerun logger (compute worker)."""
        from fgo_studio.errors import FGOStudioError
        from viewers.rerun.log import write_trace_rrd
        from viewers.studio.paths import client_output

        path = client_output(self.ctx.workspace, path, ".rrd", "Save to")  # inside the workspace, a .rrd file
        if self.traces is None:
            raise FGOStudioError("compute traces first; there is nothing to save yet")
        out = write_trace_rrd(path, self.traces)
        self.set_status(f"Saved {md_escape(str(out))}; open it with `rerun {md_escape(str(out))}`")
        return out

    # --- stepping (any thread) -------------------------------------------------------------------
    def set_step(self, step: int) -> None:
        if self.traces is not None:
            self.slider.value = int(np.clip(step, 0, self.n_steps - 1))

    def toggle_play(self) -> None:
        if self.ctx.compute.is_ticking(PLAY_TICKER):
            self.stop_play()
            return
        if self.step >= self.n_steps - 1:
            self.set_step(0)
        self._next_play = time.monotonic() + PLAY_PERIOD_S
        self.play_button.label = "Pause steps"
        self.ctx.compute.set_ticker(PLAY_TICKER, self._play_tick)

    def stop_play(self) -> None:
        self.ctx.compute.set_ticker(PLAY_TICKER, None)
        self.play_button.label = "Play steps"

    def _play_tick(self) -> bool:
        if time.monotonic() < self._next_play:
            return True
        self._next_play += PLAY_PERIOD_S
        if self.traces is None or self.step >= self.n_steps - 1:
            self.play_button.label = "Play steps"
            return False
        self.set_step(self.step + 1)
        return True

    def close(self) -> None:
        self.ctx.compute.set_ticker(PLAY_TICKER, None)

    # --- rendering -------------------------------------------------------------------------------
    def _ensure_nodes(self) -> None:
        """Scene paths for every traced entry, ``/inspect/<entry>/<chunk>/{path,nodes}``; rebuilt
        (the old ones removed) when the entries or the horizon change."""
        from viewers.inspect.traces import CHUNKS

        tp = self.traces
        want = (tp.names, tp.reference.horizon)
        if self._nodes and self._nodes_for == want:
            return
        for h in self._nodes.values():
            h.remove()
        self._nodes = {}
        scene = self.server.scene
        n = tp.reference.horizon
        for i, p in enumerate(tp.names):
            for c in CHUNKS:
                col = path_color(c, i)
                self._nodes[f"{p}/{c}/path"] = scene.add_line_segments(
                    f"/inspect/{p}/{c}/path", np.zeros((n - 1, 2, 3), np.float32), col, thickness=PATH_THICKNESS_M * (1.5 if c == "x0_hat" else 1.0))
                self._nodes[f"{p}/{c}/nodes"] = scene.add_point_cloud(
                    f"/inspect/{p}/{c}/nodes", np.zeros((n, 3), np.float32), np.tile(np.asarray(col, np.uint8), (n, 1)),
                    point_size=NODE_SIZE_M, point_shape="circle", precision="float32")
        self._nodes_for = want

    def node_positions(self, policy: str, chunk: str) -> np.ndarray:
        """World positions ``(N, 3)`` of a path's nodes as last sent to the browsers."""
        return np.asarray(self._nodes[f"{policy}/{chunk}/nodes"].points, np.float64).copy()

    def dim(self) -> int:
        return self.dims.index(self.dim_dropdown.value)

    def spectrum_dim(self) -> int | None:
        return None if self.spectrum_of.value == ALL_DIMS else self.dim()

    def show_step(self, step: int) -> None:
        """Send step ``step`` of the traces to the scene and the plots (timed into :attr:`render_ms`)."""
        from viewers.inspect import plots as ip
        from viewers.inspect.traces import CHUNKS
        from viewers.rerun.log import COLORS

        t0 = time.perf_counter()
        with self._render_lock:
            tp = self.traces
            if tp is None:
                return
            step = int(np.clip(step, 0, tp.n_steps - 1))
            self.step = step
            d, sd = self.dim(), self.spectrum_dim()
            with self.server.atomic():
                for i, (p, t) in enumerate(tp.traces.items()):
                    s = min(step, t.n_steps - 1)
                    ex = t.executed
                    show_p = self.policy_toggles[p].value
                    for c in CHUNKS:
                        pts = np.ascontiguousarray(t.action[c][s][:, :3], np.float32)
                        path, nodes = self._nodes[f"{p}/{c}/path"], self._nodes[f"{p}/{c}/nodes"]
                        visible = show_p and self.chunk_toggles[c].value
                        path.points = np.stack([pts[:-1], pts[1:]], axis=1)
                        colors = np.tile(np.asarray(path_color(c, i), np.uint8), (len(pts), 1))
                        if c == "x0_hat":  # the part the controller executes, [To−1, To−1+Ta)
                            colors[ex] = COLORS["executed"]
                        nodes.points, nodes.colors = pts, colors
                        path.visible = nodes.visible = visible
                    plots = self.plots[p]
                    plots["chunks"].data = ip.chunk_curves(t, s, d)
                    plots["dct"].data = ip.dct_bars(t, s, sd)
                    plots["haar"].data = ip.haar_curves(t, s, d)
                    if "branches" in plots:
                        plots["branches"].data = ip.branch_curves(t, s, d)
                sc = ip.schedules_curves(tp, step)  # its last series is the marker: a vertical cursor line instead
                self.schedule_plot.data = cursor_line(sc[0], sc[1:-1], step, 0.0, float(tp.reference.horizon))
                k = ip.kfc_trace(tp)
                if k is not None:
                    kc = ip.kfc_curve(k.config, int(k.timesteps[min(step, k.n_steps - 1)]))
                    self.kfc_plot.data = cursor_line(kc[0], kc[1:-1], int(k.timesteps[min(step, k.n_steps - 1)]), 0.0,
                                                     float(k.config.horizon))
                self.band_md.content = ip.bands_markdown(tp, step)
                nums = ip.step_numbers(tp, step, sd)
                self.numbers_md.content = ip.numbers_markdown(tp, step, sd, nums)
                self.haar_md.content = ip.haar_markdown(tp, step, sd, nums)
                self.step_md.content = self._step_text(tp, step)
        self.render_ms.append((time.perf_counter() - t0) * 1e3)

    def _step_text(self, tp, step: int) -> str:
        from viewers.inspect.chunk_views import energy_above
        from viewers.inspect.ladder import is_ladder
        from viewers.inspect.plots import md_label

        lines = [f"Step **{step}** / {tp.n_steps - 1}"]
        for t in tp.traces.values():
            s = min(step, t.n_steps - 1)
            above = energy_above(t.normalised["x_t"][s], t.cutoffs[s], self.spectrum_dim())
            if is_ladder(t):  # one step per ladder iteration (FreqPolicy): the iteration's cut-off core[s]
                lines.append(f"{md_label(t)}: iteration {s} · core[{s}] = **{int(t.cutoffs[s])}** · "
                             f"x_t energy ≥ core[{s}] {above:.1%} · {md_escape(_weights_label(t.label))}")
                continue
            lines.append(f"{md_label(t)}: t = {int(t.timesteps[s])} · f_t = **{int(t.cutoffs[s])}** · "
                         f"ω_t = **{float(t.weights[s]):.3f}** · x_t energy ≥ f_t {above:.1%} · "
                         f"{md_escape(_weights_label(t.label))}")
        return "  \n".join(lines)


def _weights_label(label: str) -> str:
    return label if not label.endswith(".pt") else Path(label).parent.parent.name + "/" + Path(label).name


__all__ = ["DEFAULT_ENTRIES", "InspectPanel", "path_color"]
