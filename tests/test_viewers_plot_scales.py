"""Readable charts: "no data yet" on an empty plot, a log axis when a loss spans decades, and a
vertical cursor line instead of a spike in the data (a real viser server, no browser)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_cursor_line_is_vertical_and_leaves_the_curves_alone():
    from viewers.widgets.plot_scales import cursor_line

    x = np.arange(5, dtype=np.float64)
    y = np.array([3.0, 3.0, 2.0, 1.0, 1.0])
    xs, ys, line = cursor_line(x, [y], at=2, lo=0.0, hi=16.0)
    assert list(xs) == [0, 1, 2, 2, 2, 3, 4]  # sample 2 three times: the line goes straight up and down
    assert list(line) == [0, 0, 0, 16, 0, 0, 0]
    assert list(ys) == [3, 3, 2, 2, 2, 1, 1]  # the curve is the same polyline (a repeated point)
    assert np.all(np.diff(xs) >= 0)
    _, _, end = cursor_line(x, [y], at=99, lo=0.0, hi=1.0)  # clipped to the last sample
    assert end[-2] == 1.0


def test_wants_log():
    from viewers.widgets.plot_scales import wants_log

    assert wants_log(np.geomspace(1.0, 0.005, 50))
    assert not wants_log(np.linspace(1.0, 0.5, 50))  # a factor of 2: linear reads better
    assert not wants_log(np.array([0.0, 1.0, 100.0]))  # a zero: no log axis


def test_live_plot_says_no_data_yet_and_turns_log(server):
    from viewers.widgets.live_plot import NO_DATA, LivePlot

    p = LivePlot(server.gui, "validation loss", "step", ["val_loss"], min_interval_s=0.0)
    try:
        assert p.handle.title == "validation loss" + NO_DATA and not p.has_data
        p.set_data(np.arange(3.0), np.array([1.0, 0.8, 0.7]))
        assert p.handle.title == "validation loss" and not p.is_log and p.handle.scales["y"].get("distr") in (None, 1)
        steps = np.arange(50.0)
        p.set_data(steps, np.geomspace(1.0, 0.002, 50))
        assert p.is_log and p.handle.scales["y"]["distr"] == 3
        p.set_data(np.zeros(0), np.zeros(0))
        assert p.handle.title.endswith(NO_DATA)
    finally:
        p.close()
