"""Scripted expert for Stack Three: Stack's pick-and-place, twice (A onto B, then C onto A)."""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, yaw_of

CLEARANCE = 0.012
"""Gap [m] between the held cube's bottom and the support's top when the fingers open."""
CARRY_ABOVE = 0.14
"""Height [m] of the eef above the support's centre while carrying over it."""


NEIGHBOUR_RADIUS = 0.12
"""Cubes nearer than this [m] to the one being grasped are kept off the fingers' closing axis."""


def clear_grasp_yaw(cube_yaw: float, cube_xy: np.ndarray, others_xy: list[np.ndarray]) -> float:
    """Closing-axis heading [rad] for a top-down grasp of a cube with yaw ``cube_yaw`` at
    ``cube_xy`` ``(2,)`` [m]: of the cube's two face normals, the one farther (in angle) from
    every neighbour within :data:`NEIGHBOUR_RADIUS` (``others_xy``, each ``(2,)`` [m]).

    With the fingers open 8 cm across a 4 cm cube, a neighbour on the closing axis 5-7 cm away
    is under a finger (seed 3: the finger sat on cube B and the descent stalled)."""
    best, best_cost = cube_yaw, np.inf
    for yaw in (cube_yaw, cube_yaw + np.pi / 2):
        u = np.array([np.cos(yaw), np.sin(yaw)])
        cost = 0.0
        for o in others_xy:
            d = np.asarray(o, np.float64) - np.asarray(cube_xy, np.float64)
            n = float(np.linalg.norm(d))
            if 1e-9 < n < NEIGHBOUR_RADIUS:
                cost = max(cost, abs(float(d @ u)) / n)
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
                others = [body_pos(env, self.bodies[c])[:2] for c in "ABC" if c != obj]
                yaw = clear_grasp_yaw(yaw_of(body_R(env, body)), body_pos(env, body)[:2], others)
                return self.top_down_R(yaw, period=np.pi)

            return self.remember(f"R{tag}", turn)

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
            Phase(f"approach {obj}", above, -1.0, tol=0.015),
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
