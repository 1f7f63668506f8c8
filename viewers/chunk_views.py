"""Per-chunk views shared by the Inspect tab and the Rerun logger: spectra, energy above ``f_t``, Haar levels, metrics.

All functions take one chunk of shape ``(N, D)`` (numpy) and a dimension ``dim`` (an index, or
``None`` for the energy summed over dimensions). Spectra use the orthonormal DCT-II of
:mod:`fgo_studio.frequency`, so the energy of a chunk equals the energy of its coefficients and
``energy_above(x, f) = ‖H_f x‖² / ‖x‖²``: how far ``x`` is from the sub-frequency manifold
``M_f = {x : H_f x = 0}``.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.frequency import dct, haar_decompose
from fgo_studio.metrics import CONTROL_DT, atv, jerk_rms


def _chunk(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"a chunk must have shape (N, D), got {a.shape}")
    return a


def dct_coefficients(x: np.ndarray, dim: int) -> np.ndarray:
    """(N,) orthonormal DCT-II coefficients of dimension ``dim`` of the chunk ``x`` (N, D)."""
    return dct(_chunk(x))[:, dim]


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


def haar_levels(x: np.ndarray, dim: int | None = None) -> list[np.ndarray]:
    """Multilevel Haar coefficients ``[cA_L, cD_L, ..., cD_1]`` of ``dim`` (or, for ``None``, the
    energy ``Σ_d c²`` per coefficient position)."""
    coeffs = haar_decompose(_chunk(x))
    if dim is None:
        return [(c**2).sum(axis=1) for c in coeffs]
    return [c[:, dim] for c in coeffs]


def haar_energy(x: np.ndarray, dim: int | None = None) -> np.ndarray:
    """(L+1,) energy per Haar band (approximation first); sums to the chunk's energy (orthonormal Haar)."""
    coeffs = haar_decompose(_chunk(x))
    return np.array([float((c**2).sum()) if dim is None else float((c[:, dim] ** 2).sum()) for c in coeffs])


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
