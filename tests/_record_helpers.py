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
