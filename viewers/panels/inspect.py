"""The "Inspect" tab: scrub FGO's reverse steps beside DP3's, both from the same ``x_T``.

Inputs: a DP3 and an FGO checkpoint (none: freshly initialised "untrained weights"), an
observation (the Simulation tab's live state or a dataset frame) and a noise seed. Both traces
are computed on the **compute worker** (playback on the sim worker keeps its rate) and cached per
(checkpoints, observation, seed), so scrubbing never recomputes.

For the selected step the tab shows, DP3 and FGO one above the other: the four chunks as 3-D
paths in the scene (executed part highlighted), per-dimension uPlot curves, the DCT energy bars
with ``f_base`` and ``f_t`` shaded and the energy fraction above ``f_t``, Haar components, the
band diagram with both branch outputs and their blend, the schedules, and the numbers. "Save
.rrd" writes the same trace with :mod:`viewers.rerun_log`.

A step change renders in the slider's callback: the per-step data is a few (16, 10) arrays, so
computing and sending it takes milliseconds (``render_ms`` keeps the times for the benchmark).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from viewers.panels.base import Panel
from viewers.widgets.path_picker import PathPicker
from viewers.widgets.status import md_escape

log = logging.getLogger(__name__)

SIM_SOURCE = "Simulation tab (live state)"
DATASET_SOURCE = "Dataset frame"
ALL_DIMS = "all dimensions (energy sum)"
PLAY_TICKER = "inspect-play"
PLAY_PERIOD_S = 0.4
"""Seconds per reverse step while playing."""
CACHE_SIZE = 8
POLICIES = ("dp3", "fgo")


def _css(rgb: tuple[int, int, int], alpha: float | None = None) -> str:
    return f"rgb({rgb[0]},{rgb[1]},{rgb[2]})" if alpha is None else f"rgba({rgb[0]},{rgb[1]},{rgb[2]},{alpha})"


def path_color(policy: str, chunk: str) -> tuple[int, int, int]:
    """Scene colour of a chunk's path: the chunk's colour, darker for DP3."""
    from viewers.rerun_log import COLORS

    c = np.asarray(COLORS[chunk], np.float64)
    return tuple(int(v) for v in (c * 0.55 if policy == "dp3" else c))


class InspectPanel(Panel):
    """Inputs, step slider with play/pause/first/last, view toggles, numbers, plots and Save .rrd.

    Attributes:
        traces: the shown :class:`~viewers.inspection.TracePair`, or ``None``.
        step: the shown reverse step (0 = first, noisiest).
        render_ms: recent step-change render times [ms] (slider change → scene and plots sent).
        computing: whether a trace computation is queued or running.
    """

    title = "Inspect"

    def build(self) -> None:
        from viewers.inspection import CHUNK_LABELS, CHUNKS, action_dim_names

        gui = self.server.gui
        self.traces = None
        self.step = 0
        self.render_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self.computing = False
        self.computed = 0
        self._pairs: dict[tuple, Any] = {}
        self._cache: collections.OrderedDict[tuple, Any] = collections.OrderedDict()
        self._render_lock = threading.RLock()
        self._nodes: dict[str, Any] = {}
        self._next_play = 0.0
        self.dims = action_dim_names(10)

        with gui.add_folder("Inputs"):
            self.dp3_picker = PathPicker(gui, "DP3 checkpoint", self.ctx.runs_dir, "checkpoint")
            self.fgo_picker = PathPicker(gui, "FGO checkpoint", self.ctx.runs_dir, "checkpoint")
            self.source = gui.add_dropdown("Observation", options=(SIM_SOURCE, DATASET_SOURCE), initial_value=SIM_SOURCE)
            self.dataset_picker = PathPicker(gui, "Dataset", self.ctx.data_dir, "dataset")
            self.episode_input = gui.add_number("Episode", initial_value=0, min=0, step=1)
            self.frame_input = gui.add_number("Frame", initial_value=0, min=0, step=1)
            self.seed_input = gui.add_number("Noise seed", initial_value=0, min=0, step=1, hint="Seed of x_T (the same for both).")
            self.compute_button = gui.add_button("Compute traces", hint="Trace DP3 and FGO on the compute worker.")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.add_status("Choose checkpoints (none: untrained weights) and press **Compute traces**.")
        with gui.add_folder("Step"):
            self.slider = gui.add_slider("Step", min=0, max=1, step=1, initial_value=0, disabled=True,
                                         hint="Reverse step: 0 = first (noisiest).")
            self.first_button = gui.add_button("First step", disabled=True)
            self.play_button = gui.add_button("Play steps", disabled=True)
            self.last_button = gui.add_button("Last step", disabled=True)
            self.step_md = gui.add_markdown("")
        with gui.add_folder("Show", expand_by_default=False):
            self.dim_dropdown = gui.add_dropdown("Dimension", options=tuple(self.dims), initial_value=self.dims[0])
            self.spectrum_of = gui.add_dropdown("Spectrum of", options=("chosen dimension", ALL_DIMS), initial_value="chosen dimension")
            self.chunk_toggles = {c: gui.add_checkbox(f"Show {CHUNK_LABELS[c]}", initial_value=True) for c in CHUNKS}
            self.policy_toggles = {p: gui.add_checkbox(f"Show {p.upper()} paths", initial_value=True) for p in POLICIES}
        with gui.add_folder("Numbers"):
            self.numbers_md = gui.add_markdown("")
        tabs = gui.add_tab_group()
        self.plots: dict[str, dict[str, Any]] = {p: {} for p in POLICIES}
        with tabs.add_tab("Chunks"):
            for p in POLICIES:
                self.plots[p]["chunks"] = self._uplot(f"{p.upper()} chunk (action units)", "chunk index",
                                                      [CHUNK_LABELS[c] for c in CHUNKS], [self._chunk_css(p, c) for c in CHUNKS])
        with tabs.add_tab("Spectrum"):
            for p in POLICIES:
                self.plots[p]["dct"] = self._uplot(f"{p.upper()} DCT energy (normalised)", "frequency index",
                                                   ["x_t", "x̂0", "< f_base", "≥ f_t"],
                                                   ["rgb(120,120,120)", "rgb(46,160,90)", "rgba(66,135,245,0.5)", "rgba(231,76,60,0.5)"],
                                                   fills=["rgba(120,120,120,0.7)", "rgba(46,160,90,0.7)", "rgba(66,135,245,0.12)", "rgba(231,76,60,0.12)"])
        with tabs.add_tab("Haar"):
            from viewers.chunk_views import haar_band_names

            bands = haar_band_names(16)
            self.haar_md = gui.add_markdown("")
            for p in POLICIES:
                self.plots[p]["haar"] = self._uplot(f"{p.upper()} Haar components of x̂0 (action units)", "chunk index", bands)
        with tabs.add_tab("Bands"):
            self.band_md = gui.add_markdown("")
            for p in POLICIES:
                self.plots[p]["branches"] = self._uplot(f"{p.upper()} branch outputs (normalised)", "chunk index",
                                                        ["base", "fine", "blend"], ["rgb(66,135,245)", "rgb(245,166,35)", "rgb(20,20,20)"])
        with tabs.add_tab("Schedules"):
            self.schedule_plot = self._uplot("f_t and ω_t·N per reverse step", "reverse step",
                                             ["FGO f_t", "FGO ω_t·N", "DP3 f_t", "current step"],
                                             ["rgb(204,0,102)", "rgb(245,166,35)", "rgb(52,101,164)", "rgb(120,120,120)"])
            self.kfc_plot = self._uplot("KFC bound f_max(k) over training timesteps", "k", ["f_max(k)", "this step's t"],
                                        ["rgb(204,0,102)", "rgb(120,120,120)"])
        self.save_path = gui.add_text("Save to", initial_value=str(self.ctx.workspace / "traces" / "trace.rrd"))
        self.save_button = gui.add_button("Save .rrd", disabled=True, hint="Write this trace with the Rerun logger.")
        self._wire()

    # --- widgets ---------------------------------------------------------------------------------
    def _chunk_css(self, policy: str, chunk: str) -> str:
        return _css(path_color(policy, chunk))

    def _uplot(self, title: str, x_label: str, series: list[str], colors: list[str] | None = None,
               fills: list[str] | None = None) -> Any:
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
            title=title, aspect=2.0, height=170, scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
            legend=uplot.Legend(show=True))

    def _wire(self) -> None:
        self.compute_button.on_click(lambda _: self.request())
        self.slider.on_update(lambda _: self.show_step(int(self.slider.value)))
        self.first_button.on_click(lambda _: self.set_step(0))
        self.last_button.on_click(lambda _: self.set_step(self.n_steps - 1))
        self.play_button.on_click(lambda _: self.toggle_play())
        self.save_button.on_click(lambda _: self.compute(self.save, self.save_path.value))
        for h in (self.dim_dropdown, self.spectrum_of, *self.chunk_toggles.values(), *self.policy_toggles.values()):
            h.on_update(lambda _: self.show_step(self.step))

    @property
    def n_steps(self) -> int:
        return 0 if self.traces is None else self.traces.n_steps

    # --- computing (compute worker) --------------------------------------------------------------
    def inputs(self) -> dict[str, Any]:
        """What the input widgets say now."""
        return {"dp3": self.dp3_picker.value, "fgo": self.fgo_picker.value,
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

    def _pair(self, a: dict[str, Any]):
        from fgo_studio.errors import DatasetError
        from viewers import inspection as ins

        key = (a["dp3"], a["fgo"], a["source"], a["dataset"] if a["source"] == "dataset" else None)
        for p in (a["dp3"], a["fgo"]):
            if p:
                key += ins._file_key(p)
        if key in self._pairs:
            return self._pairs[key]
        shapes = stats = None
        action_dim = 10
        if not a["dp3"] and not a["fgo"]:
            if a["source"] == "dataset":
                if not a["dataset"]:
                    raise DatasetError("choose a dataset for the observation (or switch to the Simulation tab's live state)")
                shapes, stats, action_dim = ins.untrained_inputs_from_dataset(a["dataset"])
            else:
                shapes, stats, action_dim = self.ctx.sim.submit(ins.untrained_inputs_from_env, self.ctx.env).result(timeout=60)
        pair = ins.load_pair(a["dp3"], a["fgo"], obs_shapes=shapes, action_dim=action_dim, stats=stats)
        self._pairs = {key: pair}  # keep one loaded pair: checkpoints can be large
        return pair

    def _observation(self, a: dict[str, Any], pair):
        from fgo_studio.errors import DatasetError
        from viewers import inspection as ins

        keys, to = list(pair.cfg.obs_shape_dict), pair.cfg.n_obs_steps
        if a["source"] == "dataset":
            if not a["dataset"]:
                raise DatasetError("choose a dataset for the observation (or switch to the Simulation tab's live state)")
            return ins.observation_from_dataset(a["dataset"], a["episode"], a["frame"], keys, to)
        sim = self.ctx.panel("Simulation")
        label = f"sim {self.ctx.env.spec.name} seed {getattr(sim, 'seed', '?')} step {getattr(sim, 't', '?')}"
        return self.ctx.sim.submit(ins.observation_from_env, self.ctx.env, keys, to, label).result(timeout=60)

    def compute_traces(self, a: dict[str, Any]):
        """Load, observe, trace (or take the cached traces) and show step 0 (compute worker)."""
        from viewers.inspection import compute_traces

        t0 = time.perf_counter()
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
        untrained = " · **untrained weights**" if "untrained" in (tp.dp3.label + tp.fgo.label) else ""
        self.set_status(f"Traces of {md_escape(obs.label)}, seed {tp.seed}{untrained} · "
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
        with self._render_lock:
            self.traces = tp
            n = tp.n_steps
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
        from viewers.rerun_log import write_trace_rrd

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
        from viewers.inspection import CHUNKS

        if self._nodes:
            return
        scene = self.server.scene
        n = self.traces.fgo.horizon
        for p in POLICIES:
            for c in CHUNKS:
                col = path_color(p, c)
                self._nodes[f"{p}/{c}/path"] = scene.add_line_segments(
                    f"/inspect/{p}/{c}/path", np.zeros((n - 1, 2, 3), np.float32), col, thickness=0.003 if c == "x0_hat" else 0.002)
                self._nodes[f"{p}/{c}/nodes"] = scene.add_point_cloud(
                    f"/inspect/{p}/{c}/nodes", np.zeros((n, 3), np.float32), np.tile(np.asarray(col, np.uint8), (n, 1)),
                    point_size=0.012, point_shape="circle", precision="float32")

    def node_positions(self, policy: str, chunk: str) -> np.ndarray:
        """World positions ``(N, 3)`` of a path's nodes as last sent to the browsers."""
        return np.asarray(self._nodes[f"{policy}/{chunk}/nodes"].points, np.float64).copy()

    def dim(self) -> int:
        return self.dims.index(self.dim_dropdown.value)

    def spectrum_dim(self) -> int | None:
        return None if self.spectrum_of.value == ALL_DIMS else self.dim()

    def show_step(self, step: int) -> None:
        """Send step ``step`` of the traces to the scene and the plots (timed into :attr:`render_ms`)."""
        from viewers import inspect_plots as ip
        from viewers.inspection import CHUNKS
        from viewers.rerun_log import COLORS

        t0 = time.perf_counter()
        with self._render_lock:
            tp = self.traces
            if tp is None:
                return
            step = int(np.clip(step, 0, tp.n_steps - 1))
            self.step = step
            d, sd = self.dim(), self.spectrum_dim()
            with self.server.atomic():
                for p, t in tp.traces.items():
                    s = min(step, t.n_steps - 1)
                    ex = t.executed
                    show_p = self.policy_toggles[p].value
                    for c in CHUNKS:
                        pts = np.ascontiguousarray(t.action[c][s][:, :3], np.float32)
                        path, nodes = self._nodes[f"{p}/{c}/path"], self._nodes[f"{p}/{c}/nodes"]
                        visible = show_p and self.chunk_toggles[c].value
                        path.points = np.stack([pts[:-1], pts[1:]], axis=1)
                        colors = np.tile(np.asarray(path_color(p, c), np.uint8), (len(pts), 1))
                        if c == "x0_hat":  # the part the controller executes, [To−1, To−1+Ta)
                            colors[ex] = COLORS["executed"]
                        nodes.points, nodes.colors = pts, colors
                        path.visible = nodes.visible = visible
                    plots = self.plots[p]
                    plots["chunks"].data = ip.chunk_curves(t, s, d)
                    plots["dct"].data = ip.dct_bars(t, s, sd)
                    plots["haar"].data = ip.haar_curves(t, s, d)
                    plots["branches"].data = ip.branch_curves(t, s, d)
                f = tp.fgo
                sf = min(step, f.n_steps - 1)
                sched = ip.schedule_curves(f, sf)
                dp3_ft = np.full_like(sched[1], float(tp.dp3.horizon))
                self.schedule_plot.data = (sched[0], sched[1], sched[2], dp3_ft, sched[3])
                self.kfc_plot.data = ip.kfc_curve(_cfg_of(f), int(f.timesteps[sf]))
                self.band_md.content = "**FGO bands at this step**  \n" + ip.band_markdown(f.horizon, f.f_base, int(f.cutoffs[sf]), float(f.weights[sf]))
                nums = ip.step_numbers(tp, step, sd)
                self.numbers_md.content = ip.numbers_markdown(tp, step, sd, nums)
                self.haar_md.content = ip.haar_markdown(tp, step, sd, nums)
                self.step_md.content = self._step_text(tp, step)
        self.render_ms.append((time.perf_counter() - t0) * 1e3)

    def _step_text(self, tp, step: int) -> str:
        from viewers.chunk_views import energy_above

        lines = [f"Step **{step}** / {tp.n_steps - 1}"]
        for p, t in tp.traces.items():
            s = min(step, t.n_steps - 1)
            above = energy_above(t.normalised["x_t"][s], t.cutoffs[s], self.spectrum_dim())
            lines.append(f"{p.upper()}: t = {int(t.timesteps[s])} · f_t = **{int(t.cutoffs[s])}** · "
                         f"ω_t = **{float(t.weights[s]):.3f}** · x_t energy ≥ f_t {above:.1%} · "
                         f"{md_escape(_weights_label(t.label))}")
        return "  \n".join(lines)


def _weights_label(label: str) -> str:
    return label if not label.endswith(".pt") else Path(label).parent.parent.name + "/" + Path(label).name


def _cfg_of(t) -> Any:
    """The policy config behind a trace (for the KFC bound)."""
    return t.config


__all__ = ["InspectPanel", "path_color"]
