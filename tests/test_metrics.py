"""Smoothness metrics on analytic signals."""

import math

import numpy as np
import pytest

from fgo_studio.errors import FGOStudioError
from fgo_studio.metrics import atv, jerk, jerk_rms, mean_std, format_mean_std


def test_atv_of_ramp_is_slope():
    t = np.arange(40, dtype=np.float64)
    a = np.stack([0.5 * t, -2.0 * t, np.zeros_like(t)], axis=1)  # slopes 0.5, -2, 0
    # all 32 first steps: mean |Δ| over dims = (0.5 + 2 + 0) / 3
    assert atv(a) == pytest.approx(2.5 / 3)
    assert atv(a, window=None) == pytest.approx(2.5 / 3)


def test_atv_window_only_sees_first_32_steps():
    a = np.zeros((64, 2))
    a[40:] = 100.0  # a jump after the approach phase
    assert atv(a) == 0.0
    assert atv(a, window=None) > 0.0
    b = np.zeros((10, 1))
    b[5] = 1.0  # up and down: 2 units over 9 steps
    assert atv(b) == pytest.approx(2.0 / 9)


def test_jerk_rms_of_cubic_is_known_constant():
    dt = 1 / 20
    c = np.array([0.3, -1.2])
    t = np.arange(32) * dt
    q = t[:, None] ** 3 * c[None, :]
    j = jerk(q, dt)
    assert j.shape == (29, 2)
    np.testing.assert_allclose(j, np.broadcast_to(6 * c, j.shape), rtol=1e-6)
    norm2 = float((6 * c) @ (6 * c))
    # paper normaliser: sqrt(29 * |6c|^2 / 31)
    assert jerk_rms(q, dt) == pytest.approx(math.sqrt(29 * norm2 / 31), rel=1e-6)
    assert jerk_rms(q, dt, normalise="mean") == pytest.approx(6 * np.linalg.norm(c), rel=1e-6)


def test_jerk_rms_of_quadratic_is_zero_and_short_is_nan():
    t = np.arange(20) / 20
    assert jerk_rms(np.stack([t**2, 3 * t + 1], 1)) == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(jerk_rms(np.zeros((3, 7))))
    assert math.isnan(atv(np.zeros((1, 7))))


def test_bad_input_raises_clear_error():
    with pytest.raises(FGOStudioError, match="shape"):
        atv(np.zeros((2, 3, 4)))
    with pytest.raises(FGOStudioError, match="NaN"):
        jerk_rms(np.full((10, 2), np.nan))


def test_mean_std_ignores_nan():
    s = mean_std([1.0, 3.0, float("nan")])
    assert s == {"mean": 2.0, "std": 1.0, "n": 2}
    assert format_mean_std(s, 1) == "2.0 ± 1.0"
    assert mean_std([])["n"] == 0
