"""The paper's 10-D absolute action and robosuite's 7-D OSC delta action, and conversions.

Absolute action ``a10`` of shape ``(10,)`` (docs/interfaces.md):
    ``[0:3]``  target end-effector (``grip_site``) position in the WORLD frame, metres; the same
               frame and point as robosuite's ``robot0_eef_pos``;
    ``[3:9]``  6-D rotation: the first two columns of the target world-from-eef rotation matrix
               (the ``grip_site`` frame, as in ``robot0_eef_quat_site``), ``[r00, r10, r20, r01, r11, r21]``;
    ``[9]``    gripper, −1 open … +1 closed (robosuite's convention).

Delta action ``a7`` of shape ``(7,)``: robosuite's OSC_POSE ``input_type="delta"`` input, in
``[-1, 1]``; ``[0:3]`` scaled by 0.05 m and ``[3:6]`` (axis-angle, world frame) scaled by 0.5 rad
per control step, ``[6]`` gripper.

robosuite's OSC_POSE with ``input_type="absolute"`` and ``input_ref_frame="world"`` takes
``[pos (3), axis-angle (3), gripper (1)]`` in the world frame (see ``osc.py``: ``set_goal`` uses
``Rotation.from_rotvec``); :func:`osc_absolute_from_abs10` builds that 7-vector.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError

ACTION_DIM = 10
DELTA_DIM = 7
DELTA_POS_SCALE = 0.05
"""Metres per unit of the delta action's position part (robosuite's default output_max)."""
DELTA_ROT_SCALE = 0.5
"""Radians per unit of the delta action's rotation part (robosuite's default output_max)."""


def rot6d_from_matrix(R: np.ndarray) -> np.ndarray:
    """First two columns of rotation matrices, ``(..., 3, 3) -> (..., 6)`` as ``[c0, c1]``."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def matrix_from_rot6d(r6: np.ndarray) -> np.ndarray:
    """Gram-Schmidt of a 6-D rotation back to a proper rotation matrix, ``(..., 6) -> (..., 3, 3)``.

    Works for any non-degenerate input (the two 3-vectors need not be unit or orthogonal), so a
    policy's raw output maps to a valid rotation.
    """
    r6 = np.asarray(r6, dtype=np.float64)
    if r6.shape[-1] != 6:
        raise ConfigError(f"6-D rotation must have last dimension 6, got shape {r6.shape}")
    a, b = r6[..., 0:3], r6[..., 3:6]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(na < 1e-9):
        raise ConfigError("6-D rotation has a zero first column; expected a non-zero 3-vector")
    c0 = a / na
    b = b - np.sum(c0 * b, axis=-1, keepdims=True) * c0
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-9):
        raise ConfigError("6-D rotation has parallel columns; expected two independent 3-vectors")
    c1 = b / nb
    c2 = np.cross(c0, c1)
    return np.stack([c0, c1, c2], axis=-1)


def axis_angle_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` to axis-angle vectors ``(..., 3)`` (radians)."""
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def matrix_from_axis_angle(v: np.ndarray) -> np.ndarray:
    """Axis-angle vectors ``(..., 3)`` (radians) to rotation matrices ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=np.float64)
    return Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix().reshape(v.shape[:-1] + (3, 3))


def make_abs10(pos: np.ndarray, R: np.ndarray, gripper: float | np.ndarray) -> np.ndarray:
    """Pack world position ``(3,)``, rotation matrix ``(3, 3)`` and gripper into ``(10,)`` float64."""
    return np.concatenate([np.asarray(pos, np.float64), rot6d_from_matrix(R), np.atleast_1d(gripper).astype(np.float64)])


def split_abs10(a10: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Inverse of :func:`make_abs10`: ``(10,) -> (pos (3,), R (3, 3), gripper)``."""
    a10 = check_abs10(a10)
    return a10[0:3].copy(), matrix_from_rot6d(a10[3:9]), float(a10[9])


def check_abs10(a10: np.ndarray) -> np.ndarray:
    """Return ``a10`` as float64 ``(10,)``; raise ``ConfigError`` on a wrong shape or non-finite value."""
    a = np.asarray(a10, dtype=np.float64)
    if a.shape != (ACTION_DIM,):
        raise ConfigError(f"absolute action must have shape (10,) [pos 3, rot6d 6, gripper 1], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"absolute action must be finite, got {a}")
    return a


def osc_absolute_from_abs10(a10: np.ndarray) -> np.ndarray:
    """10-D absolute action to robosuite's absolute OSC input ``[pos, axis-angle, gripper]`` (7,)."""
    pos, R, g = split_abs10(a10)
    return np.concatenate([pos, axis_angle_from_matrix(R), [np.clip(g, -1.0, 1.0)]])


def delta7_from_abs10(a10: np.ndarray, eef_pos: np.ndarray, eef_R: np.ndarray) -> np.ndarray:
    """The delta action that moves from the current eef pose toward the absolute target.

    Args:
        a10: ``(10,)`` absolute target.
        eef_pos: ``(3,)`` current eef position, world frame [m].
        eef_R: ``(3, 3)`` current world-from-eef rotation.
    Returns:
        ``(7,)`` in robosuite's delta units, clipped to ``[-1, 1]`` (as the controller would clip).
    """
    pos, R, g = split_abs10(a10)
    dpos = (pos - np.asarray(eef_pos, np.float64)) / DELTA_POS_SCALE
    drot = axis_angle_from_matrix(R @ np.asarray(eef_R, np.float64).T) / DELTA_ROT_SCALE
    return np.clip(np.concatenate([dpos, drot, [g]]), -1.0, 1.0)


def abs10_from_delta7(a7: np.ndarray, eef_pos: np.ndarray, eef_R: np.ndarray) -> np.ndarray:
    """Absolute target reached by applying delta action ``a7`` ``(7,)`` to the current eef pose."""
    a7 = np.asarray(a7, dtype=np.float64)
    if a7.shape != (DELTA_DIM,):
        raise ConfigError(f"delta action must have shape (7,), got {a7.shape}")
    a7 = np.clip(a7, -1.0, 1.0)
    pos = np.asarray(eef_pos, np.float64) + a7[0:3] * DELTA_POS_SCALE
    R = matrix_from_axis_angle(a7[3:6] * DELTA_ROT_SCALE) @ np.asarray(eef_R, np.float64)
    return make_abs10(pos, R, a7[6])
