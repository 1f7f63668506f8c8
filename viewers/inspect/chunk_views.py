"""Per-chunk views shared by the Inspect tab and the Rerun logger: spectra, energy above ``f_t``, Haar levels, metrics.

All functions take one chunk of shape ``(N, D)`` (numpy) and a dimension ``dim`` (an index, or
``None`` for the energy summed over dimensions). Spectra use the orthonormal DCT-II of
:mod:`fgo_studio.frequency`, so the energy of a chunk equals the energy of its coefficients and
``energy_above(x, f) = ‖H_f x‖² / ‖x‖²``: how far ``x`` is from the sub-frequency manifold
``M_f = {x : H_f x = 0}``.
"""

from __future__ import annotations

import functools

import numpy as np

from fgo_studio.frequency import dct, haar_components, haar_decompose
from fgo_studio.metrics import CONTROL_DT, atv, jerk_rms


def _chunk(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"a chunk must have shape (N, D), got {a.shape}")
    return a


def dct_energy(x: np.ndarray, dim: int | None = None) -> np.ndarray:
    """(N,) energy ``c_i²`` per frequency index, of ``dim`` or summed over dimensions (``None``)."""
    c2 = dct(_chunk(x)) ** 2
    return c2.sum(axis=1) if dim is None else c2[:, dim]


def energy_above(x: np.ndarray, f: int, dim: int | None = None) -> float:
    """Fraction of the chunk's energy in frequency indices ``≥ f`` (0 when the chunk is all zero)."""
    e = dct_energy(x, dim)
    total = float(e.sum())
    return 0.0 if total <= 0.0 else float(e[int(f):].sum() / total)


def haar_band_names(n: int) -> list[str]:
    """Names of the Haar bands of a length-``n`` chunk: ``A<L>``, ``D<L>``, ..., ``D1`` (coarse to fine)."""
    import pywt

    level = pywt.dwt_max_level(n, "haar")
    return [f"A{level}"] + [f"D{j}" for j in range(level, 0, -1)]


@functools.lru_cache(maxsize=8)
def haar_matrices(n: int) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Haar analysis as matrices for length-``n`` chunks: ``(W_j, P_j)`` per band (coarse first).

    ``W_j`` (n_j, n) gives band j's coefficients (:func:`fgo_studio.frequency.haar_decompose`),
    ``P_j`` (n, n) its component in signal space (:func:`fgo_studio.frequency.haar_components`).
    Both are linear, so one matmul replaces PyWavelets' per-call overhead when scrubbing.
    """
    eye = np.eye(n)
    W = tuple(np.ascontiguousarray(c) for c in haar_decompose(eye))  # column k = coefficients of e_k
    P = tuple(np.ascontiguousarray(c) for c in haar_components(eye))
    return W, P


def haar_levels(x: np.ndarray, dim: int | None = None) -> list[np.ndarray]:
    """Multilevel Haar coefficients ``[cA_L, cD_L, ..., cD_1]`` of ``dim`` (or, for ``None``, the
    energy ``Σ_d c²`` per coefficient position)."""
    a = _chunk(x)
    W, _ = haar_matrices(a.shape[0])
    coeffs = [w @ a for w in W]
    if dim is None:
        return [(c**2).sum(axis=1) for c in coeffs]
    return [c[:, dim] for c in coeffs]


def haar_energy(x: np.ndarray, dim: int | None = None) -> np.ndarray:
    """(L+1,) energy per Haar band (approximation first); sums to the chunk's energy (orthonormal Haar)."""
    a = _chunk(x)
    W, _ = haar_matrices(a.shape[0])
    return np.array([float(((w @ a) ** 2).sum()) if dim is None else float(((w @ a[:, dim]) ** 2).sum()) for w in W])


def haar_signal_components(x: np.ndarray, dim: int) -> list[np.ndarray]:
    """Haar components of dimension ``dim`` in signal space, approximation first; they sum to ``x[:, dim]``."""
    a = _chunk(x)
    _, P = haar_matrices(a.shape[0])
    return [p @ a[:, dim] for p in P]


def chunk_metrics(chunk: np.ndarray, dt: float = CONTROL_DT) -> dict[str, float]:
    """Smoothness of one predicted chunk (action units), over the whole chunk.

    - ``atv``: ATV of the chunk's commands (all dimensions), action units per step.
    - ``jerk_rms``: JerkRMS of the commanded positions (dims 0–2) at the control period, m/s³
      (the paper's JerkRMS uses joint positions; a chunk has none).
    """
    a = _chunk(chunk)
    return {"atv": atv(a, window=None), "jerk_rms": jerk_rms(a[:, :3], dt=dt, window=None)}


def chunk_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Frobenius norm ``‖a − b‖`` of two chunks (same units)."""
    return float(np.linalg.norm(_chunk(a) - _chunk(b)))
