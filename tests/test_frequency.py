"""Frequency operators: agreement with scipy's DCT and the paper's Eq. 5, projection laws, Haar."""

import numpy as np
import pytest
import scipy.fft
import torch

from fgo_studio import dct, dct_spectrum, haar_decompose, high_pass, idct, low_pass
from fgo_studio.errors import ConfigError
from fgo_studio.frequency import haar_components, haar_reconstruct, projection_stack

N, D = 16, 10


def _scipy_low_pass(x: np.ndarray, f: int) -> np.ndarray:
    c = scipy.fft.dct(x, type=2, norm="ortho", axis=-2)
    c[..., f:, :] = 0.0
    return scipy.fft.idct(c, type=2, norm="ortho", axis=-2)


def _eq5_low_pass(x: np.ndarray, f: int) -> np.ndarray:
    """Paper Eq. 5: unnormalised DCT-II, then 1/N (C_0 + 2 Σ_{0<i<f} C_i cos(π/N (n+½) i))."""
    n = x.shape[-2]
    idx = np.arange(n)
    out = np.zeros_like(x)
    coeffs = [np.einsum("n,...nd->...d", np.cos(np.pi / n * (idx + 0.5) * i), x) for i in range(n)]
    for i in range(f):
        w = 1.0 if i == 0 else 2.0
        out += w / n * np.cos(np.pi / n * (idx + 0.5) * i)[:, None] * coeffs[i][..., None, :]
    return out


@pytest.mark.parametrize("f", [0, 1, 3, 8, 15, 16])
def test_low_pass_matches_scipy_and_eq5(f):
    rng = np.random.default_rng(f)
    x = rng.normal(size=(4, N, D))
    ours = low_pass(x, f)
    np.testing.assert_allclose(ours, _scipy_low_pass(x, f), atol=1e-12)
    np.testing.assert_allclose(ours, _eq5_low_pass(x, f), atol=1e-10)
    t = low_pass(torch.from_numpy(x), f)
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    np.testing.assert_allclose(t.numpy(), ours, atol=1e-12)


def test_projection_laws():
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(size=(3, N, D))).float()
    for f in range(N + 1):
        lf = low_pass(x, f)
        torch.testing.assert_close(low_pass(lf, f), lf, atol=1e-5, rtol=0)
        torch.testing.assert_close(lf + high_pass(x, f), x, atol=1e-5, rtol=0)
    torch.testing.assert_close(low_pass(x, N), x, atol=1e-5, rtol=0)
    assert torch.count_nonzero(low_pass(x, 0)) == 0
    p = projection_stack(N)
    assert p.shape == (N + 1, N, N)
    np.testing.assert_allclose(p[5] @ p[5], p[5], atol=1e-12)
    np.testing.assert_allclose(p[5], p[5].T, atol=1e-12)  # orthogonal projection


def test_per_sample_cutoffs_in_one_batch():
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.normal(size=(5, N, D))).float()
    f = torch.tensor([0, 3, 7, 12, 16])
    out = low_pass(x, f)
    for b in range(5):
        torch.testing.assert_close(out[b], low_pass(x[b], int(f[b])), atol=1e-6, rtol=0)
    out_np = low_pass(x.numpy(), f.numpy())
    np.testing.assert_allclose(out_np, out.numpy(), atol=1e-5)


def test_dct_round_trip_and_spectrum():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(N, D))
    np.testing.assert_allclose(idct(dct(x)), x, atol=1e-12)
    np.testing.assert_allclose(dct(x), scipy.fft.dct(x, norm="ortho", axis=0), atol=1e-12)
    # a pure cosine at frequency 4 puts all its energy in coefficient 4
    n = np.arange(N)
    sig = np.cos(np.pi / N * (n + 0.5) * 4)[:, None]
    spec = dct_spectrum(sig)[:, 0]
    assert spec.argmax() == 4 and spec[4] == pytest.approx(np.sqrt(N / 2))
    assert np.delete(spec, 4).max() < 1e-10


def test_haar_reconstructs_and_components_sum():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(2, N, D))
    coeffs = haar_decompose(x)
    assert len(coeffs) == 5  # log2(16) levels + approximation
    assert coeffs[0].shape == (2, 1, D) and coeffs[-1].shape == (2, N // 2, D)
    np.testing.assert_allclose(haar_reconstruct(coeffs), x, atol=1e-12)
    comps = haar_components(torch.from_numpy(x), level=2)
    assert len(comps) == 3
    np.testing.assert_allclose(sum(comps), x, atol=1e-12)
    # the approximation at level 2 is piecewise constant over blocks of 4
    a = comps[0][0, :, 0]
    np.testing.assert_allclose(a[:4], np.full(4, x[0, :4, 0].mean()), atol=1e-12)


def test_bad_cutoffs_raise():
    x = np.zeros((2, N, D))
    with pytest.raises(ConfigError, match=r"\[0, N=16\]"):
        low_pass(x, 17)
    with pytest.raises(ConfigError, match="batch shape"):
        low_pass(x, np.array([1, 2, 3]))
    with pytest.raises(ConfigError, match=r"\(\.\.\., N, D\)"):
        low_pass(np.zeros(5), 2)
