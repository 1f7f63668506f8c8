"""Figures of the smoothness experiment (PNG, matplotlib's Agg backend, written atomically).

- :func:`plot_tradeoff`: success rate against JerkRMS, one point per method with ± std error
  bars, so a reader sees where FGO sits among the post-hoc cut-offs.
- :func:`plot_val_loss`: the validation-loss curves of the trainings (from ``events.jsonl``), so a
  reader can judge convergence when the budget is smaller than the paper's.
- :func:`plot_success_vs_step`: success and JerkRMS of the periodic checkpoints against training
  step, so a reader sees whether success has stopped rising (the validation loss does not tell).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

from fgo_studio.atomic import atomic_path


def _pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (temporary file, fsync, rename) and close it."""
    try:
        path = Path(path)
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
        return path
    finally:
        _pyplot().close(fig)


def plot_tradeoff(points: Sequence[dict[str, Any]], path: str | os.PathLike, title: str) -> Path:
    """Success (%) against JerkRMS (rad/s³) per method.

    Args:
        points: ``{"method", "success_mean", "success_std", "jerk_mean", "jerk_std"}`` per method;
            success in [0, 1].
        path: PNG to write.
        title: figure title (task, observations, budget).
    """
    plt = _pyplot()

    # A legend, not labels beside the points: methods often land on top of each other.
    others = ["C2", "C4", "C5", "C6", "C7", "C8", "C9", "C1", "k"]  # never FGO's red or DP3's blue
    fig, ax = plt.subplots(figsize=(6.4, 4.4 + 0.22 * ((len(points) + 1) // 2)))
    n_other = 0
    for p in points:
        name = p["method"]
        if name in ("FGO", "DP3"):
            colour, marker, size = ("#d62728", "o", 9) if name == "FGO" else ("#1f77b4", "o", 7)
        else:
            colour, n_other = others[n_other % len(others)], n_other + 1
            marker, size = ("s", 6) if name.startswith("FGO") else ("D", 5)
        ax.errorbar(p["jerk_mean"], 100 * p["success_mean"], xerr=p["jerk_std"], yerr=100 * p["success_std"],
                    fmt=marker, color=colour, capsize=3, markersize=size, label=name)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=8, frameon=False)
    ax.set_xlabel("JerkRMS (rad/s³), lower is smoother")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def plot_val_loss(curves: dict[str, tuple[list[int], list[float]]], path: str | os.PathLike, title: str) -> Path:
    """Validation loss against training step, one line per run (``{name: (steps, losses)}``)."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, (steps, losses) in curves.items():
        if steps:
            ax.plot(steps, losses, marker="o", markersize=3, label=name)
    ax.set_xlabel("training step")
    ax.set_ylabel("validation loss (EMA weights)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def plot_success_vs_step(curve: dict[str, Sequence[dict[str, Any]]], path: str | os.PathLike, title: str) -> Path:
    """Success (%) and JerkRMS (rad/s³) against training step, one line per policy.

    Args:
        curve: ``{label: [{"step", "episodes", "success_mean", "jerk_mean", "jerk_std"}, ...]}``;
            success in [0, 1]. Error bars are ``success_err`` / ``jerk_err`` where a point has
            them (for example the std over seeds), else standard errors over the episodes:
            binomial ``sqrt(p (1 - p) / n)`` for success, ``std / sqrt(n)`` for JerkRMS.
        path: PNG to write.
        title: figure title (task, observations, budget).
    """
    plt = _pyplot()

    colours = {"FGO": "#d62728", "DP3": "#1f77b4"}
    fig, (ax_s, ax_j) = plt.subplots(1, 2, figsize=(9.6, 3.8))
    for label, pts in curve.items():
        pts = sorted(pts, key=lambda p: p["step"])
        steps = [p["step"] for p in pts]
        n = [max(1, int(p["episodes"])) for p in pts]
        succ = [100 * p["success_mean"] for p in pts]
        s_err = [100 * p.get("success_err", math.sqrt(p["success_mean"] * (1 - p["success_mean"]) / k)) for p, k in zip(pts, n)]
        j_err = [p.get("jerk_err", p["jerk_std"] / math.sqrt(k)) for p, k in zip(pts, n)]
        kw = dict(marker="o", markersize=4, capsize=3, color=colours.get(label), label=label)
        ax_s.errorbar(steps, succ, yerr=s_err, **kw)
        ax_j.errorbar(steps, [p["jerk_mean"] for p in pts], yerr=j_err, **kw)
    ax_s.set_ylabel("success (%)")
    ax_s.set_ylim(-5, 105)
    ax_j.set_ylabel("JerkRMS (rad/s³), lower is smoother")
    for ax in (ax_s, ax_j):
        ax.set_xlabel("training step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)
