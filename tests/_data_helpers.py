"""Tiny synthetic episodes shared by the data tests (not collected: no test_ prefix)."""

from __future__ import annotations

import numpy as np

ATTRS = {"task": "lift", "control_rate": 20, "action_space": "abs_pos_rot6d_gripper", "source": "synthetic",
         "noise": {"kind": "none"}}


def synthetic_episode(i: int, T: int, points: int = 8) -> dict[str, np.ndarray]:
    """Episode ``i`` of length ``T`` whose values encode (episode, step) so slices can be checked."""
    t = np.arange(T, dtype=np.float64)
    action = np.stack([np.full(T, i), t, t * 0.5], axis=1).astype(np.float32)
    state = np.stack([np.full(T, i), t, -t, t * t], axis=1)
    pc = (np.full((T, points, 3), i, np.float32) + t[:, None, None].astype(np.float32)
          + np.linspace(0, 0.1, points, dtype=np.float32)[None, :, None])
    return {"action": action, "sim_state": state, "agent_pos": action[:, :2].copy(), "point_cloud_front": pc}
