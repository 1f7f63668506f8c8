"""Shared pieces of the recorder tests: pose messages, waiting, a lift env built once per module."""

from __future__ import annotations

import json
import time

import numpy as np
from scipy.spatial.transform import Rotation


def wait_until(cond, timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def quat_wxyz(R: np.ndarray) -> list[float]:
    """``(3, 3)`` -> ``[w, x, y, z]`` (numpy only: the fuzz test builds thousands)."""
    R = np.asarray(R, np.float64)
    w = np.sqrt(max(1e-12, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    if w > 0.1:
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    else:  # far from identity: scipy's robust branch
        x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [float(w), float(x), float(y), float(z)]


def pose_msg(pos, R=np.eye(3), grip: float = 1.0, trigger: float = 0.0, hand: str = "right", t: float = 0.0, **buttons) -> str:
    """A ``pose`` message (docs/pose_stream.md) for a controller at ``pos`` ``(3,)`` / ``R`` in the WebXR frame."""
    return json.dumps({"type": "pose", "t": t, "hand": hand, "pos": [float(v) for v in pos], "quat": quat_wxyz(R),
                       "trigger": trigger, "grip": grip, "buttons": {"a": False, "b": False, **buttons}})


def lift_env():
    from fgo_studio.data.sim_env import make_dataset_env
    from fgo_studio.sim.tasks import get_task

    return make_dataset_env(get_task("lift"), obs_mode="lowdim")
