"""Scripted expert for Adroit Door: grasp the lever, roll the forearm to free the latch, pull, let go.

Scene facts (gymnasium-robotics 1.4.2): the lever is a capsule along x (radius 2 cm, 20 cm long)
15 cm in front of the door, its pivot (the ``latch`` joint, y axis) at its −x end and the
``S_handle`` site near its free end; the latch frees the door once it has turned by about
1.2 rad (frictionloss 5 N·m). The door (about 6 kg with the lever) swings about a vertical hinge
at its +x edge toward the hand (``door_hinge``, frictionloss 2 N·m, damping 1 N·m·s); success is
the hinge past 1.35 rad. The arm slides along y (``ARTz``), pitches (``ARRx``), yaws about the
vertical (``ARRy``, ±0.75 rad) and rolls about y (``ARRz``, −1 … 2 rad); the hand starts palm
down with the fingers pointing +y.

Phases (joint targets, as :class:`~fgo_studio.sim.experts.adroit_base.AdroitExpert`):

- ``over``, ``drop``: fingers straight, thumb opposed; the palm site goes above and behind the
  lever (``over``), then down so the palm lies on it and the fingers reach over it (``drop``).
- ``close``: the fingers wrap the lever, the thumb closes under it.
- ``turn``: the forearm roll ``ARRz`` turns the grasped lever about its pivot (the latch and the
  roll axes are both along y), ``turn_rate`` per step up to ``turn_to``; the palm's IK target is
  the grasp point turned about the latch axis by the roll's lead over the measured lever angle.
  Over when the latch is past ``latch_free`` or the door has started to move (``hinge_free``).
- ``pull``: closed loop on the measured state: each step the palm's target is its own position
  turned ``lead`` further about the hinge axis (the door's arc), with a stiffer arm
  (``pull_overdrive``). Over when the hinge passes ``release_at``.
- ``away``: the fingers open at once and the palm backs off by ``away`` [m] while the door swings
  on to past 1.35 rad. Holding on is not possible: past about 1.25 rad the yaw joint is at its
  limit and the door's free edge runs into the forearm, which reaches round it.

Success over 20 episodes is in docs/tasks.md (the defaults are the best of the sweeps there).
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.adroit_base import AdroitExpert

ARM = ("ARTz", "ARRx", "ARRy")
"""The arm joints the palm's IK moves (the roll ``ARRz`` is set directly)."""
FINGERS = ("FF", "MF", "RF", "LF")
PRE = {**{f"{f}J{i}": 0.0 for f in FINGERS for i in (2, 1, 0)}, "THJ4": -0.5, "THJ3": 1.0, "THJ1": 0.0, "THJ0": 0.0}
"""Finger targets [rad] before the grasp: fingers straight, thumb swung under the palm."""
WRAP = {**{f"{f}J{i}": v for f in FINGERS for i, v in ((2, 0.9), (1, 1.2), (0, 1.0))},
        "THJ4": 0.3, "THJ3": 1.3, "THJ1": -0.3, "THJ0": -1.0}
"""Finger targets [rad] of the grasp round the lever."""
OPEN = {**{f"{f}J{i}": 0.0 for f in FINGERS for i in (2, 1, 0)}, "THJ4": 0.0, "THJ3": 0.0, "THJ1": 0.0, "THJ0": 0.0}
GRIP = {**{f"{f}J{i}": v for f in FINGERS for i, v in ((2, 1.3), (1, 1.2), (0, 1.0))}, "THJ4": 0.6, "THJ3": 1.1, "THJ1": 0.4, "THJ0": -0.6}
"""Finger targets [rad] of a closed power grasp (used by the Hammer expert)."""


def turn_about(point: np.ndarray, data, joint: int, angle: float) -> np.ndarray:
    """``point`` (3,) [m] turned by ``angle`` [rad] about the world axis of ``joint`` (its id)."""
    from scipy.spatial.transform import Rotation

    anchor, axis = np.array(data.xanchor[joint]), np.array(data.xaxis[joint])
    return anchor + Rotation.from_rotvec(axis * angle).apply(np.asarray(point, np.float64) - anchor)


class AdroitDoorExpert(AdroitExpert):
    """Door opening in phases ``over``, ``drop``, ``close``, ``turn``, ``pull``, ``away``."""

    task = "adroit_door"

    def __init__(self, over=(0.0, -0.065, 0.07), grasp=(0.0, -0.045, -0.02), over_tol: float = 0.05,
                 grasp_tol: float = 0.02, close_steps: int = 4, turn_rate: float = 0.2, turn_to: float = 1.9,
                 latch_free: float = 1.25, hinge_free: float = 0.08, lead: float = 0.45, release_at: float = 0.75,
                 away=(-0.05, -0.2, -0.05), pull_overdrive: float = 1.5, pull_damping: float = 0.1,
                 carrot_step: float = 0.05, max_step: float = 0.1, overdrive: float = 1.0, **kw) -> None:
        """Offsets [m] are from the ``S_handle`` site at the start of the phase; angles [rad]; rates
        per step (20 ms). ``pull_overdrive`` / ``pull_damping`` replace ``overdrive`` / ``arm_damping``
        in the pull."""
        super().__init__(carrot_step=carrot_step, max_step=max_step, overdrive=overdrive, **kw)
        self.offsets = {"over": np.asarray(over, np.float64), "drop": np.asarray(grasp, np.float64)}
        self.tols = {"over": float(over_tol), "drop": float(grasp_tol)}
        self.close_steps, self.turn_rate, self.turn_to = int(close_steps), float(turn_rate), float(turn_to)
        self.latch_free, self.hinge_free, self.lead = float(latch_free), float(hinge_free), float(lead)
        self.release_at, self.away = float(release_at), np.asarray(away, np.float64)
        self.pull_overdrive, self.pull_damping = float(pull_overdrive), float(pull_damping)
        self._approach = (self.overdrive, self.arm_damping)

    def reset(self, env, rng: np.random.Generator | None = None) -> None:
        super().reset(env, rng)
        self.overdrive, self.arm_damping = self._approach
        self._arm = self.idx(*ARM)  # no velocity feedback on the light roll joint (it oscillates)
        m = env.raw.model
        self._latch, self._hinge = int(m.joint("latch").id), int(m.joint("door_hinge").id)
        self._latch_q, self._hinge_q = int(m.jnt_qposadr[self._latch]), int(m.jnt_qposadr[self._hinge])

    def plan(self) -> list[str]:
        return ["over", "drop", "close", "turn", "pull", "away"]

    def phase(self, name: str, env, k: int) -> bool:
        d = env.raw.data
        latch, hinge = float(d.qpos[self._latch_q]), float(d.qpos[self._hinge_q])
        palm = np.array(d.site_xpos[env.palm_site])
        if name in ("over", "drop"):
            self.move_joints(PRE, 0.3)
            self.ik_integral = 0.0 if name == "over" else 0.08
            goal = self.memo.setdefault(name, np.array(d.site_xpos[env.raw.handle_site_id]) + self.offsets[name])
            return self.palm_ik(env, goal, ARM) < self.tols[name] or k > (30 if name == "over" else 20)
        if name == "close":
            self.move_joints(WRAP, 0.25)
            self.palm_ik(env, self.memo["drop"], ARM)
            if k < self.close_steps:
                return False
            self.memo["roll0"], self.memo["angle"] = float(self.q_cmd[self._joint_of["ARRz"]]), latch
            return True
        if name == "turn":
            self.move_joints(WRAP, 0.25)
            angle = self.memo["angle"] = min(self.memo["angle"] + self.turn_rate, self.turn_to)
            self.set_joints({"ARRz": self.memo["roll0"] + angle})
            self.palm_ik(env, turn_about(self.memo["drop"], d, self._latch, angle - latch), ARM)
            return latch > self.latch_free or hinge > self.hinge_free or k > 40
        if name == "pull":
            if k == 0:
                self.overdrive, self.arm_damping = self.pull_overdrive, self.pull_damping
            self.move_joints(WRAP, 0.25)
            self.palm_ik(env, turn_about(palm, d, self._hinge, self.lead), ARM)
            return hinge > self.release_at
        # away: let go and clear the door's swing (its free edge sweeps toward +x, -y)
        self.set_joints(PRE)
        self.palm_ik(env, self.memo.setdefault("away", palm + self.away), ARM)
        return False
