"""Plot data of the Inspect tab for one reverse step: plain numpy tuples ready for a uPlot handle.

Each per-trace function takes a :class:`~viewers.inspect.traces.PolicyTrace`, a step index and an
action dimension, and returns ``(x, y1, y2, ...)`` float64 arrays of equal length; the set-level
ones (schedules, numbers, Haar and band tables) take the whole
:class:`~viewers.inspect.traces.TraceSet` and have a column or series per traced entry, the
reference first. The tab assigns them to its uPlot and Markdown handles; nothing here touches
viser. Labels and colours come from :mod:`fgo_studio.registry`, band views from the methods'
``has_branches`` and ``uses_cutoff``: no method is named here.

uPlot draws lines, so bars are drawn as filled outlines: :func:`bar_outline` turns values per
index into the corners of one bar per index, and two spectra are drawn side by side in each
index's slot.
"""

from __future__ import annotations

import functools

import numpy as np

from viewers.inspect.chunk_views import dct_energy, energy_above, haar_band_names, haar_energy, haar_signal_components

BAR_HALF_WIDTH = 0.4
"""Half the width of an index's slot that its bars use."""


def chunk_curves(t, step: int, dim: int) -> tuple[np.ndarray, ...]:
    """``(n, x_t, L_fbase(x_t), L_ft(x_t), x̂0)`` of dimension ``dim`` over the chunk index, action units."""
    n = np.arange(t.horizon, dtype=np.float64)
    return (n, *(t.action[c][step][:, dim].astype(np.float64) for c in ("x_t", "x_base", "x_fine", "x0_hat")))


def bar_outline(values: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Side-by-side bars: for each index ``i`` the k-th array's bar spans its k-th share of
    ``[i − w, i + w]``; returns ``(x, y_0, y_1, ...)`` with 0 outside each bar."""
    k, n = len(values), len(values[0])
    edges = np.linspace(-BAR_HALF_WIDTH, BAR_HALF_WIDTH, k + 1)
    xs, ys = [], [[] for _ in range(k)]
    for i in range(n):
        for j in range(k):
            a, b = i + edges[j], i + edges[j + 1]
            xs += [a, a, b, b]
            for m in range(k):
                v = float(values[m][i]) if m == j else 0.0
                ys[m] += [0.0, v, v, 0.0]
    return (np.asarray(xs), *(np.asarray(y) for y in ys))


def dct_bars(t, step: int, dim: int | None) -> tuple[np.ndarray, ...]:
    """``(x, energy of x_t, energy of x̂0, band < f_base, band ≥ f_t)`` as bars (normalised units).

    The two band series are shading heights (the plot's top) over the indices below ``f_base``
    and at or above ``f_t``; 0 elsewhere (no ``f_base`` shading for a ladder trace, e.g. FreqPolicy,
    whose ``f_t`` is the iteration's cut-off ``core[s]``).
    """
    e_xt = dct_energy(t.normalised["x_t"][step], dim)
    e_x0 = dct_energy(t.normalised["x0_hat"][step], dim)
    x, y_xt, y_x0 = bar_outline([e_xt, e_x0])
    top = float(max(e_xt.max(), e_x0.max(), 1e-12)) * 1.05
    f_t, f_base = int(t.cutoffs[step]), int(t.f_base)
    centre = np.floor(x + 0.5)  # the index each corner belongs to
    from viewers.inspect.ladder import is_ladder

    below = np.where(centre < f_base, top, 0.0) if not is_ladder(t) else np.zeros_like(x)  # a ladder has no base band
    above = np.where(centre >= f_t, top, 0.0)
    return x, y_xt, y_x0, below, above


def haar_curves(t, step: int, dim: int, chunk: str = "x0_hat") -> tuple[np.ndarray, ...]:
    """``(n, A_L, D_L, ..., D_1)``: the chunk's Haar components of ``dim`` in signal space (action
    units); they sum to the chunk's curve."""
    comps = haar_signal_components(t.action[chunk][step], dim)
    return (np.arange(t.horizon, dtype=np.float64), *comps)


DEFAULT_BRANCH_LABELS = ("base", "fine")
"""The names of ``output_base`` / ``output_fine`` when neither the trace nor the registry says (FGO's)."""


def method_branch_labels(method: str) -> tuple[str, str]:
    """What ``method`` calls its two branches (the registry's ``branch_labels``: FGO ``("base",
    "fine")``, CFG ``("uncond", "cond")``, ...); ``("base", "fine")`` for an unregistered name."""
    from fgo_studio.registry import METHODS

    m = METHODS.get(method)
    return tuple(getattr(m, "branch_labels", DEFAULT_BRANCH_LABELS)) if m is not None else DEFAULT_BRANCH_LABELS


def branch_labels(t) -> tuple[str, str]:
    """The two branch names of a trace: its ``DenoiseTrace.branch_labels``, else its method's."""
    labels = getattr(t.trace, "branch_labels", None)
    return tuple(labels) if labels else method_branch_labels(trace_method(t))


def branch_series(method: str) -> list[str]:
    """Series names of :func:`branch_curves` for ``method``: its two branch labels and ``"blend"``."""
    return [*method_branch_labels(method), "blend"]


def branch_curves(t, step: int, dim: int) -> tuple[np.ndarray, ...]:
    """``(n, first branch's output, second branch's output, blend)`` of dimension ``dim`` (the
    network's normalised output; the branches are ``output_base`` / ``output_fine``, named by
    :func:`branch_labels`: FGO's base and fine, CFG's uncond and cond)."""
    s = t.trace.steps[step]
    return (np.arange(t.horizon, dtype=np.float64), s.output_base[0][:, dim].astype(np.float64),
            s.output_fine[0][:, dim].astype(np.float64), s.output[0][:, dim].astype(np.float64))


def kfc_curve(cfg, timestep: int) -> tuple[np.ndarray, ...]:
    """``(k, f_max(k), marker)`` over training timesteps ``0..K−1``; the marker spikes at the step's ``t``."""
    K = cfg.scheduler.num_train_timesteps
    g = cfg.settings  # a method with a cut-off (its settings carry f_base and kfc_beta)
    fmax = _kfc_bound(K, g.f_base, cfg.horizon, g.kfc_beta)
    mark = np.where(np.arange(K) == int(timestep), float(cfg.horizon), 0.0)
    return np.arange(K, dtype=np.float64), fmax, mark


@functools.lru_cache(maxsize=16)
def _kfc_bound(K: int, f_base: int, horizon: int, beta: float) -> np.ndarray:
    import torch

    from fgo_studio.schedules import kfc_upper_bound

    out = kfc_upper_bound(torch.arange(K), K, f_base, horizon, beta).double().numpy()
    out.setflags(write=False)
    return out


def band_markdown(horizon: int, f_base: int, f_t: int, omega: float, labels: tuple[str, str] = DEFAULT_BRANCH_LABELS,
                  evaluated: tuple[str, ...] | None = None) -> str:
    """The branches a method blends at one step: the band each branch's input keeps (``f_base`` and
    ``f_t`` DCT coefficients; both ``N`` for a method that does not filter, e.g. CFG), as one row of
    N cells, and the blend ``(1 − ω)·first + ω·second`` at ``ω``. ``labels`` name the two branches;
    ``evaluated`` (the step's ``("base", "fine")`` subset) says which the sampler needed."""
    a, b = labels
    if f_base >= horizon and f_t >= horizon:
        cells = "▓" * horizon
        bands = f"▓ {a} and {b} both see the whole band `[0, {horizon})` (they differ in what they are conditioned on)"
    else:
        cells = "".join("▓" if i < f_base else ("▒" if i < f_t else "░") for i in range(horizon))
        bands = f"▓ {a} band `[0, {f_base})` ⊂ ▒ {b} band `[0, {f_t})` ⊂ ░ all `[0, {horizon})`"
    text = f"`{cells}`  \n{bands}  \noutput = (1 − ω)·{a} + ω·{b} with ω = **{omega:.3f}**"
    if evaluated is not None:
        used = [lab for key, lab in (("base", a), ("fine", b)) if key in evaluated]
        text += f"  \nevaluated at this step: {' + '.join(used) if used else 'none'}"
    return text


def trace_method(t) -> str:
    """The registered method of a :class:`~viewers.inspect.traces.PolicyTrace` (its config's ``policy``)."""
    return t.config.policy if t.config is not None else t.name


def entry_label(name: str, method: str) -> str:
    """What tables, toggles and plot titles call an entry: the method's label (``name == method``),
    ``"<label> k"`` for the ``k``-th checkpoint of a method (entry ``<method>_k``), else
    ``"<label> (name)"``."""
    from fgo_studio.registry import method_label

    label = method_label(method)
    if name == method:
        return label
    head, _, k = name.rpartition("_")
    if head == method and k.isdigit():
        return f"{label} {k}"
    return f"{label} ({name})"


def trace_label(t) -> str:
    """:func:`entry_label` of a trace."""
    return entry_label(t.name, trace_method(t))


def unique_entry_name(method: str, taken) -> str:
    """``method`` when it is free among ``taken``, else ``method_2``, ``method_3``, ..."""
    taken = set(taken)
    if method not in taken:
        return method
    k = 2
    while f"{method}_{k}" in taken:
        k += 1
    return f"{method}_{k}"


def entry_colors(entries) -> dict[str, tuple[int, int, int]]:
    """RGB of each ``(name, method)`` entry: the method's registry colour; a method's second,
    third, ... entry is lighter (mixed 30 %, 60 % toward white) so they stay apart."""
    from fgo_studio.registry import method_color

    out: dict[str, tuple[int, int, int]] = {}
    seen: dict[str, int] = {}
    for name, method in entries:
        k = seen.get(method, 0)
        seen[method] = k + 1
        out[name] = lighten(method_color(method), min(0.6, 0.3 * k))
    return out


def lighten(rgb, amount: float) -> tuple[int, int, int]:
    """``rgb`` mixed ``amount`` (0–1) toward white."""
    c = np.asarray(rgb, np.float64)
    return tuple(int(round(v)) for v in c + (255.0 - c) * float(amount))


def _pad(values: np.ndarray, n: int) -> np.ndarray:
    """``values`` extended to length ``n`` with its last value (a trace with fewer reverse steps)."""
    values = np.asarray(values, np.float64)
    return values[:n] if len(values) >= n else np.concatenate([values, np.full(n - len(values), values[-1])])


def schedule_series(entries) -> list[tuple[str, str, tuple[int, int, int]]]:
    """The series of :func:`schedules_curves` after x: ``(entry name, "f_t" or "omega", colour)``;
    every entry's ``f_t``, and ``ω_t·N`` of the entries whose method ``uses_cutoff``."""
    from fgo_studio.registry import get_method

    colors = entry_colors(entries)
    out = []
    for name, method in entries:
        out.append((name, "f_t", colors[name]))
        if get_method(method).uses_cutoff:
            out.append((name, "omega", lighten(colors[name], 0.45)))
    return out


def schedules_curves(pair, step: int) -> tuple[np.ndarray, ...]:
    """``(step index, *series of schedule_series, marker)`` over the reverse steps of every trace
    of ``pair`` (a :class:`~viewers.inspect.traces.TraceSet`); ``ω_t`` scaled by N as in
    :func:`schedule_curves`; the marker spikes to N at ``step``."""
    n = pair.n_steps
    horizon = float(pair.reference.horizon)
    ys = []
    for name, kind, _ in schedule_series(trace_entries(pair)):
        t = pair.traces[name]
        ys.append(_pad(t.cutoffs if kind == "f_t" else t.weights * t.horizon, n))
    mark = np.where(np.arange(n) == step, horizon, 0.0)
    return (np.arange(n, dtype=np.float64), *ys, mark)


def trace_entries(pair) -> tuple[tuple[str, str], ...]:
    """``((entry name, method), ...)`` of a :class:`~viewers.inspect.traces.TraceSet`, in order."""
    return tuple((name, trace_method(t)) for name, t in pair.traces.items())


def kfc_trace(pair):
    """The first trace whose method ``uses_cutoff`` (the one the KFC bound is shown for), or ``None``."""
    from fgo_studio.registry import METHODS

    for t in pair.traces.values():
        m = METHODS.get(trace_method(t))
        if m is not None and m.uses_cutoff:
            return t
    return None


def step_numbers(pair, step: int, dim: int | None) -> dict[str, dict[str, float]]:
    """Per entry: ``t, f_t, ω_t``, energy of ``x_t`` above ``f_t``, Haar energy per band of x̂0."""
    out: dict[str, dict[str, float]] = {}
    for name, t in pair.traces.items():
        s = min(step, t.n_steps - 1)
        out[name] = {"t": int(t.timesteps[s]), "f_t": int(t.cutoffs[s]), "omega": float(t.weights[s]),
                     "energy_above": energy_above(t.normalised["x_t"][s], t.cutoffs[s], dim),
                     "haar_x0": haar_energy(t.normalised["x0_hat"][s], dim), "haar_xt": haar_energy(t.normalised["x_t"][s], dim)}
    return out


def numbers_markdown(pair, step: int, dim: int | None, nums: dict | None = None) -> str:
    """The Numbers section: this step's values and the final chunks' metrics, a column per traced
    entry (the reference first), and each other entry's distance to the reference."""
    from viewers.inspect.chunk_views import chunk_distance

    nums = nums or step_numbers(pair, step, dim)
    ts = list(pair.traces.values())
    names = [t.name for t in ts]
    ms = [t.final_metrics for t in ts]

    def row(head: str, cells) -> str:
        return f"| {head} | " + " | ".join(str(c) for c in cells) + " |"

    rows = [
        row("", [md_label(t) for t in ts]), "|---" * (len(ts) + 1) + "|",
        row("t", [nums[n]["t"] for n in names]),
        row("f_t", [nums[n]["f_t"] for n in names]),
        row("ω_t", [f"{nums[n]['omega']:.3f}" for n in names]),
        row("x_t energy ≥ f_t", [f"{nums[n]['energy_above']:.1%}" for n in names]),
        row("final ATV", [f"{m['atv']:.4f}" for m in ms]),
        row("final JerkRMS (m/s³)", [f"{m['jerk_rms']:.1f}" for m in ms]),
        row("network evals", [t.n_network_evaluations for t in ts]),
        row("trace time (s)", [f"{t.seconds:.2f}" for t in ts]),
    ]
    ref = ts[0]
    lines = ["", "weights: " + " · ".join(f"{md_label(t)} {_short(t.label)}" for t in ts)]
    for t in ts[1:]:
        s = min(step, ref.n_steps - 1, t.n_steps - 1)
        lines.append(f"‖x̂0 {md_label(t)} − {md_label(ref)}‖ (action units): this step "
                     f"**{chunk_distance(t.action['x0_hat'][s], ref.action['x0_hat'][s]):.4f}**, "
                     f"final **{chunk_distance(t.final_action, ref.final_action):.4f}**")
    from viewers.inspect.ladder import ladder_lines

    lines += ladder_lines(pair, step)
    lines.append("ATV over all dims of the final chunk; JerkRMS of its positions (dims 0–2) at 20 Hz.")
    return "\n".join(rows) + "\n" + "  \n".join(lines)


def haar_markdown(pair, step: int, dim: int | None, nums: dict | None = None) -> str:
    """Energy per Haar band of x̂0 and x_t (normalised units) for every traced entry at this step."""
    nums = nums or step_numbers(pair, step, dim)
    bands = haar_band_names(pair.reference.horizon)
    rows = ["| energy | " + " | ".join(bands) + " |", "|---|" + "---|" * len(bands)]
    for name, t in pair.traces.items():
        for c, key in (("x̂0", "haar_x0"), ("x_t", "haar_xt")):
            rows.append(f"| {md_label(t)} {c} | " + " | ".join(f"{v:.2f}" for v in nums[name][key]) + " |")
    return "\n".join(rows)


def bands_markdown(pair, step: int) -> str:
    """The band diagram (:func:`band_markdown`) of every entry whose method ``has_branches``: the
    two branches it blends at this step, named by the trace's ``branch_labels``, with the bands of
    their inputs (``f_base``/``f_t`` for a method that ``uses_cutoff``, the whole band otherwise)."""
    from fgo_studio.registry import METHODS

    parts = []
    for t in pair.traces.values():
        m = METHODS.get(trace_method(t))
        if m is None or not m.has_branches:
            continue
        s = min(step, t.n_steps - 1)
        f_base, f_t = (t.f_base, int(t.cutoffs[s])) if m.uses_cutoff else (t.horizon, t.horizon)
        parts.append(f"**{md_label(t)} bands at this step** (the branches it blends)  \n"
                     + band_markdown(t.horizon, f_base, f_t, float(t.weights[s]), branch_labels(t),
                                     tuple(t.trace.steps[s].evaluated)))
    from viewers.inspect.ladder import ladder_markdown

    ladder = ladder_markdown(pair, step)
    if ladder:
        parts.append(ladder)
    return "  \n\n".join(parts) if parts else "No traced method blends branch outputs (no band diagram)."


def md_label(t) -> str:
    """:func:`trace_label` escaped for Markdown."""
    from viewers.widgets.status import md_escape

    return md_escape(trace_label(t))


def _short(label: str) -> str:
    from pathlib import Path

    from viewers.widgets.status import md_escape

    if label.endswith(".pt"):
        p = Path(label)
        return md_escape("/".join(p.parts[-3:]))
    return md_escape(label)
