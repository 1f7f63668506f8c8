"""Scripted expert for Adroit Hammer: wrap the handle, lift the hammer, push the nail in with the head.

Scene facts (gymnasium-robotics 1.4.2): the hammer (0.25 kg, a free body) lies along x on the
table, the handle (capsule, radius 2.5 cm) at the hand's start and the head (cylinder, radius
2 cm, axis y) 0.24 m toward −x. The nail sticks out of a vertical board toward −x at about
0.18 m height; it slides along the ``nail_dir`` axis (about (0.93, 0.36, 0), frictionloss 2.5 N);
success is its head (``S_target``) within 1 cm of ``nail_goal``, 8.5 cm in. The arm only pitches
and yaws (``ARRx``, ``ARRy``, ±0.3 rad), so the palm moves on a sphere about the shoulder; the
wrist adds flexion (``WRJ0``) and a turn about the vertical (``WRJ1``, −0.52 … 0.17 rad).

Phases (joint targets, as :class:`~fgo_studio.sim.experts.adroit_base.AdroitExpert`):

- ``over``, ``drop``: fingers straight, thumb opposed; the palm site goes above and behind the
  handle, then down onto it (the Door expert's grasp, ``grasp`` offset from the hammer's body).
- ``close``: the fingers wrap the handle; ``lift``: the palm rises ``lift`` [m].
- ``aim``: the wrist turns the hammer toward +y (``WRJ1`` to ``wrist_aim``: the palm alone cannot
  reach the nail's y on its sphere) and the palm moves by the head's error to ``back`` [m] before
  the nail along its axis (closed loop on the measured head and nail).
- ``push``: the same loop with the target ``through`` [m] past the goal along the nail's axis.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.adroit_base import AdroitExpert
from fgo_studio.sim.experts.adroit_door import PRE, WRAP

ARM = ("ARRx", "ARRy", "WRJ0")
"""The joints the palm's IK moves (``WRJ1`` is set directly)."""


class AdroitHammerExpert(AdroitExpert):
    """Hammering in phases ``over``, ``drop``, ``close``, ``lift``, ``aim``, ``push``."""

    task = "adroit_hammer"

    def __init__(self, over=(0.0, -0.045, 0.07), grasp=(0.0, -0.03, 0.0), close_steps: int = 6, lift: float = 0.15,
                 back: float = 0.05, through: float = 0.04, wrist_aim: float = -0.52, wrist_rate: float = 0.05,
                 carrot_step: float = 0.03, max_step: float = 0.06, overdrive: float = 1.0, **kw) -> None:
        """Offsets and distances [m]; ``wrist_aim`` [rad]; ``wrist_rate`` [rad per step]."""
        super().__init__(carrot_step=carrot_step, max_step=max_step, overdrive=overdrive, **kw)
        self.offsets = {"over": np.asarray(over, np.float64), "drop": np.asarray(grasp, np.float64)}
        self.close_steps, self.lift = int(close_steps), float(lift)
        self.back, self.through = float(back), float(through)
        self.wrist_aim, self.wrist_rate = float(wrist_aim), float(wrist_rate)

    def reset(self, env, rng: np.random.Generator | None = None) -> None:
        super().reset(env, rng)
        m = env.raw.model
        self._head = int(m.geom("head").id)
        self._nail_dir = int(m.joint("nail_dir").id)

    def plan(self) -> list[str]:
        return ["over", "drop", "close", "lift", "aim", "push"]

    def phase(self, name: str, env, k: int) -> bool:
        r, d = env.raw, env.raw.data
        if name in ("over", "drop"):
            self.move_joints(PRE, 0.3)
            goal = self.memo.setdefault(name, np.array(d.xpos[r.obj_body_id]) + self.offsets[name])
            return self.palm_ik(env, goal, ARM) < (0.03 if name == "over" else 0.012) or k > 25
        self.move_joints(WRAP, 0.25)
        if name == "close":
            self.palm_ik(env, self.memo["drop"], ARM)
            return k >= self.close_steps
        if name == "lift":
            goal = self.memo.setdefault("lift", self.memo["drop"] + [0.0, 0.0, self.lift])
            return self.palm_ik(env, goal, ARM) < 0.03 or k > 20
        # aim / push: move the palm by the head's error (closed loop on the measured hammer and nail)
        self.move_joints({"WRJ1": self.wrist_aim}, self.wrist_rate)
        head, palm = np.array(d.geom_xpos[self._head]), np.array(d.site_xpos[env.palm_site])
        axis = np.array(d.xaxis[self._nail_dir])
        if name == "aim":
            target = np.array(d.site_xpos[r.target_obj_site_id]) - self.back * axis
            return self.palm_ik(env, palm + target - head, ARM) < 0.015 or k > 25
        target = np.array(d.site_xpos[r.goal_site_id]) + self.through * axis
        self.palm_ik(env, palm + target - head, ARM)
        return False
