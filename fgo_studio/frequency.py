"""Frequency operators along the time axis of action chunks (paper §3.1, docs/method.md).

All operators act on arrays of shape ``(..., N, D)``: ``N`` time steps (the chunk horizon),
``D`` action dimensions, filtered one dimension at a time along ``N``.

* ``dct`` / ``idct``: the orthonormal DCT-II and its inverse,
  ``C[i, n] = s_i · cos(π/N · (n + ½) · i)`` with ``s_0 = √(1/N)``, ``s_i = √(2/N)``.
* ``low_pass(x, f) = Cᵀ · diag(1[i < f]) · C · x`` keeps the first ``f`` coefficients
  (``L_f`` in the paper); ``high_pass = I − L_f`` (``H_f``).
* ``dct_spectrum``: per-dimension DCT coefficients (for the viewer's spectra).
* ``haar_decompose`` / ``haar_reconstruct``: multi-level Haar components (PyWavelets).

Why hand-written: at N = 16 an FFT buys nothing, and ``f`` may differ per batch element, which
``scipy.fft``/``torch.fft`` do not express. A stack of ``N+1`` precomputed ``N×N`` projection
matrices indexed by ``f`` turns a per-sample cut-off into one batched matmul. The stacks are
cached per (N, dtype, device).

Both numpy arrays and torch tensors are accepted; torch is imported only for tensors.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import numpy as np

from fgo_studio.errors import ConfigError


@functools.lru_cache(maxsize=32)
def dct_matrix_np(n: int) -> np.ndarray:
    """Orthonormal DCT-II matrix ``C`` of shape ``(n, n)`` in float64 (rows = frequencies)."""
    if n < 1:
        raise ConfigError(f"DCT size must be >= 1, got {n=}")
    i = np.arange(n)[:, None]
    k = np.arange(n)[None, :]
    c = np.cos(np.pi / n * (k + 0.5) * i)
    c[0] *= np.sqrt(1.0 / n)
    c[1:] *= np.sqrt(2.0 / n)
    c.setflags(write=False)
    return c


@functools.lru_cache(maxsize=32)
def projection_stack_np(n: int) -> np.ndarray:
    """``(n+1, n, n)`` float64 stack ``P[f] = Cᵀ diag(1[i<f]) C`` for ``f = 0..n``."""
    c = dct_matrix_np(n)
    stack = np.zeros((n + 1, n, n))
    for f in range(1, n + 1):
        stack[f] = c[:f].T @ c[:f]
    stack.setflags(write=False)
    return stack


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


@functools.lru_cache(maxsize=64)
def _torch_cached(name: str, n: int, dtype: Any, device: Any) -> Any:
    import torch

    src = {"dct": dct_matrix_np, "proj": projection_stack_np}[name](n)
    return torch.tensor(np.array(src), dtype=dtype, device=device)


def dct_matrix(n: int, like: Any = None) -> Any:
    """DCT matrix ``(n, n)`` as numpy, or as a tensor matching ``like``'s dtype and device."""
    if like is not None and _is_torch(like):
        return _torch_cached("dct", n, like.dtype, like.device)
    return dct_matrix_np(n)


def projection_stack(n: int, like: Any = None) -> Any:
    """Low-pass projection stack ``(n+1, n, n)``; tensor when ``like`` is a tensor."""
    if like is not None and _is_torch(like):
        return _torch_cached("proj", n, like.dtype, like.device)
    return projection_stack_np(n)


def _check_x(x: Any) -> int:
    if x.ndim < 2:
        raise ConfigError(f"expected an array of shape (..., N, D), got shape {tuple(x.shape)}")
    return int(x.shape[-2])


def _check_cutoff(f: Any, n: int, batch_shape: Sequence[int]) -> None:
    fs = np.asarray(f.detach().cpu() if _is_torch(f) else f)
    if fs.size and (fs.min() < 0 or fs.max() > n):
        raise ConfigError(f"cut-off f must lie in [0, N={n}], got values in [{fs.min()}, {fs.max()}]")
    if fs.ndim > 0 and tuple(fs.shape) != tuple(batch_shape):
        raise ConfigError(
            f"per-sample cut-offs must have the batch shape {tuple(batch_shape)}, got {tuple(fs.shape)}"
        )


def low_pass(x: Any, f: Any) -> Any:
    """``L_f(x)``: keep the first ``f`` DCT coefficients of ``x`` along the time axis.

    Args:
        x: array or tensor of shape ``(..., N, D)``.
        f: an int in ``[0, N]``, or one value per batch element (shape ``x.shape[:-2]``).

    Returns:
        Same type, shape and dtype as ``x``.
    """
    n = _check_x(x)
    batch_shape = tuple(x.shape[:-2])
    if _is_torch(x):
        import torch

        stack = projection_stack(n, like=x)
        if isinstance(f, (int, np.integer)):
            _check_cutoff(f, n, batch_shape)
            return torch.matmul(stack[int(f)], x)
        f_t = torch.as_tensor(f, device=x.device).long()
        if f_t.device.type == "cpu":  # on an accelerator the check would force a sync per call
            _check_cutoff(f_t, n, batch_shape)
        return torch.matmul(stack[f_t], x)
    xa = np.asarray(x)
    stack = projection_stack_np(n).astype(xa.dtype if xa.dtype.kind == "f" else np.float64, copy=False)
    _check_cutoff(f, n, batch_shape)
    fa = np.asarray(f)
    return np.matmul(stack[fa.astype(np.int64)] if fa.ndim else stack[int(fa)], xa)


def high_pass(x: Any, f: Any) -> Any:
    """``H_f(x) = x − L_f(x)``: the DCT coefficients ``i ≥ f``. Same shapes as :func:`low_pass`."""
    return x - low_pass(x, f)


def dct(x: Any) -> Any:
    """Orthonormal DCT-II along the time axis: ``(..., N, D) → (..., N, D)`` coefficients."""
    n = _check_x(x)
    if _is_torch(x):
        import torch

        return torch.matmul(dct_matrix(n, like=x), x)
    return np.matmul(dct_matrix_np(n), np.asarray(x))


def idct(c: Any) -> Any:
    """Inverse of :func:`dct` (``Cᵀ · c``)."""
    n = _check_x(c)
    if _is_torch(c):
        import torch

        return torch.matmul(dct_matrix(n, like=c).T, c)
    return np.matmul(dct_matrix_np(n).T, np.asarray(c))


def dct_spectrum(x: Any) -> np.ndarray:
    """Per-dimension DCT magnitude spectrum: ``(..., N, D) → (..., N, D)`` of ``|C · x|`` (numpy)."""
    if _is_torch(x):
        x = x.detach().cpu().numpy()
    return np.abs(dct(np.asarray(x)))


def haar_decompose(x: Any, level: int | None = None) -> list[np.ndarray]:
    """Multi-level Haar decomposition along the time axis (PyWavelets ``wavedec``).

    Args:
        x: ``(..., N, D)``.
        level: number of levels; default the maximum useful level for ``N``.

    Returns:
        ``[cA_level, cD_level, ..., cD_1]`` (approximation, then details from coarse to fine),
        each of shape ``(..., N / 2**j, D)``.
    """
    import pywt

    if _is_torch(x):
        x = x.detach().cpu().numpy()
    xa = np.asarray(x)
    n = _check_x(xa)
    if level is None:
        level = pywt.dwt_max_level(n, "haar")
    return pywt.wavedec(xa, "haar", level=level, axis=-2)


def haar_reconstruct(coeffs: list[np.ndarray]) -> np.ndarray:
    """Inverse of :func:`haar_decompose`."""
    import pywt

    return pywt.waverec(coeffs, "haar", axis=-2)


def haar_components(x: Any, level: int | None = None) -> list[np.ndarray]:
    """Haar components in signal space, each ``(..., N, D)``; they sum to ``x``.

    Index 0 is the coarse approximation; the others are the detail bands from coarse to fine.
    This is what the viewer plots as "Haar components".
    """
    import pywt

    coeffs = haar_decompose(x, level)
    out = []
    for j in range(len(coeffs)):
        only = [c if i == j else np.zeros_like(c) for i, c in enumerate(coeffs)]
        out.append(pywt.waverec(only, "haar", axis=-2))
    return out
