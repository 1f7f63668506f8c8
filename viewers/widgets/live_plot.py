"""``LivePlot``: a uPlot chart whose data may be set at any rate but is sent at most a few times
per second.

Panels that follow a growing series (a loss curve from ``events.jsonl``, a rollout's actions)
call :meth:`LivePlot.set_data` as often as they like; the browser receives the latest data at
most every ``min_interval_s`` seconds, the last call always arriving (a timer flushes it).

Until the first non-empty data the title ends in " · no data yet" (no dummy axis passes for a
curve), and with ``log_y="auto"`` the y axis turns logarithmic once the data is positive and spans
:data:`~viewers.widgets.plot_scales.LOG_RATIO` (a loss from 1 to 0.005).
"""

from __future__ import annotations

import threading
import time
from typing import Sequence

import numpy as np
import viser
import viser.uplot as uplot

from viewers.widgets.plot_scales import linear_scale, log_scale, wants_log

NO_DATA = " · no data yet"
"""Appended to the title of a chart that has no data."""

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
"""Series colours, in order (matplotlib's tab10)."""


class LivePlot:
    """A rate-limited uPlot line chart.

    Args:
        gui: the server's GUI API.
        title: chart title.
        x_label: name of the x series (first column).
        series: names of the y series.
        min_interval_s: shortest time between two sends [s].
        height: chart height [px].
        colors: one CSS colour per y series (default :data:`PALETTE`).
        log_y: ``"auto"`` (log once the data calls for it), ``True`` or ``False``.
    """

    def __init__(self, gui: "viser.GuiApi", title: str, x_label: str, series: Sequence[str],
                 min_interval_s: float = 0.25, height: int = 180, colors: Sequence[str] | None = None,
                 log_y: bool | str = "auto") -> None:
        self.series = tuple(series)
        self.title = title
        self.log_y = log_y
        self.is_log = log_y is True
        self.has_data = False
        self.min_interval_s = float(min_interval_s)
        colors = tuple(colors or PALETTE)
        self._lock = threading.Lock()
        self._pending: tuple[np.ndarray, ...] | None = None
        self._last_sent = 0.0
        self._timer: threading.Timer | None = None
        self.sends = 0
        """How many times data was sent to the browsers (for tests and benchmarks)."""
        empty = tuple(np.zeros(1) for _ in range(len(self.series) + 1))
        self.handle = gui.add_uplot(
            data=empty,
            series=(uplot.Series(label=x_label),
                    *(uplot.Series(label=name, stroke=colors[i % len(colors)], width=2) for i, name in enumerate(self.series))),
            title=title + NO_DATA, aspect=2.0, height=height,
            scales=self._scales(),
            legend=uplot.Legend(show=True),
        )

    def set_data(self, x: np.ndarray, *ys: np.ndarray) -> None:
        """Replace the chart's data: ``x`` of shape ``(n,)`` and one ``(n,)`` array per series."""
        if len(ys) != len(self.series):
            raise ValueError(f"expected {len(self.series)} y series ({self.series}), got {len(ys)}")
        data = (np.asarray(x, dtype=np.float64), *(np.asarray(y, dtype=np.float64) for y in ys))
        n = len(data[0])
        if any(len(d) != n for d in data):
            raise ValueError(f"every series needs {n} values, got {[len(d) for d in data]}")
        with self._lock:
            self._pending = data
            wait = self._last_sent + self.min_interval_s - time.monotonic()
            if wait <= 0:
                self._flush_locked()
            elif self._timer is None:
                self._timer = threading.Timer(wait, self._flush)
                self._timer.daemon = True
                self._timer.start()

    def _flush(self) -> None:
        with self._lock:
            self._timer = None
            self._flush_locked()

    def _flush_locked(self) -> None:
        if self._pending is None:
            return
        data, self._pending = self._pending, None
        has_data = len(data[0]) > 0
        if not has_data:  # uPlot needs at least one point
            data = tuple(np.zeros(1) for _ in data)
        log = self.log_y is True or (self.log_y == "auto" and has_data and wants_log(*data[1:]))
        if log != self.is_log:
            self.is_log = log
            self.handle.scales = self._scales()
        if has_data != self.has_data:
            self.has_data = has_data
            self.handle.title = self.title + ("" if has_data else NO_DATA)
        self.handle.data = data
        self._last_sent = time.monotonic()
        self.sends += 1

    def _scales(self) -> dict:
        return {"x": uplot.Scale(time=False, auto=True), "y": log_scale() if self.is_log else linear_scale()}

    @property
    def data(self) -> tuple[np.ndarray, ...]:
        """The data last sent to the browsers."""
        return self.handle.data

    def close(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
