"""Smoothness metrics of the paper (§4.2) and mean ± std aggregation.

Both smoothness metrics cover only the approach phase: the first ``window`` (default 32)
control steps of an episode.

- ATV (action total variation), in action units per control step::

      ATV = 1/(D (T−1)) · Σ_{t<T−1} Σ_d |a_{t+1,d} − a_{t,d}|

- JerkRMS, in rad/s³, from the robot's joint positions ``q`` sampled every ``dt`` seconds
  (default 1/20 s, the control period). Jerk is the third finite difference
  ``(q_{t+3} − 3 q_{t+2} + 3 q_{t+1} − q_t) / dt³``, and::

      JerkRMS = sqrt( 1/(T−1) · Σ_t ‖jerk_t‖² )

  where the sum runs over the ``T − 3`` available jerk samples and ``T`` is the number of joint
  samples used. The ``T − 1`` normaliser follows the paper's formula; :func:`jerk_rms` with
  ``normalise="mean"`` divides by the number of jerk samples instead.
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import numpy as np

from fgo_studio.errors import ObservationError

CONTROL_DT = 1.0 / 20.0
"""Control period of the simulation tasks in seconds (20 Hz)."""
APPROACH_STEPS = 32
"""Length of the approach phase the smoothness metrics cover, in control steps."""


def _as_2d(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ObservationError(f"{name} must have shape (T, D), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ObservationError(f"{name} holds NaN or inf values")
    return a


def atv(actions: np.ndarray, window: int | None = APPROACH_STEPS) -> float:
    """Action total variation of executed commands.

    Args:
        actions: executed action commands of shape ``(T, D)`` (action units).
        window: only the first ``window`` steps are used (``None`` = all).

    Returns:
        Mean absolute change per dimension per step, in action units per control step.
        ``nan`` when fewer than 2 steps are available.
    """
    a = _as_2d(actions, "actions")
    if window is not None:
        a = a[:window]
    T, D = a.shape
    if T < 2:
        return float("nan")
    return float(np.abs(np.diff(a, axis=0)).sum() / (D * (T - 1)))


def jerk(joint_pos: np.ndarray, dt: float = CONTROL_DT) -> np.ndarray:
    """Third finite difference of joint positions, shape ``(T−3, J)`` in rad/s³."""
    q = _as_2d(joint_pos, "joint_pos")
    if dt <= 0:
        raise ObservationError(f"dt must be > 0 seconds, got {dt=}")
    if q.shape[0] < 4:
        return np.zeros((0, q.shape[1]))
    return np.diff(q, n=3, axis=0) / dt**3


def jerk_rms(
    joint_pos: np.ndarray,
    dt: float = CONTROL_DT,
    window: int | None = APPROACH_STEPS,
    normalise: Literal["paper", "mean"] = "paper",
) -> float:
    """Root-mean-square joint jerk over the first ``window`` control steps.

    Args:
        joint_pos: joint positions of shape ``(T, J)`` in rad, one row per control step.
        dt: sampling period in seconds.
        window: only the first ``window`` samples are used (``None`` = all).
        normalise: ``"paper"`` divides ``Σ‖jerk‖²`` by ``T − 1`` (the paper's formula),
            ``"mean"`` by the number of jerk samples ``T − 3``.

    Returns:
        JerkRMS in rad/s³; ``nan`` when fewer than 4 samples are available.
    """
    q = _as_2d(joint_pos, "joint_pos")
    if window is not None:
        q = q[:window]
    T = q.shape[0]
    if T < 4:
        return float("nan")
    j = jerk(q, dt)
    denom = (T - 1) if normalise == "paper" else j.shape[0]
    return float(math.sqrt((j**2).sum() / denom))


def mean_std(values: Sequence[float]) -> dict[str, float]:
    """``{"mean", "std", "n"}`` over the finite values (population std, ddof=0)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(float(x))], dtype=np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


def format_mean_std(stat: dict[str, float], digits: int = 2, scale: float = 1.0) -> str:
    """``"12.34 ± 0.56"`` from a :func:`mean_std` dict (``scale`` multiplies both)."""
    if not stat or stat.get("n", 0) == 0:
        return "n/a"
    return f"{stat['mean'] * scale:.{digits}f} ± {stat['std'] * scale:.{digits}f}"
