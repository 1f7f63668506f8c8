"""Plot data of the Inspect tab for one reverse step: plain numpy tuples ready for a uPlot handle.

Each function takes a :class:`~viewers.inspection.PolicyTrace`, a step index and an action
dimension, and returns ``(x, y1, y2, ...)`` float64 arrays of equal length. The tab assigns them
to its uPlot handles; nothing here touches viser.

uPlot draws lines, so bars are drawn as filled outlines: :func:`bar_outline` turns values per
index into the corners of one bar per index, and two spectra are drawn side by side in each
index's slot.
"""

from __future__ import annotations

import functools

import numpy as np

from viewers.chunk_views import dct_energy, energy_above, haar_band_names, haar_energy, haar_signal_components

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
    and at or above ``f_t``; 0 elsewhere.
    """
    e_xt = dct_energy(t.normalised["x_t"][step], dim)
    e_x0 = dct_energy(t.normalised["x0_hat"][step], dim)
    x, y_xt, y_x0 = bar_outline([e_xt, e_x0])
    top = float(max(e_xt.max(), e_x0.max(), 1e-12)) * 1.05
    f_t, f_base = int(t.cutoffs[step]), int(t.f_base)
    centre = np.floor(x + 0.5)  # the index each corner belongs to
    below = np.where(centre < f_base, top, 0.0)
    above = np.where(centre >= f_t, top, 0.0)
    return x, y_xt, y_x0, below, above


def spectrum_values(t, step: int, dim: int | None) -> dict[str, np.ndarray]:
    """The numbers behind :func:`dct_bars`: ``{"x_t": (N,), "x0_hat": (N,)}`` DCT energy per index."""
    return {c: dct_energy(t.normalised[c][step], dim) for c in ("x_t", "x0_hat")}


def haar_curves(t, step: int, dim: int, chunk: str = "x0_hat") -> tuple[np.ndarray, ...]:
    """``(n, A_L, D_L, ..., D_1)``: the chunk's Haar components of ``dim`` in signal space (action
    units); they sum to the chunk's curve."""
    comps = haar_signal_components(t.action[chunk][step], dim)
    return (np.arange(t.horizon, dtype=np.float64), *comps)


def branch_curves(t, step: int, dim: int) -> tuple[np.ndarray, ...]:
    """``(n, base output, fine output, blend)`` of dimension ``dim`` (the network's normalised output)."""
    s = t.trace.steps[step]
    return (np.arange(t.horizon, dtype=np.float64), s.output_base[0][:, dim].astype(np.float64),
            s.output_fine[0][:, dim].astype(np.float64), s.output[0][:, dim].astype(np.float64))


def schedule_curves(t, step: int) -> tuple[np.ndarray, ...]:
    """``(step index, f_t, ω_t · N, marker)`` over all reverse steps; the marker spikes to N at ``step``.

    ``ω_t`` is scaled by N so both share the y axis (ω = 1 at the top)."""
    s = np.arange(t.n_steps, dtype=np.float64)
    mark = np.where(np.arange(t.n_steps) == step, float(t.horizon), 0.0)
    return s, t.cutoffs.astype(np.float64), t.weights * t.horizon, mark


def kfc_curve(cfg, timestep: int) -> tuple[np.ndarray, ...]:
    """``(k, f_max(k), marker)`` over training timesteps ``0..K−1``; the marker spikes at the step's ``t``."""
    K = cfg.scheduler.num_train_timesteps
    g = cfg.guidance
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


def band_markdown(horizon: int, f_base: int, f_t: int, omega: float) -> str:
    """The nested bands ``f_base ≤ f_t ≤ N`` as one row of N cells, and the blend at ``ω_t``."""
    cells = "".join("▓" if i < f_base else ("▒" if i < f_t else "░") for i in range(horizon))
    return (f"`{cells}`  \n▓ base band `[0, {f_base})` ⊂ ▒ fine band `[0, {f_t})` ⊂ ░ all `[0, {horizon})`  \n"
            f"output = (1 − ω)·base + ω·fine with ω = **{omega:.3f}**")


def step_numbers(pair, step: int, dim: int | None) -> dict[str, dict[str, float]]:
    """Per policy: ``t, f_t, ω_t``, energy of ``x_t`` above ``f_t``, Haar energy per band of x̂0."""
    out: dict[str, dict[str, float]] = {}
    for name, t in pair.traces.items():
        s = min(step, t.n_steps - 1)
        out[name] = {"t": int(t.timesteps[s]), "f_t": int(t.cutoffs[s]), "omega": float(t.weights[s]),
                     "energy_above": energy_above(t.normalised["x_t"][s], t.cutoffs[s], dim),
                     "haar_x0": haar_energy(t.normalised["x0_hat"][s], dim), "haar_xt": haar_energy(t.normalised["x_t"][s], dim)}
    return out


def numbers_markdown(pair, step: int, dim: int | None, nums: dict | None = None) -> str:
    """The Numbers section: this step's values and the final chunks' metrics, DP3 beside FGO."""
    from viewers.chunk_views import chunk_distance

    nums = nums or step_numbers(pair, step, dim)
    d, f = pair.dp3, pair.fgo
    md, mf = d.final_metrics, f.final_metrics
    s = min(step, d.n_steps - 1, f.n_steps - 1)
    rows = [
        "| | DP3 | FGO |", "|---|---|---|",
        f"| t | {nums['dp3']['t']} | {nums['fgo']['t']} |",
        f"| f_t | {nums['dp3']['f_t']} | {nums['fgo']['f_t']} |",
        f"| ω_t | {nums['dp3']['omega']:.3f} | {nums['fgo']['omega']:.3f} |",
        f"| x_t energy ≥ f_t | {nums['dp3']['energy_above']:.1%} | {nums['fgo']['energy_above']:.1%} |",
        f"| final ATV | {md['atv']:.4f} | {mf['atv']:.4f} |",
        f"| final JerkRMS (m/s³) | {md['jerk_rms']:.1f} | {mf['jerk_rms']:.1f} |",
        f"| network evals | {d.n_network_evaluations} | {f.n_network_evaluations} |",
        f"| trace time (s) | {d.seconds:.2f} | {f.seconds:.2f} |",
    ]
    rows.append(f"\nweights: DP3 {_short(d.label)} · FGO {_short(f.label)}  \n"
                f"‖x̂0 FGO − DP3‖ (action units): this step **{chunk_distance(f.action['x0_hat'][s], d.action['x0_hat'][s]):.4f}**, "
                f"final **{chunk_distance(f.final_action, d.final_action):.4f}**  \n"
                "ATV over all dims of the final chunk; JerkRMS of its positions (dims 0–2) at 20 Hz.")
    return "\n".join(rows)


def haar_markdown(pair, step: int, dim: int | None, nums: dict | None = None) -> str:
    """Energy per Haar band of x̂0 and x_t (normalised units) for both policies at this step."""
    nums = nums or step_numbers(pair, step, dim)
    bands = haar_band_names(pair.fgo.horizon)
    rows = ["| energy | " + " | ".join(bands) + " |", "|---|" + "---|" * len(bands)]
    for p in ("dp3", "fgo"):
        for c, key in (("x̂0", "haar_x0"), ("x_t", "haar_xt")):
            rows.append(f"| {p.upper()} {c} | " + " | ".join(f"{v:.2f}" for v in nums[p][key]) + " |")
    return "\n".join(rows)


def _short(label: str) -> str:
    from pathlib import Path

    from viewers.widgets.status import md_escape

    if label.endswith(".pt"):
        p = Path(label)
        return md_escape("/".join(p.parts[-3:]))
    return md_escape(label)
