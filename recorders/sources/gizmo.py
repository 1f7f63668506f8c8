"""Browser gizmo: the studio's viser transform controls set the end-effector target.

The Record tab calls :meth:`GizmoSource.set_target` from the gizmo's ``on_update`` callback
(any thread); the session reads the latest target once per control step, through its safety
filter, so a fast drag moves the robot at the step limit rather than in one jump.
"""

from __future__ import annotations

import threading

import numpy as np

from recorders.sources.base import Source, SourceCommand


def matrix_from_wxyz(q) -> np.ndarray:
    """viser's ``wxyz`` quaternion -> ``(3, 3)`` rotation (normalised)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation -> ``wxyz`` quaternion ``(4,)`` (viser's order)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    return np.array([w, x, y, z])


class GizmoSource(Source):
    name = "gizmo"

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()
        self._target: tuple[np.ndarray, np.ndarray, float] | None = None
        self._gripper = -1.0

    def set_target(self, pos, wxyz, now: float | None = None) -> None:
        """The gizmo moved: world position ``(3,)`` [m] and viser ``wxyz`` orientation."""
        import time

        pos = np.asarray(pos, np.float64)
        q = np.asarray(wxyz, np.float64)
        if pos.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q))) or np.linalg.norm(q) < 1e-6:
            return  # a broken update from the browser: keep the last target
        with self._lock:
            self._target = (pos, matrix_from_wxyz(q), time.monotonic() if now is None else now)

    def set_gripper(self, value: float) -> None:
        with self._lock:
            self._gripper = float(np.clip(value, -1.0, 1.0))

    def toggle_gripper(self) -> None:
        with self._lock:
            self._gripper = -self._gripper

    def reset(self, env, target_pos, target_R) -> None:
        with self._lock:
            self._target = None
            self._gripper = -1.0

    def poll(self, env, now, target_pos, target_R) -> SourceCommand:
        with self._lock:
            t = self._target
            g = self._gripper
        if t is None:
            return SourceCommand(None, None, g, True, self.take_events(), None)
        return SourceCommand(t[0].copy(), t[1].copy(), g, True, self.take_events(), t[2])
