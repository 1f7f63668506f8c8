"""Scripted expert for Lift."""

from __future__ import annotations

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, yaw_of


class LiftExpert(ScriptedExpert):
    """Lift: grasp the cube from above and raise it 15 cm."""

    task = "lift"

    def phases(self) -> list[Phase]:
        def cube(env):
            return body_pos(env, self.env_cube)

        def grasp_R(env):
            return self.remember("R", lambda: self.top_down_R(yaw_of(body_R(env, self.env_cube))))

        def above(s, env):
            return cube(env) + [0, 0, 0.08], grasp_R(env)

        def at(s, env):
            return s.remember("grasp", lambda: cube(env) + [0, 0, -0.003]), grasp_R(env)

        def up(s, env):
            return s.remember("grasp", lambda: cube(env)) + [0, 0, 0.15], grasp_R(env)

        return [
            Phase("approach", above, -1.0, tol=0.015),
            Phase("descend", at, -1.0, tol=0.008),
            Phase("grasp", at, 1.0, tol=0.02, wait=6),
            Phase("lift", up, 1.0, tol=0.02),
            Phase("hold", up, 1.0, tol=1.0, wait=1000, max_steps=1000),
        ]

    def reset(self, env, rng=None) -> None:
        self.env_cube = env.raw.cube.root_body
        super().reset(env, rng)
