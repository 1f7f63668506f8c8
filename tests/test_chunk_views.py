"""Per-chunk views shared by the Inspect tab and the Rerun logger."""

import numpy as np
import pytest

from fgo_studio.frequency import dct, haar_components, haar_decompose, high_pass
from viewers.inspect.chunk_views import (chunk_metrics, dct_energy, energy_above, haar_band_names, haar_energy, haar_levels,
                                 haar_signal_components)
from viewers.inspect.plots import bar_outline


def test_energy_above_is_the_distance_to_the_sub_frequency_manifold():
    x = np.random.default_rng(0).standard_normal((16, 10))
    for f in (0, 3, 9, 16):
        want = (high_pass(x, f) ** 2).sum() / (x**2).sum()
        assert energy_above(x, f) == pytest.approx(want, rel=1e-10)
        assert energy_above(x, f, dim=4) == pytest.approx((high_pass(x, f)[:, 4] ** 2).sum() / (x[:, 4] ** 2).sum(), rel=1e-10)
    np.testing.assert_allclose(dct_energy(x), (dct(x) ** 2).sum(1))
    assert energy_above(np.zeros((16, 2)), 3) == 0.0


def test_haar_matrices_match_pywavelets():
    x = np.random.default_rng(1).standard_normal((16, 10))
    assert haar_band_names(16) == ["A4", "D4", "D3", "D2", "D1"]
    for got, want in zip(haar_levels(x, 2), haar_decompose(x)):
        np.testing.assert_allclose(got, want[:, 2], atol=1e-12)
    for got, want in zip(haar_signal_components(x, 3), haar_components(x)):
        np.testing.assert_allclose(got, want[:, 3], atol=1e-12)
    np.testing.assert_allclose(sum(haar_signal_components(x, 3)), x[:, 3], atol=1e-12)
    assert haar_energy(x).sum() == pytest.approx((x**2).sum())  # orthonormal Haar keeps energy


def test_chunk_metrics_and_bar_outline():
    t = np.arange(16)[:, None] * np.ones((1, 10)) * 0.01  # constant velocity: no jerk
    m = chunk_metrics(t)
    assert m["atv"] == pytest.approx(0.01) and m["jerk_rms"] == pytest.approx(0.0, abs=1e-6)
    x, a, b = bar_outline([np.array([1.0, 2.0]), np.array([3.0, 4.0])])
    assert len(x) == 16 and np.all(np.diff(x) >= 0)
    assert a.reshape(2, 8)[:, 1].tolist() == [1.0, 2.0] and b.reshape(2, 8)[:, 5].tolist() == [3.0, 4.0]
