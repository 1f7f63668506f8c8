"""Scripted expert for PickPlaceCan."""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos


class CanExpert(ScriptedExpert):
    """PickPlaceCan: grasp the can in bin 1, carry it over its compartment of bin 2, drop it."""

    task = "can"

    def reset(self, env, rng=None) -> None:
        raw = env.raw
        self.body = raw.objects[raw.object_to_id["can"]].root_body
        self.target = np.array(raw.target_bin_placements[raw.object_to_id["can"]], dtype=np.float64)
        super().reset(env, rng)

    def phases(self) -> list[Phase]:
        can = lambda env: body_pos(env, self.body)  # noqa: E731
        R = lambda: self.R0  # noqa: E731 - a cylinder: no yaw alignment needed

        def above(s, env):
            return can(env) + [0, 0, 0.10], R()

        def at(s, env):
            return s.remember("grasp", lambda: can(env) + [0, 0, 0.005]), R()

        def lift(s, env):
            g = s.remember("grasp", lambda: can(env))
            return np.array([g[0], g[1], 1.08]), R()

        def over(s, env):
            return np.array([self.target[0], self.target[1], 1.08]), R()

        def lower(s, env):
            return np.array([self.target[0], self.target[1], 0.95]), R()

        def retreat(s, env):
            return np.array([self.target[0], self.target[1], 1.10]), R()

        return [
            Phase("approach", above, -1.0, tol=0.015),
            Phase("descend", at, -1.0, tol=0.008),
            Phase("grasp", at, 1.0, tol=0.02, wait=6),
            Phase("lift", lift, 1.0, tol=0.02),
            Phase("carry", over, 1.0, tol=0.03),  # a held can sags ~2 cm below the OSC target
            Phase("lower", lower, 1.0, tol=0.03),
            Phase("release", lower, -1.0, tol=0.05, wait=6),
            Phase("retreat", retreat, -1.0, tol=0.03),
            Phase("hold", retreat, -1.0, tol=1.0, wait=1000, max_steps=1000),
        ]
