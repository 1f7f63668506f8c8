"""Scripted expert for Stack Three: Stack's pick-and-place, twice (A onto B, then C onto A)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, yaw_of

CLEARANCE = 0.012
"""Gap [m] between the held cube's bottom and the support's top when the fingers open."""
CARRY_ABOVE = 0.14
"""Height [m] of the eef above the support's centre while carrying over it."""


FINGER_REACH = 0.06
"""Farthest point [m] of an open finger from the grasp centre along the closing axis (the
Panda's fingers open about 8 cm, plus the finger's own thickness)."""
FINGER_HALF_WIDTH = 0.012
"""Half width [m] of a finger across the closing axis, with a few mm of margin."""


def clear_grasp_yaw(cube_yaw: float, cube_xy: np.ndarray, others: list[tuple[np.ndarray, float]]) -> float:
    """Closing-axis heading [rad] for a top-down grasp of a cube with yaw ``cube_yaw`` at
    ``cube_xy`` ``(2,)`` [m]: of the cube's two face normals, the one whose open fingers overlap
    the neighbouring cubes least. ``others`` holds ``(xy (2,) [m], half side [m])`` per neighbour,
    each taken as its bounding circle; a finger is the strip from 2 cm to :data:`FINGER_REACH`
    along the axis (either side), :data:`FINGER_HALF_WIDTH` across. Ties keep ``cube_yaw``.

    With the fingers open 8 cm across a 4 cm cube, a neighbour on the closing axis 5-7 cm away
    is under a finger (seed 3: a finger sat on cube B and the descent stalled)."""
    best, best_cost = cube_yaw, np.inf
    for yaw in (cube_yaw, cube_yaw + np.pi / 2):
        u = np.array([np.cos(yaw), np.sin(yaw)])
        cost = 0.0
        for xy, half in others:
            d = np.asarray(xy, np.float64) - np.asarray(cube_xy, np.float64)
            along, perp, r = abs(float(d @ u)), abs(float(d[0] * u[1] - d[1] * u[0])), half * np.sqrt(2)
            if along - r < FINGER_REACH:
                cost = max(cost, (r + FINGER_HALF_WIDTH) - perp)
        if cost < best_cost - 1e-9:
            best, best_cost = yaw, cost
    return float(best)


class StackThreeExpert(ScriptedExpert):
    """Stack Three: grasp cube A, put it on cube B, release; grasp cube C, put it on A, release.

    Each pick-and-place is :class:`~fgo_studio.sim.experts.stack.StackExpert`'s phase list
    (approach, descend, grasp, lift, carry, lower, release, retreat); the support's height is
    measured when the carry starts, so C goes onto wherever A came to rest.
    """

    task = "stack_three"

    def reset(self, env, rng=None) -> None:
        raw = env.raw
        self.bodies = {c: getattr(raw, f"cube{c}").root_body for c in "ABC"}
        from fgo_studio.sim.envs.stack_three import CUBE_HALF

        self.half = {c: CUBE_HALF[f"cube{c}"] for c in "ABC"}
        super().reset(env, rng)

    def _pick_place(self, obj: str, support: str) -> list[Phase]:
        """Phases that pick cube ``obj`` and release it on cube ``support`` (keys ``"A"``, ``"B"``, ``"C"``)."""
        body, under = self.bodies[obj], self.bodies[support]
        top = self.half[support] + self.half[obj] + CLEARANCE
        tag = f"{obj}{support}"

        def grasp_R(env):
            def turn():
                others = [(body_pos(env, self.bodies[c])[:2], self.half[c]) for c in "ABC" if c != obj]
                yaw = clear_grasp_yaw(yaw_of(body_R(env, body)), body_pos(env, body)[:2], others)
                return self.top_down_R(yaw, period=np.pi)

            return self.remember(f"R{tag}", turn)

        def square_to_grasp(s, env):
            # the turn (up to 90°, 1 s at max_rot_speed) outlasts the approach; descending while
            # still turning swept a finger over the cube (seed 3: it pushed C 1.6 cm)
            err = Rotation.from_matrix(grasp_R(env) @ env.eef_pose()[1].T).magnitude()
            return bool(err < np.radians(4.0))

        def above(s, env):
            return body_pos(env, body) + [0, 0, 0.08], grasp_R(env)

        def at(s, env):
            return s.remember(f"grasp{tag}", lambda: body_pos(env, body) + [0, 0, -0.003]), grasp_R(env)

        def lift(s, env):
            return s.remember(f"grasp{tag}", lambda: body_pos(env, body)) + [0, 0, 0.12], grasp_R(env)

        def over(s, env):
            b = s.remember(f"support{tag}", lambda: body_pos(env, under))
            return np.array([b[0], b[1], b[2] + CARRY_ABOVE]), grasp_R(env)

        def on(s, env):
            b = s.remember(f"support{tag}", lambda: body_pos(env, under))
            return np.array([b[0], b[1], b[2] + top]), grasp_R(env)

        def retreat(s, env):
            b = s.remember(f"support{tag}", lambda: body_pos(env, under))
            return np.array([b[0], b[1], b[2] + 0.15]), grasp_R(env)

        return [
            Phase(f"approach {obj}", above, -1.0, tol=0.015, done=square_to_grasp),
            Phase(f"descend {obj}", at, -1.0, tol=0.008),
            Phase(f"grasp {obj}", at, 1.0, tol=0.02, wait=6),
            Phase(f"lift {obj}", lift, 1.0, tol=0.02),
            Phase(f"carry {obj}", over, 1.0, tol=0.015),
            Phase(f"lower {obj}", on, 1.0, tol=0.008),
            Phase(f"release {obj}", on, -1.0, tol=0.03, wait=6),
            Phase(f"retreat {obj}", retreat, -1.0, tol=0.02),
        ]

    def phases(self) -> list[Phase]:
        last = self._pick_place("C", "A")
        hold = Phase("hold", last[-1].goal, -1.0, tol=1.0, wait=1000, max_steps=1000)
        return self._pick_place("A", "B") + last + [hold]
