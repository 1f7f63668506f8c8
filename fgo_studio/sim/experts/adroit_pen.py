"""Scripted expert for Adroit Pen: tilt the wrist so the pen's axis turns toward the goal's.

Pen starts lying in the palm; the goal is a random orientation (Euler x, y in [−1, 1] rad,
gymnasium-robotics' ``reset_model``), and success needs the pen within 7.5 cm of the goal
position with its axis within about 18° of the goal's (cosine > 0.95). The fingers keep the pen
cradled in their initial posture; the two wrist joints turn the palm about their axes in
proportion to the projection of the axis error ``pen × goal`` on each joint's axis (a
proportional controller on the rotation the pen needs). In-hand finger gaiting, which the large
goal rotations need, is not scripted: docs/tasks.md gives this expert's measured success.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.adroit_base import AdroitExpert

WRIST = ("WRJ1", "WRJ0")


class AdroitPenExpert(AdroitExpert):
    """Wrist-tilt reorientation (one phase, ``tilt``)."""

    task = "adroit_pen"

    def __init__(self, gain: float = 0.6, rate: float = 0.05, **kw) -> None:
        super().__init__(**kw)
        self.gain = float(gain)
        self.rate = float(rate)

    def plan(self) -> list[str]:
        return ["tilt"]

    @staticmethod
    def axes(env) -> tuple[np.ndarray, np.ndarray]:
        """Unit axes ``(3,)`` of the pen and of the goal, world frame."""
        r, d = env.raw, env.raw.data
        pen = d.site_xpos[r.obj_t_site_id] - d.site_xpos[r.obj_b_site_id]
        goal = d.site_xpos[r.tar_t_site_id] - d.site_xpos[r.tar_b_site_id]
        return pen / np.linalg.norm(pen), goal / np.linalg.norm(goal)

    def phase(self, name: str, env, k: int) -> bool:
        d, m = env.raw.data, env.raw.model
        pen, goal = self.axes(env)
        err = np.cross(pen, goal)  # rotation (axis · sin angle) that takes the pen onto the goal
        for j in WRIST:
            axis = np.array(d.xaxis[int(m.joint(j).id)])
            i = self._joint_of[j]
            self.q_cmd[i] += float(np.clip(self.gain * axis @ err, -self.rate, self.rate))
        return False
