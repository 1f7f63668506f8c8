"""Scripted expert for Stack."""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, yaw_of


class StackExpert(ScriptedExpert):
    """Stack: grasp cube A, carry it above cube B, lower it onto B, release, retreat."""

    task = "stack"

    def reset(self, env, rng=None) -> None:
        self.bodyA = env.raw.cubeA.root_body
        self.bodyB = env.raw.cubeB.root_body
        super().reset(env, rng)

    def phases(self) -> list[Phase]:
        A = lambda env: body_pos(env, self.bodyA)  # noqa: E731
        B = lambda env: body_pos(env, self.bodyB)  # noqa: E731

        def grasp_R(env):
            return self.remember("R", lambda: self.top_down_R(yaw_of(body_R(env, self.bodyA))))

        def placeR(env):
            return self.remember("R", lambda: grasp_R(env))

        def above_A(s, env):
            return A(env) + [0, 0, 0.08], grasp_R(env)

        def at_A(s, env):
            return s.remember("grasp", lambda: A(env) + [0, 0, -0.003]), grasp_R(env)

        def lift(s, env):
            return s.remember("grasp", lambda: A(env)) + [0, 0, 0.12], grasp_R(env)

        def over_B(s, env):
            b = B(env)
            return np.array([b[0], b[1], b[2] + 0.14]), placeR(env)

        def on_B(s, env):
            b = s.remember("B", lambda: B(env))
            # cube B half-size 0.025, cube A half-size 0.02, a few mm of clearance
            return np.array([b[0], b[1], b[2] + 0.025 + 0.02 + 0.012]), placeR(env)

        def retreat(s, env):
            b = s.remember("B", lambda: B(env))
            return np.array([b[0], b[1], b[2] + 0.15]), placeR(env)

        return [
            Phase("approach", above_A, -1.0, tol=0.015),
            Phase("descend", at_A, -1.0, tol=0.008),
            Phase("grasp", at_A, 1.0, tol=0.02, wait=6),
            Phase("lift", lift, 1.0, tol=0.02),
            Phase("carry", over_B, 1.0, tol=0.015),
            Phase("lower", on_B, 1.0, tol=0.008),
            Phase("release", on_B, -1.0, tol=0.03, wait=6),
            Phase("retreat", retreat, -1.0, tol=0.02),
            Phase("hold", retreat, -1.0, tol=1.0, wait=1000, max_steps=1000),
        ]
