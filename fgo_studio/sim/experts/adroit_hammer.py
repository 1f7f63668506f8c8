"""Scripted expert for Adroit Hammer: grasp the hammer's handle, lift it, drive the nail.

The Hammer arm only pitches and yaws (``ARRx``, ``ARRy``), so the palm moves on a sphere about
the shoulder; the wrist (``WRJ0``, ``WRJ1``) adds two more rotations. The expert brings the palm
over the handle (``S_grasp`` site to the hammer body), closes the hand, lifts, swings the head
(the ``tool`` site) to the nail (``S_target``) and pushes through it toward the goal
(``nail_goal``). docs/tasks.md gives its measured success.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.adroit_base import AdroitExpert
from fgo_studio.sim.experts.adroit_door import GRIP, OPEN

ARM = ("ARRx", "ARRy", "WRJ0")


class AdroitHammerExpert(AdroitExpert):
    """Hammering in five phases (``reach``, ``grip``, ``lift``, ``aim``, ``strike``)."""

    task = "adroit_hammer"

    def __init__(self, grasp_offset=(0.0, 0.0, 0.035), lift: float = 0.12, **kw) -> None:
        super().__init__(**kw)
        self.grasp_offset = np.asarray(grasp_offset, np.float64)
        self.lift = float(lift)

    def plan(self) -> list[str]:
        return ["reach", "grip", "lift", "aim", "strike", "hold"]

    def _hammer(self, env) -> np.ndarray:
        return np.array(env.raw.data.xpos[env.raw.obj_body_id])

    def phase(self, name: str, env, k: int) -> bool:
        r, d = env.raw, env.raw.data
        if name == "reach":
            self.move_joints(OPEN, 0.2)
            err = self.palm_ik(env, self._hammer(env) + self.grasp_offset, ARM)
            return err < 0.015 or k > 35
        if name == "grip":
            self.palm_ik(env, self._hammer(env) + self.grasp_offset, ARM)
            return self.move_joints(GRIP, 0.25) and k > 5
        if name == "lift":
            goal = self.memo.setdefault("lift", np.array(d.site_xpos[env.palm_site]) + [0.0, 0.0, self.lift])
            return self.palm_ik(env, goal, ARM) < 0.03 or k > 20
        tool, nail = np.array(d.site_xpos[r.tool_site_id]), np.array(d.site_xpos[r.target_obj_site_id])
        palm = np.array(d.site_xpos[env.palm_site])
        if name == "aim":  # the head above the nail: move the palm by the head's error
            err = self.palm_ik(env, palm + (nail + [0.0, -0.05, 0.0] - tool), ARM)
            return err < 0.02 or k > 25
        if name == "strike":  # push the head through the nail toward its goal
            goal = np.array(d.site_xpos[r.goal_site_id])
            self.palm_ik(env, palm + (goal + [0.0, 0.04, 0.0] - tool), ARM)
            return bool(np.linalg.norm(nail - goal) < 0.01) or k > 30
        return False
