"""Scripted expert for NutAssemblySquare.

The nut is pinched by its handle, turned square to the peg with the handle toward the robot or
to one side, carried over the peg and lowered closed loop on its measured position, then let go.
What each choice fixed (seeds 0-9, clean) is noted where it is made.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, wrap_angle, yaw_of

Grip = Literal["along", "across", "auto"]
GRIPS = ("along", "across", "auto")

LOWER_NUT_Z = 0.975
"""Nut height [m] at which the expert lets go with the ``along`` grip (the peg's top is at
0.95 m; one finger sits inside the nut's hole, so the nut cannot go over the peg held)."""
LOWER_NUT_Z_ACROSS = 0.94
"""Nut height [m] at which the expert lets go with the ``across`` grip: both fingers are outside
the ring, so the nut is already 1 cm down the peg when it is released."""
CARRY_NUT_Z = 1.06
"""Nut height [m] while carrying over to the peg."""
MAX_FIX = 0.05
"""Largest integral correction [m] of the carry: the OSC misses its target by up to ~3 cm at
the peg (most of it along x, the arm near full reach)."""
FIX_WINDOW = 0.03
"""The carry's integral runs only while the nut is within this distance [m] of its target: wound
up during the transfer it overshot the peg by 4 cm and straightened the elbow onto its stop."""
GRIP_OUTSET = 0.006
"""With the ``across`` grip, the fingers close this far [m] out along the handle from its centre,
clear of the ring's outer wall."""


HANDLE_HEADINGS = (np.pi, np.pi / 2, -np.pi / 2)
"""World yaw [rad] of the nut's handle (its x axis) allowed when placing. Pointing away from the
robot (+x) would put the gripper 5.4 cm beyond the peg, at the edge of the Panda's reach: the
elbow straightens, the hand tilts and sags, and the nut never settles over the peg."""
WRIST_LIMIT = 2.5
"""|q7| [rad] a turn may not end beyond (the Panda's joint 7 stops at ±2.90 rad)."""
WRIST_GAIN = 1.4
"""Joint 7 moves about this many radians the other way per radian of eef turn about world z
(measured: ±30° turns moved q7 by ∓0.70 and ±0.73 rad)."""


def pick_turn(turns: list[float], q7: float) -> float:
    """The smallest of ``turns`` (eef turns about world z [rad]) after which the wrist stays
    inside :data:`WRIST_LIMIT`, or the one that ends nearest the middle of the joint's range."""
    end = lambda t: abs(q7 - WRIST_GAIN * t)  # noqa: E731
    ok = [t for t in turns if end(t) < WRIST_LIMIT]
    return min(ok, key=abs) if ok else min(turns, key=end)


def place_turn(nut_yaw: float, q7: float) -> float:
    """Eef turn about world z [rad] that squares the nut to the peg with its handle along one of
    :data:`HANDLE_HEADINGS`, chosen by :func:`pick_turn`."""
    return pick_turn([wrap_angle(h - nut_yaw, 2 * np.pi) for h in HANDLE_HEADINGS], q7)


def grasp_turn(nut_yaw: float, eef_yaw: float, q7: float, across: bool = False) -> float:
    """Eef turn about world z [rad] that lines the grip site's x axis (the fingers' closing
    axis) up with the nut's x axis, or its y axis if ``across``, in either sense; chosen by
    :func:`pick_turn`."""
    d = wrap_angle(nut_yaw + (np.pi / 2 if across else 0.0) - eef_yaw, np.pi)
    return pick_turn([d, d + (np.pi if d < 0 else -np.pi)], q7)


class SquareExpert(ScriptedExpert):
    """NutAssemblySquare: grasp the nut's handle, turn the nut square to the peg, lower it over
    the peg (closed loop on the nut's measured position), release.

    Args:
        grip: ``"along"`` closes the fingers along the handle (one finger inside the nut's hole,
            the other at the handle's end), ``"across"`` closes them across the handle, and
            ``"auto"`` (default) takes whichever needs the smaller wrist turn to grasp: turns
            beyond about 60° drove joint 7 onto its stop or swung the arm through its null
            space, and the fingers then landed on the nut.
        **kwargs: :class:`ScriptedExpert` speed limits.
    """

    task = "square"

    def __init__(self, grip: Grip = "auto", **kwargs) -> None:
        if grip not in GRIPS:
            raise ConfigError(f"grip must be one of {list(GRIPS)}, got {grip!r}")
        super().__init__(**kwargs)
        self.grip = grip
        self.across = grip == "across"

    def reset(self, env, rng=None) -> None:
        raw = env.raw
        nut = raw.nuts[raw.nut_to_id["square"]]
        self.body = nut.root_body
        sim = raw.sim
        self.handle_site = sim.model.site_name2id(nut.important_sites["handle"])
        self.peg = np.array(sim.data.body_xpos[raw.peg1_body_id])
        self.across = self.grip == "across"
        super().reset(env, rng)

    @property
    def release_z(self) -> float:
        """Nut height [m] at which the grip opens (depends on the grip in use)."""
        return LOWER_NUT_Z_ACROSS if self.across else LOWER_NUT_Z

    def phases(self) -> list[Phase]:
        def handle(env):
            return np.array(env.raw.sim.data.site_xpos[self.handle_site])

        def grasp_R(env):
            def turn():
                args = yaw_of(body_R(env, self.body)), yaw_of(self.R0), float(env.joint_positions()[6])
                if self.grip == "auto":
                    self.across = abs(grasp_turn(*args, across=True)) < abs(grasp_turn(*args, across=False))
                dyaw = grasp_turn(*args, across=self.across)
                return Rotation.from_euler("z", dyaw).as_matrix() @ self.R0

            return self.remember("R", turn)

        def place_R(env):
            def turn():
                dyaw = place_turn(yaw_of(body_R(env, self.body)), float(env.joint_positions()[6]))
                return Rotation.from_euler("z", dyaw).as_matrix() @ env.eef_pose()[1]

            return self.remember("place_R", turn)

        def square_to_grasp(s, env):
            # the approach turns the wrist up to 90°; descending before the arm has settled
            # swung the fingers onto the nut
            err = Rotation.from_matrix(env.eef_pose()[1] @ grasp_R(env).T).magnitude()
            return bool(err < np.radians(3.0))

        def above(s, env):
            return handle(env) + [0, 0, 0.08], grasp_R(env)

        def at(s, env):
            def point():
                # 3 mm below the handle's centre: the pads then cover the nut's full height
                # (6 mm above, they held its top 9 mm and the nut rolled ~5° in the grip)
                out = GRIP_OUTSET if self.across else 0.0
                return handle(env) + body_R(env, self.body) @ [out, 0, 0] + [0, 0, -0.003]

            return s.remember("grasp", point), grasp_R(env)

        def lift(s, env):
            g = s.remember("grasp", lambda: handle(env))
            return np.array([g[0], g[1], CARRY_NUT_Z + 0.02]), grasp_R(env)

        def turn(s, env):
            return s.remember("turn_pos", lambda: env.eef_pose()[0]), place_R(env)

        def nut_over_peg(s, env):
            err = body_pos(env, self.body)[:2] - self.peg[:2]
            yaw = wrap_angle(yaw_of(body_R(env, self.body)), np.pi / 2)
            tilt = np.degrees(np.arccos(np.clip(body_R(env, self.body)[2, 2], -1.0, 1.0)))
            return bool(np.linalg.norm(err) < 0.004 and abs(yaw) < np.radians(4) and tilt < 8.0)

        def carry(s, env, z: float, vertical: bool):
            R = place_R(env)
            desired = [self.peg[0], self.peg[1], z]
            return s.carry_goal(env, self.body, desired, R, max_fix=MAX_FIX, window=FIX_WINDOW, vertical=vertical), R

        def over(s, env):
            return carry(s, env, CARRY_NUT_Z, vertical=False)

        def lower(s, env):
            return carry(s, env, self.release_z, vertical=True)

        def nut_low(s, env):
            return nut_over_peg(s, env) and body_pos(env, self.body)[2] < self.release_z + 0.005

        def release(s, env):
            # hold the command, not the measured eef: the OSC's 1-2 cm steady-state error would
            # otherwise move the hand (and push the nut) while the fingers open
            return s.remember("release", lambda: s.cmd_pos.copy()), place_R(env)

        def retreat(s, env):
            return s.remember("release", lambda: s.cmd_pos.copy()) + [0, 0, 0.12], place_R(env)

        return [
            Phase("approach", above, -1.0, tol=0.008, wait=3, done=square_to_grasp),
            Phase("descend", at, -1.0, tol=0.005, speed=0.1),
            Phase("grasp", at, 1.0, tol=0.02, wait=6),
            Phase("lift", lift, 1.0, tol=0.02),
            Phase("turn", turn, 1.0, tol=0.02, wait=3),
            Phase("over", over, 1.0, tol=0.03, wait=2, max_steps=200, done=nut_over_peg, speed=0.12),
            Phase("lower", lower, 1.0, tol=1.0, wait=2, max_steps=120, done=nut_low, speed=0.05),
            Phase("release", release, -1.0, tol=0.05, wait=6),
            Phase("retreat", retreat, -1.0, tol=0.02),
            Phase("hold", retreat, -1.0, tol=1.0, wait=1000, max_steps=1000),
        ]
