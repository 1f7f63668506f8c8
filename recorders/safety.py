"""The session's last line of defence: every commanded target passes here before the env steps.

Whatever a source asks for, the step the robot takes is limited (``max_step_pos`` metres and
``max_step_rot`` radians per control step from the previous target) and the target is clamped
into the task's workspace box. So a recorded action is always finite, inside the box, and at most
one small step from the previous one, which the fuzz test checks on every written step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError


@dataclass(frozen=True)
class SafetyLimits:
    """Per-step limits of the commanded target."""

    box_lo: tuple[float, float, float]
    """Lower corner of the workspace box, world frame [m]."""
    box_hi: tuple[float, float, float]
    """Upper corner of the workspace box, world frame [m]."""
    max_step_pos: float = 0.03
    """Largest target motion per control step [m] (0.03 m at 20 Hz = 0.6 m/s)."""
    max_step_rot: float = 0.25
    """Largest target rotation per control step [rad] (0.25 rad at 20 Hz ≈ 290 °/s)."""

    def __post_init__(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.box_lo, self.box_hi)):
            raise ConfigError(f"workspace box needs box_lo < box_hi per axis, got {self.box_lo=} {self.box_hi=}")
        if not (self.max_step_pos > 0 and self.max_step_rot > 0):
            raise ConfigError(f"step limits must be > 0, got {self.max_step_pos=} {self.max_step_rot=}")

    @classmethod
    def for_task(cls, spec, max_step_pos: float = 0.03, max_step_rot: float = 0.25) -> "SafetyLimits":
        """Limits with the task's crop box (``TaskSpec.crop_min/crop_max``) as the workspace."""
        return cls(tuple(spec.crop_min), tuple(spec.crop_max), max_step_pos, max_step_rot)

    def apply(self, prev_pos: np.ndarray, prev_R: np.ndarray, pos: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Limit the step from ``(prev_pos, prev_R)`` toward ``(pos, R)`` and clamp into the box.

        Returns ``(pos (3,), R (3, 3), limited)``; ``limited`` is True when the request was
        changed (step limited or clamped). Non-finite requests hold the previous target.
        """
        prev_pos = np.asarray(prev_pos, np.float64)
        prev_R = np.asarray(prev_R, np.float64)
        pos = np.asarray(pos, np.float64)
        R = np.asarray(R, np.float64)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(R))):
            return prev_pos.copy(), prev_R.copy(), True
        limited = False
        d = pos - prev_pos
        n = float(np.linalg.norm(d))
        if n > self.max_step_pos:
            pos = prev_pos + d * (self.max_step_pos / n)
            limited = True
        rel = Rotation.from_matrix(R @ prev_R.T).as_rotvec()
        ang = float(np.linalg.norm(rel))
        if ang > self.max_step_rot:
            R = Rotation.from_rotvec(rel * (self.max_step_rot / ang)).as_matrix() @ prev_R
            limited = True
        clamped = np.clip(pos, self.box_lo, self.box_hi)
        if np.any(clamped != pos):
            limited = True
        return clamped, R, limited

    def contains(self, pos: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``pos`` ``(3,)`` lies inside the box (up to ``tol``)."""
        p = np.asarray(pos, np.float64)
        return bool(np.all(p >= np.asarray(self.box_lo) - tol) and np.all(p <= np.asarray(self.box_hi) + tol))
