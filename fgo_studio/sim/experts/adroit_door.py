"""Scripted expert for Adroit Door: hook the lever, press it down to free the latch, pull the door open.

Scene facts (gymnasium-robotics 1.4.2): the lever is a horizontal bar along x in front of the
door (the ``S_handle`` site near its free end), pivoting about the door's normal (the ``latch``
joint, y axis); the latch frees the door once it has turned by about 1.2 rad (its bolt then
clears the frame; frictionloss 5 N·m). The door swings about a vertical hinge toward the hand;
success is the hinge past 1.35 rad. The arm slides along y (``ARTz``), pitches (``ARRx``), yaws
(``ARRy``) and rolls (``ARRz``); the hand is palm down with the fingers pointing +y.

The expert curls the fingers into a hook (proximal joints 90°), brings the palm over the bar
with the hook behind it, drops so the hook reaches below the bar's top, presses the palm down
along the lever's arc about the latch axis until the latch is free (pulling a little already
once it has turned 0.9 rad), then moves the palm with the handle, leading it along the tangent of
the handle's arc about the hinge. In practice the thumb, hanging below the palm, ends up behind
the turned lever and does the pulling. Success over 20 episodes is 0 % (the door reaches about
0.8 of the 1.35 rad; docs/tasks.md gives the figures and what is left).
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.adroit_base import AdroitExpert

ARM = ("ARTz", "ARRx", "ARRy")
FINGERS = ("FF", "MF", "RF", "LF")
HOOK = {**{f"{f}J2": 1.5 for f in FINGERS}, **{f"{f}J{i}": 0.3 for f in FINGERS for i in (1, 0)}, "THJ4": 0.0, "THJ3": 0.0}
"""Finger targets [rad]: a hook of the four fingers, thumb out of the way."""
OPEN = {**{f"{f}J{i}": 0.0 for f in FINGERS for i in (2, 1, 0)}, "THJ4": 0.0, "THJ3": 0.0, "THJ1": 0.0, "THJ0": 0.0}
GRIP = {**{f"{f}J{i}": v for f in FINGERS for i, v in ((2, 1.3), (1, 1.2), (0, 1.0))}, "THJ4": 0.6, "THJ3": 1.1, "THJ1": 0.4, "THJ0": -0.6}
"""Finger targets [rad] of a closed power grasp (used by the Hammer expert)."""


class AdroitDoorExpert(AdroitExpert):
    """Door opening in phases ``over``, ``drop``, ``press``, ``pull``, ``hold``."""

    task = "adroit_door"

    def __init__(self, over=(0.0, 0.01, 0.08), drop=(0.0, 0.03, 0.02), press_rate: float = 0.08,
                 unlatched: float = 1.15, pull_lead: float = 0.8, fast_step: float = 0.03, slow_step: float = 0.015,
                 push_integral: float = 0.1, pull_step: float = 0.05, drop_steps: int = 6,
                 pull_from: float = 0.9, early_pull: float = 0.04, inset: float = 0.03, pull_up: float = 0.0,
                 arm_damping: float = 0.05, pull_track: float = 0.3, **kw) -> None:
        """Offsets [m] are from a point on the bar (``inset`` from the handle site toward the pivot);
        rates are per step; the defaults are the best of the sweeps in docs/tasks.md."""
        super().__init__(arm_damping=arm_damping, **kw)
        self.offsets = {k: np.asarray(v, np.float64) for k, v in (("over", over), ("drop", drop))}
        self.press_rate, self.unlatched, self.pull_lead = float(press_rate), float(unlatched), float(pull_lead)
        self.fast_step, self.slow_step, self.push_integral = float(fast_step), float(slow_step), float(push_integral)
        self.pull_step, self.drop_steps = float(pull_step), int(drop_steps)
        self.pull_from, self.early_pull = float(pull_from), float(early_pull)
        self.inset, self.pull_up, self.pull_track = float(inset), float(pull_up), float(pull_track)

    def plan(self) -> list[str]:
        return ["over", "drop", "press", "pull", "hold"]

    def _bar(self, env) -> np.ndarray:
        """A point on the bar [m]: the handle site moved ``inset`` toward the pivot."""
        return np.array(env.raw.data.site_xpos[env.raw.handle_site_id]) + [-self.inset, 0.0, 0.0]

    def _turn(self, point: np.ndarray, joint: str, env, angle: float) -> np.ndarray:
        """``point`` (3,) turned by ``angle`` [rad] about the axis of ``joint`` (world frame)."""
        from scipy.spatial.transform import Rotation

        d, j = env.raw.data, int(env.raw.model.joint(joint).id)
        anchor, axis = np.array(d.xanchor[j]), np.array(d.xaxis[j])
        return anchor + Rotation.from_rotvec(axis * angle).apply(np.asarray(point) - anchor)

    def phase(self, name: str, env, k: int) -> bool:
        d = env.raw.data
        if name in ("over", "drop"):
            self.move_joints(HOOK, 0.25)
            self.carrot_step = self.fast_step if name != "drop" else self.slow_step
            self.ik_integral = 0.0
            goal = self.memo.setdefault(name, self._bar(env) + self.offsets[name])
            err = self.palm_ik(env, goal, ARM)
            return err < (0.03 if name == "over" else 0.015) or k > (30 if name == "over" else self.drop_steps)
        if name == "press":
            self.ik_integral = self.push_integral
            self.carrot_step = self.fast_step
            goal = self.memo.get("press_goal", self.memo["drop"])
            self.memo["press_goal"] = self._turn(goal, "latch", env, self.press_rate)
            if float(d.qpos[-1]) > self.pull_from:  # the bolt is nearly clear: start pulling already
                self.memo["press_goal"] = self._turn(self.memo["press_goal"], "door_hinge", env, self.early_pull)
            self.palm_ik(env, self.memo["press_goal"], ARM)
            return float(d.qpos[-1]) > self.unlatched or k > 30  # qpos[-1]: the latch joint
        if name == "pull":
            self.carrot_step = self.pull_step
            if self.pull_track > 0:  # follow the handle, leading it along its arc's tangent by pull_track [m]
                handle = np.array(d.site_xpos[env.raw.handle_site_id])
                off = self.memo.setdefault("pull_off", np.array(d.site_xpos[env.palm_site]) - handle)
                ahead = self._turn(handle, "door_hinge", env, 0.05) - handle
                goal = handle + off + self.pull_track * ahead / np.linalg.norm(ahead) + [0.0, 0.0, self.pull_up]
            else:
                goal = self._turn(np.array(d.site_xpos[env.palm_site]), "door_hinge", env, self.pull_lead) + [0.0, 0.0, self.pull_up]
            self.palm_ik(env, goal, ARM)
            return float(d.qpos[env.raw.door_hinge_addrs]) > 1.45 or k > 80
        return False  # hold
