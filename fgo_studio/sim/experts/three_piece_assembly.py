"""Scripted expert for Three Piece Assembly: piece 1 into the base's hole, piece 2 over its ridge.

Each piece is pinched top-down (piece 1 by its ridge, piece 2 by its knob), carried over its
target and lowered closed loop on its measured position (as Square's nut), then let go. The fits
are tight: piece 1's 0.102 m plate in the base's 0.114 m hole (6 mm a side) and piece 2's legs,
0.04 m apart, round piece 1's 0.034 m ridge (3 mm a side), so piece 2 is also turned to piece 1's
measured yaw before it is lowered.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.sim.experts.base import Phase, ScriptedExpert, body_pos, body_R, wrap_angle, yaw_of

GRASP_ABOVE = {"piece_1": 0.033, "piece_2": 0.06}
"""Grasp point [m] above each piece's centre: 1.8 cm below the ridge's top (piece 1, the plate's
top is 1.7 cm below the centre), the knob's centre (piece 2, 2 cm above the plate)."""
CARRY_CLEAR = {"piece_1": 0.06, "piece_2": 0.08}
"""Height [m] of a carried piece above its resting height (piece 2's legs then clear piece 1's
ridge, which stands 6.3 cm above their resting height, by 1.7 cm)."""
MAX_FIX = 0.04
"""Largest integral correction [m] of a carry (the OSC's steady-state error)."""
FIX_WINDOW = 0.03
"""The carry's integral runs only within this distance [m] of the target (no wind-up in transit)."""
ALIGN_XY = {"piece_1": 0.003, "piece_2": 0.0015}
"""Error [m] across the support's x axis (3 × this along it) of the carried piece that ends the
carry; 1.5 × this (and 1.5 × ALIGN_YAW) lets the lowering step down."""
ALIGN_YAW = {"piece_1": np.radians(4.0), "piece_2": np.radians(2.0)}
"""Yaw error [rad] of the carried piece that ends the carry (symmetry π/2 for piece 1, π for 2)."""
GAIN = 0.06
"""Integral gain of a carry (per step, of the held piece's measured position error)."""
LOWER_BELOW = 0.005
"""The lowering's target height goes down to this far [m] below a piece's resting height."""
Z_WINDOW = 0.01
"""The height integral runs only while the piece is within this [m] of its target height."""
LOWER_SPEED = {"piece_1": 0.06, "piece_2": 0.03}
"""Speed [m/s] at which the lowering steps a piece's target height down while it is aligned
(piece 2's tighter fit goes slower; both keep a noisy episode inside the 500 steps)."""
YAW_PERIOD = {"piece_1": np.pi / 2, "piece_2": np.pi}
YAW_GAIN = 0.05
"""Fraction of the carried piece's measured yaw error added to the hand's turn per step."""


class ThreePieceAssemblyExpert(ScriptedExpert):
    """Three Piece Assembly: grasp piece 1's ridge, lower its plate into the base's hole,
    release; grasp piece 2's knob, turn it to piece 1's yaw, lower its legs round the ridge,
    release.

    Targets: piece 1's centre over the base's centre at ``table + h1`` (resting on the table
    inside the ring, ``h1`` its half height); piece 2's centre over piece 1's measured centre at
    ``ring top + h2`` (its legs rest on the base's ring and piece 1's plate).
    """

    task = "three_piece_assembly"

    def reset(self, env, rng=None) -> None:
        from fgo_studio.sim.envs.three_piece_assembly import PIECES, half_extent

        raw = env.raw
        self.bodies = {n: getattr(raw, n).root_body for n in PIECES}
        self.half = {n: half_extent(n) for n in PIECES}
        self.table_z = float(raw.table_offset[2])
        super().reset(env, rng)

    def _target(self, env, piece: str) -> np.ndarray:
        """Resting centre ``(3,)`` [m] of ``piece`` when assembled (xy from its support's live pose)."""
        if piece == "piece_1":
            xy = body_pos(env, self.bodies["base"])[:2]
            return np.r_[xy, self.table_z + self.half["piece_1"][2]]
        xy = body_pos(env, self.bodies["piece_1"])[:2]
        ring_top = body_pos(env, self.bodies["base"])[2] + self.half["base"][2]
        return np.r_[xy, ring_top + self.half["piece_2"][2]]

    def _yaw_err(self, env, piece: str) -> float:
        ref = "base" if piece == "piece_1" else "piece_1"
        d = yaw_of(body_R(env, self.bodies[ref])) - yaw_of(body_R(env, self.bodies[piece]))
        return wrap_angle(d, YAW_PERIOD[piece])

    def _carry(self, env, body: str, desired: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
        """Eef goal ``(3,)`` [m] that brings the held ``body`` to ``desired`` ``(3,)`` [m].

        As :meth:`ScriptedExpert.carry_goal` (the body's offset in the hand, measured once, plus
        an integral of its measured error, clipped to :data:`MAX_FIX`), but the integral's window
        (:data:`FIX_WINDOW`) tests the horizontal error alone, so it keeps correcting xy while a
        piece is lowered from high above; the height has an integral of its own, which runs
        only while the height error is under :data:`Z_WINDOW` (a piece resting on something
        does not wind it up).
        """
        pos, R = env.eef_pose()
        off = self.remember(f"offset_{body}", lambda: R.T @ (body_pos(env, body) - pos))
        err = np.asarray(desired, np.float64) - body_pos(env, body)
        fix = self.memo.get("i_fix", np.zeros(3))
        if np.linalg.norm(err[:2]) < FIX_WINDOW:
            fix[:2] += GAIN * err[:2]
            if abs(err[2]) < Z_WINDOW:
                fix[2] += GAIN * err[2]
        n = np.linalg.norm(fix[:2])
        if n > MAX_FIX:
            fix[:2] *= MAX_FIX / n
        fix[2] = float(np.clip(fix[2], -MAX_FIX, MAX_FIX))
        self.memo["i_fix"] = fix
        return np.asarray(desired, np.float64) - R_goal @ off + fix

    def _pick_place(self, piece: str) -> list[Phase]:
        body = self.bodies[piece]
        lift_z = self.table_z + 2 * self.half["piece_2"][2] + 0.1  # bottom clears piece 2's top

        def grasp_R(env):
            def turn():
                return self.top_down_R(yaw_of(body_R(env, body)), period=np.pi / 2 if piece == "piece_2" else np.pi)

            return self.remember(f"R{piece}", turn)

        def place_R(s, env):
            # the grasp turn, plus a turn about z that follows the piece's measured yaw error
            base = s.remember(f"place_base{piece}", lambda: grasp_R(env))
            yaw = float(s.memo.get(f"yaw_fix{piece}", 0.0)) + YAW_GAIN * s._yaw_err(env, piece)
            yaw = float(np.clip(yaw, -0.3, 0.3))
            s.memo[f"yaw_fix{piece}"] = yaw
            return Rotation.from_euler("z", yaw).as_matrix() @ base

        def square_to_grasp(s, env):
            err = Rotation.from_matrix(grasp_R(env) @ env.eef_pose()[1].T).magnitude()
            return bool(err < np.radians(3.0))

        def grasp_point(env):
            return body_pos(env, body) + [0, 0, GRASP_ABOVE[piece]]

        def above(s, env):
            return grasp_point(env) + [0, 0, 0.08], grasp_R(env)

        def at(s, env):
            return s.remember(f"grasp{piece}", lambda: grasp_point(env) + [0, 0, -0.002]), grasp_R(env)

        def lift(s, env):
            s.memo.pop("i_fix", None)  # the carry integral starts afresh for each piece
            g = s.remember(f"grasp{piece}", lambda: grasp_point(env))
            return np.array([g[0], g[1], lift_z]), grasp_R(env)

        def carry(s, env, z: float | None):
            R = place_R(s, env)
            t = s._target(env, piece)
            return s._carry(env, body, np.r_[t[:2], t[2] + CARRY_CLEAR[piece] if z is None else z], R), R

        def over(s, env):
            return carry(s, env, None)

        def aligned(s, env, slack: float = 1.0):
            # across the support's x axis (piece 1's ridge runs along its y) the fit is tight;
            # along it piece 2's legs are 2 cm longer than the ridge
            d = body_pos(env, body)[:2] - s._target(env, piece)[:2]
            ref = "base" if piece == "piece_1" else "piece_1"
            u = body_R(env, s.bodies[ref])[:2, 0]
            across, along = abs(float(d @ u)), abs(float(d[0] * u[1] - d[1] * u[0]))
            tol = slack * ALIGN_XY[piece]
            return bool(across < tol and along < 3 * tol and abs(s._yaw_err(env, piece)) < slack * ALIGN_YAW[piece])

        def lower(s, env):
            # step the piece's target height down only while it is over its target: lowered
            # blind, piece 2 drifted 1 cm as the arm's sag changed and its legs sat on the ridge
            rest = float(s._target(env, piece)[2])
            z = float(s.memo.get(f"lower_z{piece}", rest + CARRY_CLEAR[piece]))
            if aligned(s, env, slack=1.5):
                z = max(z - LOWER_SPEED[piece] * env.spec.dt, rest - LOWER_BELOW)
            s.memo[f"lower_z{piece}"] = z
            return carry(s, env, z)

        def down(s, env):
            return bool(body_pos(env, body)[2] < s._target(env, piece)[2] + 0.004)

        def release(s, env):
            return s.remember(f"release{piece}", lambda: s.cmd_pos.copy()), s.cmd_R.copy()

        def retreat(s, env):
            return s.remember(f"release{piece}", lambda: s.cmd_pos.copy()) + [0, 0, 0.12], s.cmd_R.copy()

        return [
            Phase(f"approach {piece}", above, -1.0, tol=0.01, wait=2, done=square_to_grasp),
            Phase(f"descend {piece}", at, -1.0, tol=0.01, speed=0.15),
            Phase(f"grasp {piece}", at, 1.0, tol=0.02, wait=6),
            Phase(f"lift {piece}", lift, 1.0, tol=0.03),
            Phase(f"carry {piece}", over, 1.0, tol=0.03, wait=2, max_steps=160, done=aligned, speed=0.2),
            Phase(f"lower {piece}", lower, 1.0, tol=1.0, wait=2, max_steps=80, done=down),
            Phase(f"release {piece}", release, -1.0, tol=0.05, wait=6),
            Phase(f"retreat {piece}", retreat, -1.0, tol=0.03),
        ]

    def phases(self) -> list[Phase]:
        last = self._pick_place("piece_2")
        hold = Phase("hold", last[-1].goal, -1.0, tol=1.0, wait=1000, max_steps=1000)
        return self._pick_place("piece_1") + last + [hold]
