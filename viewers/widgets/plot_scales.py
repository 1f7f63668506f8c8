"""Readable uPlot charts: log or asinh y scales where the range calls for one, and a vertical
cursor line for "this step".

- **Log scale** (uPlot ``distr: 3``) for series that are positive and span at least
  :data:`LOG_RATIO` (a loss from 1 to 0.005): on a linear axis the end of the curve is a flat line.
- **asinh scale** (uPlot ``distr: 4``) for spectra, which hold zeros (a log axis cannot) and one
  large DC term (about 11 for ``x̂0`` beside bars below 1): linear below ``linear_below``,
  logarithmic above.
- **Cursor line**: uPlot's aligned mode has one x per sample, so a vertical line at ``x = at`` is
  drawn as a series over a repeated x (``at, at, at``) going ``lo → hi → lo``; the other series
  repeat their value there, so their curves are unchanged. This replaces a marker series that
  rose from 0 to the maximum at one sample and drew a triangle into the data.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import viser.uplot as uplot

__all__ = ["LOG_RATIO", "asinh_scale", "cursor_line", "linear_scale", "log_scale", "wants_log"]

LOG_RATIO = 100.0
"""max / min of positive data from which a log y axis is used."""


def wants_log(*ys: np.ndarray, ratio: float = LOG_RATIO) -> bool:
    """Whether the finite values of ``ys`` are all > 0 and span at least ``ratio`` (max / min)."""
    vals = np.concatenate([np.asarray(y, np.float64).ravel() for y in ys]) if ys else np.zeros(0)
    vals = vals[np.isfinite(vals)]
    if len(vals) < 2 or vals.min() <= 0:
        return False
    return bool(vals.max() / vals.min() >= ratio)


def linear_scale() -> uplot.Scale:
    return uplot.Scale(auto=True)


def log_scale() -> uplot.Scale:
    """A base-10 log y scale."""
    return uplot.Scale(auto=True, distr=3, log=10)


def asinh_scale(linear_below: float = 0.05) -> uplot.Scale:
    """An asinh y scale: linear for ``|y| < linear_below``, logarithmic above (zeros allowed)."""
    return uplot.Scale(auto=True, distr=4, asinh=float(linear_below))


def cursor_line(x: np.ndarray, ys: Sequence[np.ndarray], at: int, lo: float, hi: float) -> tuple[np.ndarray, ...]:
    """Aligned uPlot data ``(x', *ys', line)`` with a vertical line at sample index ``at``.

    Args:
        x: ``(n,)`` ascending x values.
        ys: series of shape ``(n,)`` each.
        at: index of the sample the line marks (clipped to ``[0, n)``).
        lo, hi: the line's y extent (the chart's y range).

    Returns:
        ``n + 2`` samples per series: sample ``at`` repeated three times; the line series is
        ``lo`` everywhere but ``hi`` at the middle repeat (a vertical stroke, no slope).
    """
    x = np.asarray(x, np.float64)
    n = len(x)
    if n == 0:
        return (x, *(np.asarray(y, np.float64) for y in ys), np.zeros(0))
    k = int(np.clip(at, 0, n - 1))
    idx = np.concatenate([np.arange(k + 1), [k, k], np.arange(k + 1, n)])
    line = np.full(n + 2, float(lo))
    line[k + 1] = float(hi)
    return (x[idx], *(np.asarray(y, np.float64)[idx] for y in ys), line)
