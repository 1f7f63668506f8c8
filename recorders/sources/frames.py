"""Axis conventions: map a stream's frame (WebXR: X right, Y up, −Z forward) to the robot's.

An axis spec names, for each robot axis x, y, z, the signed stream axis it comes from:
``"-z,-x,y"`` (the default) reads "robot x = −stream z (forward), robot y = −stream x (left),
robot z = stream y (up)", i.e. the operator stands behind the robot facing the same way.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.errors import ConfigError

WEBXR_TO_ROBOT = "-z,-x,y"


def axis_matrix(spec: str) -> np.ndarray:
    """``(3, 3)`` proper rotation ``A`` with ``p_robot = A @ p_stream``; ``ConfigError`` on a bad spec."""
    parts = [p.strip().lower() for p in spec.split(",")]
    if len(parts) != 3:
        raise ConfigError(f"axis spec must name 3 signed axes like '-z,-x,y', got {spec!r}")
    A = np.zeros((3, 3))
    for row, p in enumerate(parts):
        sign = -1.0 if p.startswith("-") else 1.0
        name = p.lstrip("+-")
        if name not in ("x", "y", "z"):
            raise ConfigError(f"axis spec entries must be x, y or z with an optional sign, got {p!r} in {spec!r}")
        A[row, "xyz".index(name)] = sign
    if not np.allclose(A @ A.T, np.eye(3)) or np.linalg.det(A) < 0:
        raise ConfigError(f"axis spec {spec!r} must use each axis once and keep a right-handed frame (det +1)")
    return A


def to_robot(A: np.ndarray, pos: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pose in the stream frame to the robot frame: ``(A p, A R Aᵀ)``."""
    return A @ pos, A @ R @ A.T
