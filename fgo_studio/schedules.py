"""Cut-off and guidance-weight schedules (paper Eq. 7, Algorithm 1 KFC, Algorithm 2).

*Progress* is defined once, here, and used by both training and sampling:

    progress(t, t_ref) = 1 − t / t_ref          (0 at t = t_ref, 1 at t = 0)

* Sampling (Algorithm 2) uses ``t_ref = t_first``, the first (noisiest) inference timestep, so
  the first reverse step has ``f_t = f_base, ω_t = 0`` and the last has ``f_t = N, ω_t = 1``
  whatever the number of inference steps. (The reference code used ``t / 90`` here.)
* Training (KFC) uses ``t_ref = K`` (``num_train_timesteps``), as in the paper's
  ``f_max(k) = ⌊f_base + (N − f_base)(1 − k/K)^β⌉``. (The reference code used ``t / 100``.)

Rounding ``⌊·⌉`` is to nearest, halves up (not Python's banker's rounding).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fgo_studio.config import FrequencyGuidance
from fgo_studio.errors import ConfigError

if TYPE_CHECKING:
    import torch


def progress(t: float, t_ref: float) -> float:
    """``1 − t / t_ref`` clipped to [0, 1]; 1 when ``t_ref == 0`` (a single step)."""
    if t_ref <= 0:
        return 1.0
    return float(min(1.0, max(0.0, 1.0 - t / t_ref)))


def round_half_up(x: float) -> int:
    """Round to nearest, halves up (the paper's ⌊·⌉)."""
    return int(math.floor(x + 0.5))


def _shape(p: float, kind: str) -> float:
    if kind == "cosine":
        return (1.0 - math.cos(math.pi * p)) / 2.0
    return p


def cutoff_at(p: float, f_base: int, horizon: int, schedule: str = "linear") -> int:
    """``f_t`` at progress ``p``: ``⌊f_base + (N − f_base)·s(p)⌉``, s = identity or cosine ramp.

    The 'constant' schedule (constant ω) keeps the linear cut-off ramp.
    """
    kind = "cosine" if schedule == "cosine" else "linear"
    return min(horizon, max(f_base, round_half_up(f_base + (horizon - f_base) * _shape(p, kind))))


def weight_at(p: float, schedule: str = "linear", constant_weight: float = 1.0) -> float:
    """``ω_t`` at progress ``p``: ``p`` (linear), ``(1 − cos πp)/2`` (cosine), or a constant."""
    if schedule == "constant":
        return float(constant_weight)
    if schedule not in ("linear", "cosine"):
        raise ConfigError(f"schedule must be 'linear', 'cosine' or 'constant', got {schedule!r}")
    return _shape(p, schedule)


def guidance_schedule(
    timesteps: "list[int] | np.ndarray", guidance: FrequencyGuidance, horizon: int
) -> list[tuple[int, int, float]]:
    """``[(t, f_t, ω_t), ...]`` for each inference timestep, first (noisiest) to last."""
    ts = [int(t) for t in timesteps]
    if not ts:
        raise ConfigError("guidance_schedule needs at least one timestep, got []")
    t_first = ts[0]
    out = []
    for t in ts:
        p = progress(t, t_first)
        out.append((t, cutoff_at(p, guidance.f_base, horizon, guidance.schedule),
                    weight_at(p, guidance.schedule, guidance.constant_weight)))
    return out


def kfc_upper_bound(k: "torch.Tensor", num_train_timesteps: int, f_base: int, horizon: int, beta: float) -> "torch.Tensor":
    """``f_max(k) = ⌊f_base + (N − f_base)·(1 − k/K)^β⌉`` per element; ``β = 0`` gives N everywhere."""
    import torch

    p = (1.0 - k.double() / num_train_timesteps).clamp(0.0, 1.0)
    ramp = torch.ones_like(p) if beta == 0 else p.pow(beta)
    return torch.floor(f_base + (horizon - f_base) * ramp + 0.5).long().clamp(f_base, horizon)


def sample_kfc_cutoffs(
    k: "torch.Tensor",
    guidance: FrequencyGuidance,
    horizon: int,
    num_train_timesteps: int,
    generator: "torch.Generator | None" = None,
) -> "torch.Tensor":
    """Training cut-offs ``f`` of shape ``k.shape`` (int64), paper Algorithm 1 with KFC.

    With probability ``p_base``: ``f = f_base``. Otherwise ``f = ⌊U(f_base, f_max(k))⌉``.
    Random draws come from ``generator`` (on ``k``'s device), so a fixed seed fixes the cut-offs.
    """
    import torch

    f_max = kfc_upper_bound(k, num_train_timesteps, guidance.f_base, horizon, guidance.kfc_beta)
    u_base = torch.rand(k.shape, generator=generator, device=k.device, dtype=torch.float64)
    u = torch.rand(k.shape, generator=generator, device=k.device, dtype=torch.float64)
    f_uniform = torch.floor(guidance.f_base + u * (f_max - guidance.f_base).double() + 0.5).long()
    f = torch.where(u_base < guidance.p_base, torch.full_like(f_max, guidance.f_base), f_uniform)
    return f.clamp(guidance.f_base, horizon)
