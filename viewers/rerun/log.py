"""Headless Rerun logging of traces (and the shared file writing used by dataset and eval logs).

Every writer goes through :func:`atomic_rrd`: the recording streams into a temporary file in the
target folder, which is renamed over the target only once everything was logged and flushed, so
an error (or a crash) never leaves a partial ``.rrd`` at the target path.

The recording stream is passed around explicitly (never ``with stream:``, which would leak onto
the thread). Entity paths and timelines are documented in ``docs/rerun.md``; the trace layout:

- timeline ``denoise_step`` (0 = first, noisiest reverse step);
- ``world/<policy>/<chunk>``: ``LineStrips3D`` of action dims 0–2 (world frame, m) for
  ``chunk`` in ``x_t, x_base, x_fine, x0_hat``; ``world/<policy>/x0_hat/executed`` the executed part;
- ``trace/<policy>/<chunk>/<dim>``: ``Scalars`` with N series (one per chunk index), action units;
- ``trace/<policy>/dct/<x_t|x0_hat>``: ``BarChart`` of the DCT energy per frequency (normalised units);
- ``trace/<policy>/haar/<x_t|x0_hat>/<band>``: ``BarChart`` of Haar coefficient energy per position;
- ``trace/<policy>/{f_t, omega_t, timestep, energy_above_f_t}``, ``trace/compare/x0_hat_distance``: ``Scalars``;
- ``trace/<policy>/branches/<label>/<dim>`` (a method that ``has_branches``): ``Scalars`` with N
  series, each branch's network output and ``blend`` (normalised units), ``<label>`` the trace's
  ``branch_labels`` (FGO ``base``/``fine``, CFG ``uncond``/``cond``);
- ``trace/ladder`` (when an entry's trace steps are ladder iterations, e.g. FreqPolicy): ``TextDocument``
  per step, "FGO at step k is on the manifold of cut-off f_t; FreqPolicy at iteration s is at
  cut-off core[s]" and the iteration's token row (``viewers.inspect.ladder``);
- ``trace/<policy>/extras/<key>``: a step's method-specific ``extras`` arrays (a 1-D array as a
  ``BarChart``, a scalar as ``Scalars``, anything else as a ``Tensor``); FreqPolicy's
  ``extras/head_steps`` is a ``Tensor`` ``(head_step, chunk, dim)`` per iteration, the head's
  ``x_{t−1}`` after each of its reverse steps (normalised), ``extras/head_timesteps`` their ``t``.
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from fgo_studio.atomic import atomic_path
from fgo_studio.errors import FGOStudioError
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, method_color

APPLICATION_ID = "fgo_studio"
TRACE_TIMELINE = "denoise_step"
FRAME_TIMELINE = "frame"
COLORS = {
    "x_t": (150, 150, 150),
    "x_base": (66, 135, 245),
    "x_fine": (245, 166, 35),
    "x0_hat": (46, 204, 113),
    "executed": (231, 76, 60),
}
"""RGB colour of each chunk's path (the Inspect tab uses the same)."""
EXTRA_DIM_NAMES = {"head_steps": ("head_step", "chunk", "dim")}
"""Axis names of a multi-dimensional step ``extras`` array, by key (FreqPolicy's head steps inside an iteration)."""


class RerunLogError(FGOStudioError):
    """A .rrd file could not be written."""


def atomic_rrd_check(path: str | os.PathLike) -> Path:
    """Check that ``path`` can be an output .rrd (suffix, not a folder, folder creatable); returns it."""
    path = Path(path)
    if path.suffix != ".rrd":
        raise RerunLogError(f"the output file must end in .rrd, got {str(path)!r}")
    if path.is_dir():
        raise RerunLogError(f"the output path {path} is a folder; expected a .rrd file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RerunLogError(f"cannot create the folder of {path}: {e}") from e
    if not os.access(path.parent, os.W_OK):
        raise RerunLogError(f"cannot write into {path.parent}: permission denied")
    return path


@contextlib.contextmanager
def atomic_rrd(path: str | os.PathLike, blueprint: Any = None, application_id: str = APPLICATION_ID) -> Iterator[Any]:
    """Yield a ``rr.RecordingStream`` that saves to ``path`` only if the block finishes.

    The stream writes to ``.<name>.<random>.tmp`` beside ``path``; on success it is flushed,
    disconnected and renamed over ``path``; on any exception the temporary file is removed.
    """
    import rerun as rr

    path = atomic_rrd_check(path)
    with atomic_path(path) as tmp:  # fsync, rename onto ``path``; removed if anything raises
        rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        try:
            rec.save(tmp, default_blueprint=blueprint)
            yield rec
            rec.flush()
            rec.disconnect()
        except BaseException:
            with contextlib.suppress(Exception):
                rec.disconnect()
            raise


def _strip(chunk: np.ndarray) -> np.ndarray:
    """(N, 3) float32 positions of a chunk (N, Da) in action units."""
    return np.ascontiguousarray(chunk[:, :3], dtype=np.float32)


# ------------------------------------------------------------------------------- blueprint
def trace_blueprint(dim_names: list[str], names: tuple[str, ...] = (DEFAULT_BASELINE, DEFAULT_METHOD),
                    branches: dict[str, tuple[str, str]] | None = None, ladder: bool = False) -> Any:
    """A default layout like the Inspect tab: paths, per-policy spectra, x̂0 per dimension,
    schedules; one column per traced entry ``names`` (the first is the reference). ``branches``
    maps an entry that blends two branches to their labels: its column also plots both branch
    outputs and the blend of ``dim_names[0]``; ``ladder`` adds the ``trace/ladder`` document."""
    import rerun.blueprint as rrb

    branches = branches or {}

    def side(p: str) -> Any:
        views = [
            rrb.BarChartView(origin=f"trace/{p}/dct/x_t", name=f"{p.upper()} DCT energy of x_t"),
            rrb.BarChartView(origin=f"trace/{p}/dct/x0_hat", name=f"{p.upper()} DCT energy of x̂0"),
            rrb.BarChartView(origin=f"trace/{p}/haar/x0_hat/energy", name=f"{p.upper()} Haar energy per band of x̂0"),
            rrb.TimeSeriesView(origin=f"trace/{p}/x0_hat/{dim_names[0]}", name=f"{p.upper()} x̂0 {dim_names[0]} per chunk index"),
        ]
        if p in branches:
            a, b = branches[p]
            views.append(rrb.TimeSeriesView(
                contents=[f"trace/{p}/branches/{entity_part(x)}/{dim_names[0]}" for x in (a, b, "blend")],
                name=f"{p.upper()} {a}, {b} and blend ({dim_names[0]}, normalised)"))
        return rrb.Vertical(*views, name=p.upper())

    ref = names[0].upper()
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="chunks (world frame)"),
                rrb.TimeSeriesView(contents=[f"trace/{p}/f_t" for p in reversed(names)], name="f_t"),
                rrb.TimeSeriesView(contents=[*(f"trace/{p}/omega_t" for p in names[1:]), "trace/compare/**"],
                                   name=f"ω_t and ‖x̂0 − {ref}‖"),
                rrb.TextDocumentView(origin="trace/summary", name="summary"),
                *([rrb.TextDocumentView(origin="trace/ladder", name="cut-off ladders")] if ladder else []),
                row_shares=[3, 1, 1, 1, *([1] if ladder else [])],
            ),
            *(side(p) for p in names),
            column_shares=[2, *([1] * len(names))],
        ),
        rrb.TimePanel(timeline=TRACE_TIMELINE, expanded=True),
        collapse_panels=False,
    )


# ----------------------------------------------------------------------------------- trace
def summary_markdown(pair: Any) -> str:
    """The trace's inputs and numbers as Markdown (the .rrd's ``trace/summary``), a column per entry."""
    from viewers.inspect.chunk_views import chunk_distance, chunk_metrics
    from viewers.inspect.plots import trace_label

    ts = list(pair.traces.values())
    ms = [chunk_metrics(t.final_action) for t in ts]

    def row(name: str, cells) -> str:
        return f"| {name} | " + " | ".join(str(c) for c in cells) + " |"

    lines = [f"**observation** {pair.observation.label} · **seed** {pair.seed}", "",
             row("", [trace_label(t) for t in ts]), "|---" * (len(ts) + 1) + "|",
             row("weights", [t.label for t in ts]),
             row("reverse steps", [t.n_steps for t in ts]),
             row("network evaluations", [t.n_network_evaluations for t in ts]),
             row("trace time (s)", [f"{t.seconds:.3f}" for t in ts]),
             row("ATV of final chunk", [f"{m['atv']:.5f}" for m in ms]),
             row("JerkRMS of final chunk positions (m/s³)", [f"{m['jerk_rms']:.3f}" for m in ms]), ""]
    ref = ts[0]
    lines += [f"‖x̂0 {trace_label(t)} − {trace_label(ref)}‖ (final, action units) = {chunk_distance(t.final_action, ref.final_action):.5f}"
              for t in ts[1:]]
    return "\n".join(lines)


def entity_part(name: str) -> str:
    """``name`` as one entity-path part (letters, digits, ``_`` and ``-``; anything else becomes ``_``)."""
    return re.sub(r"[^A-Za-z0-9_\-]", "_", str(name)) or "_"


def log_branches(rec: Any, t: Any, dim_names: list[str], idx: list[Any]) -> None:
    """``trace/<p>/branches/<label>/<dim>`` and ``.../blend/<dim>``: each branch's output and the
    blend per chunk index (normalised units), for a trace of a method that ``has_branches``."""
    import rerun as rr

    from viewers.inspect.plots import branch_labels

    p, n = t.name, t.horizon
    fields = dict(zip(branch_labels(t), ("output_base", "output_fine")))
    fields["blend"] = "output"
    for label, fld in fields.items():
        vals = np.stack([getattr(s, fld)[0] for s in t.trace.steps]).astype(np.float64)  # (S, N, Da)
        for d, dim in enumerate(dim_names):
            ent = f"trace/{p}/branches/{entity_part(label)}/{dim}"
            rec.log(ent, rr.SeriesLines(names=[f"n={i}" for i in range(n)]), static=True)
            rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=vals[:, :, d]).partition([n] * t.n_steps))


def log_extras(rec: Any, t: Any) -> None:
    """``trace/<p>/extras/<key>`` per step: the step's ``extras`` arrays, whatever the method put there."""
    import rerun as rr

    for s in t.trace.steps:
        extras = getattr(s, "extras", None) or {}
        if not extras:
            continue
        rec.set_time(TRACE_TIMELINE, sequence=int(s.index))
        for key, value in extras.items():
            a = np.asarray(value)
            a = a.astype(np.float64) if a.dtype == bool else a
            ent = f"trace/{t.name}/extras/{entity_part(key)}"
            if a.ndim == 0:
                rec.log(ent, rr.Scalars([float(a)]))
            elif a.ndim == 1:
                rec.log(ent, rr.BarChart(a))
            else:
                names = EXTRA_DIM_NAMES.get(key)
                rec.log(ent, rr.Tensor(a, dim_names=list(names) if names and len(names) == a.ndim else None))


def log_ladder(rec: Any, pair: Any) -> None:
    """``trace/ladder`` per step (only when a traced entry steps over ladder iterations, e.g.
    FreqPolicy): a Markdown document lining its iteration's cut-off ``core[s]`` and token mask up
    with each cut-off method's ``f_t`` at the same step (:mod:`viewers.inspect.ladder`)."""
    import rerun as rr

    from viewers.inspect.ladder import ladder_markdown

    if not ladder_markdown(pair, 0):
        return
    for s in range(pair.n_steps):
        rec.set_time(TRACE_TIMELINE, sequence=s)
        rec.log("trace/ladder", rr.TextDocument(ladder_markdown(pair, s), media_type=rr.MediaType.MARKDOWN))
    rec.reset_time()


def log_policy_trace(rec: Any, t: Any, dim_names: list[str]) -> None:
    """Log one :class:`~viewers.inspect.traces.PolicyTrace` on the ``denoise_step`` timeline."""
    import rerun as rr

    from fgo_studio.registry import METHODS
    from viewers.inspect.chunk_views import dct_energy, energy_above, haar_band_names, haar_energy, haar_levels
    from viewers.inspect.traces import CHUNKS, chunk_labels

    p = t.name
    method = t.config.policy if t.config is not None else p
    labels = chunk_labels(method)
    steps = np.arange(t.n_steps)
    idx = [rr.TimeColumn(TRACE_TIMELINE, sequence=steps)]
    n = t.horizon
    ex = t.executed
    for c in CHUNKS:
        strips = [_strip(t.action[c][s]) for s in range(t.n_steps)]
        rec.send_columns(f"world/{p}/{c}", indexes=idx,
                         columns=rr.LineStrips3D.columns(strips=strips).partition([1] * t.n_steps))
        rec.log(f"world/{p}/{c}", rr.LineStrips3D.from_fields(colors=[COLORS[c]], radii=[0.002],
                                                           labels=[f"{p.upper()} {labels[c]}"]), static=True)
        for d, name in enumerate(dim_names):
            rec.log(f"trace/{p}/{c}/{name}", rr.SeriesLines(names=[f"n={i}" for i in range(n)]), static=True)
            rec.send_columns(f"trace/{p}/{c}/{name}", indexes=idx,
                             columns=rr.Scalars.columns(scalars=t.action[c][:, :, d].astype(np.float64)).partition([n] * t.n_steps))
    exe = [_strip(t.action["x0_hat"][s][ex]) for s in range(t.n_steps)]
    rec.send_columns(f"world/{p}/x0_hat/executed", indexes=idx, columns=rr.LineStrips3D.columns(strips=exe).partition([1] * t.n_steps))
    rec.log(f"world/{p}/x0_hat/executed", rr.LineStrips3D.from_fields(colors=[COLORS["executed"]], radii=[0.004]), static=True)
    rec.log(f"world/{p}/final", rr.LineStrips3D([_strip(t.final_action)], colors=[method_color(t.config.policy if t.config is not None else p)], radii=[0.003],
                                                labels=[f"{p.upper()} final chunk"]), static=True)
    for name, vals in (("f_t", t.cutoffs), ("omega_t", t.weights), ("timestep", t.timesteps),
                       ("energy_above_f_t", [energy_above(t.normalised["x_t"][s], t.cutoffs[s]) for s in steps])):
        rec.send_columns(f"trace/{p}/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(vals, np.float64)))
    info = METHODS.get(method)
    if info is not None and info.has_branches:
        log_branches(rec, t, dim_names, idx)
    log_extras(rec, t)
    bands = haar_band_names(n)
    for s in steps:
        rec.set_time(TRACE_TIMELINE, sequence=int(s))
        for c in ("x_t", "x0_hat"):
            x = t.normalised[c][s]
            rec.log(f"trace/{p}/dct/{c}", rr.BarChart(dct_energy(x)))
            rec.log(f"trace/{p}/haar/{c}/energy", rr.BarChart(haar_energy(x)))
            for band, coeff in zip(bands, haar_levels(x)):
                rec.log(f"trace/{p}/haar/{c}/{band}", rr.BarChart(coeff))


def compare_entity(index: int, name: str) -> str:
    """Entity of ``‖x̂0 − x̂0 of the reference‖`` per step for the trace at ``index`` ≥ 1: the
    first compared trace keeps the historical ``trace/compare/x0_hat_distance`` (FGO against
    DP3 by default), later ones get ``trace/compare/<name>/x0_hat_distance``."""
    return "trace/compare/x0_hat_distance" if index == 1 else f"trace/compare/{name}/x0_hat_distance"


def log_trace_pair(rec: Any, pair: Any, dim_names: list[str] | None = None) -> None:
    """Log a :class:`~viewers.inspect.traces.TraceSet` (every trace, the comparisons with the first, the summary) to ``rec``."""
    import rerun as rr

    from viewers.inspect.traces import action_dim_names

    traces = list(pair.traces.values())
    ref = traces[0]
    dims = dim_names or action_dim_names(ref.final_action.shape[1])
    rec.reset_time()
    obs = pair.observation
    if obs.eef_pos is not None:
        rec.log("world/observation/eef", rr.Points3D([np.asarray(obs.eef_pos, np.float32)], radii=[0.01], colors=[(20, 20, 20)],
                                                     labels=["end effector"]), static=True)
    for t in traces:
        log_policy_trace(rec, t, dims)
    rec.reset_time()
    for i, t in enumerate(traces[1:], start=1):
        m = min(ref.n_steps, t.n_steps)
        dist = [float(np.linalg.norm(t.action["x0_hat"][s] - ref.action["x0_hat"][s])) for s in range(m)]
        rec.send_columns(compare_entity(i, t.name), indexes=[rr.TimeColumn(TRACE_TIMELINE, sequence=np.arange(m))],
                         columns=rr.Scalars.columns(scalars=np.asarray(dist)))
    log_ladder(rec, pair)
    rec.log("trace/x_T", rr.Tensor(pair.x_T.astype(np.float32), dim_names=["chunk", "dim"]), static=True)
    rec.log("trace/summary", rr.TextDocument(summary_markdown(pair), media_type=rr.MediaType.MARKDOWN), static=True)


def write_trace_rrd(path: str | os.PathLike, pair: Any) -> Path:
    """Write ``pair`` (a :class:`~viewers.inspect.traces.TraceSet`) to ``path`` atomically with the
    default trace blueprint; returns the path."""
    from viewers.inspect.traces import action_dim_names

    dims = action_dim_names(pair.reference.final_action.shape[1])
    from fgo_studio.registry import METHODS
    from viewers.inspect.plots import branch_labels, trace_method

    branches = {n: branch_labels(t) for n, t in pair.traces.items()
                if METHODS.get(trace_method(t)) is not None and METHODS[trace_method(t)].has_branches}
    from viewers.inspect.ladder import is_ladder

    ladder = any(is_ladder(t) for t in pair.traces.values())
    with atomic_rrd(path, blueprint=trace_blueprint(dims, pair.names, branches, ladder=ladder)) as rec:
        log_trace_pair(rec, pair, dims)
    return Path(path)
