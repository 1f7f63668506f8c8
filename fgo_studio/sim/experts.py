"""Scripted experts: waypoint state machines that command 10-D absolute actions.

Each expert is a list of phases. A phase has a goal pose (recomputed from the live object
poses every step), a gripper command and an exit test. The commanded target ("carrot") moves
toward the goal at most ``max_speed`` [m/s] and ``max_rot_speed`` [rad/s], so the actions are
smooth; a phase ends when the real end effector is within ``tol`` of the goal (or after the
phase's wait for gripper phases). Object poses come from the simulator (privileged state), as
for any scripted demonstrator.

Usage::

    expert = make_expert("lift")
    expert.reset(env, rng)
    while not expert.done:
        env.step(expert.act(env))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgo_studio.errors import ConfigError
from fgo_studio.sim.actions import make_abs10

GoalFn = Callable[["ScriptedExpert", object], tuple[np.ndarray, np.ndarray]]


@dataclass
class Phase:
    """One waypoint of a scripted expert."""

    name: str
    goal: GoalFn
    """``(expert, env) -> (position (3,) [m], rotation (3, 3))`` in the world frame."""
    gripper: float
    """−1 open, +1 closed."""
    tol: float = 0.01
    """Position tolerance [m] of the real eef to the goal that ends the phase."""
    wait: int = 0
    """Steps to hold after reaching the goal (gripper closing/opening)."""
    max_steps: int = 120
    """The phase gives up (and the next begins) after this many steps."""
    done: Callable[["ScriptedExpert", object], bool] | None = None
    """Extra exit test ``(expert, env) -> bool`` that must also hold (e.g. a held object aligned)."""
    speed: float | None = None
    """Carrot speed limit [m/s] in this phase (default: the expert's ``max_speed``)."""


def _body_pos(env, body: str) -> np.ndarray:
    sim = env.raw.sim
    return np.array(sim.data.body_xpos[sim.model.body_name2id(body)])


def _body_R(env, body: str) -> np.ndarray:
    sim = env.raw.sim
    return np.array(sim.data.body_xmat[sim.model.body_name2id(body)]).reshape(3, 3)


def _yaw_of(R: np.ndarray) -> float:
    """Heading of a frame's x axis projected on the world xy plane [rad]."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _wrap(a: float, period: float) -> float:
    """Wrap angle ``a`` into ``[-period/2, period/2)``."""
    return float((a + period / 2) % period - period / 2)


class ScriptedExpert:
    """A phase machine; subclasses define :meth:`phases` for one task.

    Args:
        max_speed: carrot speed limit [m/s].
        max_rot_speed: carrot angular speed limit [rad/s].
    """

    task: str = ""

    def __init__(self, max_speed: float = 0.25, max_rot_speed: float = 1.5) -> None:
        self.max_speed = max_speed
        self.max_rot_speed = max_rot_speed
        self._phases: list[Phase] = []
        self.i = 0

    # --- interface ---------------------------------------------------------------------------
    def reset(self, env, rng: np.random.Generator | None = None) -> None:
        """Start a new episode from the env's current state."""
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.R0 = env.eef_pose()[1]
        pos, R = env.eef_pose()
        self.cmd_pos, self.cmd_R = pos.copy(), R.copy()
        self.memo: dict[str, np.ndarray] = {}
        self._phases = self.phases()
        self.i = 0
        self.k = 0  # steps in the current phase
        self.held = 0  # steps held at the goal

    @property
    def done(self) -> bool:
        return self.i >= len(self._phases)

    @property
    def phase_name(self) -> str:
        return self._phases[self.i].name if not self.done else "done"

    def act(self, env) -> np.ndarray:
        """The next absolute action ``(10,)``; after the last phase it holds the final target."""
        if self.done:
            return make_abs10(self.cmd_pos, self.cmd_R, self._phases[-1].gripper)
        ph = self._phases[self.i]
        goal_pos, goal_R = ph.goal(self, env)
        dt = env.spec.dt
        d = goal_pos - self.cmd_pos
        n = float(np.linalg.norm(d))
        step = (ph.speed if ph.speed is not None else self.max_speed) * dt
        self.cmd_pos = goal_pos.copy() if n <= step else self.cmd_pos + d * (step / n)
        rel = Rotation.from_matrix(goal_R @ self.cmd_R.T)
        ang = float(np.linalg.norm(rel.as_rotvec()))
        max_ang = self.max_rot_speed * dt
        if ang <= max_ang:
            self.cmd_R = goal_R.copy()
        else:
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([self.cmd_R, goal_R])))
            self.cmd_R = slerp([max_ang / ang]).as_matrix()[0]
        action = make_abs10(self.cmd_pos, self.cmd_R, ph.gripper)
        # phase bookkeeping
        self.k += 1
        eef = env.eef_pose()[0]
        at_goal = n <= step and np.linalg.norm(eef - goal_pos) < ph.tol and (ph.done is None or ph.done(self, env))
        if at_goal:
            self.held += 1
        if (at_goal and self.held > ph.wait) or self.k >= ph.max_steps:
            self.i += 1
            self.k = 0
            self.held = 0
        return action

    # --- helpers for subclasses --------------------------------------------------------------
    def phases(self) -> list[Phase]:  # pragma: no cover - abstract
        raise NotImplementedError

    def top_down_R(self, yaw_target: float | None, period: float = np.pi / 2) -> np.ndarray:
        """The start orientation turned about world z so the finger-closing axis (the grip
        site's x axis) points along ``yaw_target`` modulo ``period`` (π/2 for square objects,
        π for a handle), or unchanged when ``yaw_target`` is None."""
        if yaw_target is None:
            return self.R0
        dyaw = _wrap(yaw_target - _yaw_of(self.R0), period)
        return Rotation.from_euler("z", dyaw).as_matrix() @ self.R0

    def carry_goal(self, env, body: str, desired: np.ndarray, R_goal: np.ndarray, max_fix: float = 0.03, gain: float = 0.04) -> np.ndarray:
        """Eef goal that brings the held ``body`` to ``desired`` [m].

        Open loop from the body's offset in the eef frame (measured once, after the grasp),
        plus an integral correction of the body's measured horizontal error (``gain`` per
        step), clipped to ``max_fix`` [m] so a slipped object cannot drag the goal away. The
        integral removes the OSC controller's steady-state error under load.
        """
        pos, R = env.eef_pose()
        off = self.remember(f"offset_{body}", lambda: R.T @ (_body_pos(env, body) - pos))
        goal = np.asarray(desired, np.float64) - R_goal @ off
        err = np.asarray(desired, np.float64) - _body_pos(env, body)
        err[2] = 0.0  # height: open loop only (the object rests on the fingers)
        fix = self.memo.get("i_fix", np.zeros(3)) + gain * err
        n = np.linalg.norm(fix)
        if n > max_fix:
            fix *= max_fix / n
        self.memo["i_fix"] = fix
        return goal + fix

    def remember(self, key: str, value: Callable[[], np.ndarray]) -> np.ndarray:
        """Compute ``value()`` once per episode and reuse it (grasp pose, release pose)."""
        if key not in self.memo:
            self.memo[key] = np.asarray(value())
        return self.memo[key]


class LiftExpert(ScriptedExpert):
    """Lift: grasp the cube from above and raise it 15 cm."""

    task = "lift"

    def phases(self) -> list[Phase]:
        def cube(env):
            return _body_pos(env, self.env_cube)

        def grasp_R(env):
            return self.remember("R", lambda: self.top_down_R(_yaw_of(_body_R(env, self.env_cube))))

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


class StackExpert(ScriptedExpert):
    """Stack: grasp cube A, carry it above cube B, lower it onto B, release, retreat."""

    task = "stack"

    def reset(self, env, rng=None) -> None:
        self.bodyA = env.raw.cubeA.root_body
        self.bodyB = env.raw.cubeB.root_body
        super().reset(env, rng)

    def phases(self) -> list[Phase]:
        A = lambda env: _body_pos(env, self.bodyA)  # noqa: E731
        B = lambda env: _body_pos(env, self.bodyB)  # noqa: E731

        def grasp_R(env):
            return self.remember("R", lambda: self.top_down_R(_yaw_of(_body_R(env, self.bodyA))))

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


class CanExpert(ScriptedExpert):
    """PickPlaceCan: grasp the can in bin 1, carry it over its compartment of bin 2, drop it."""

    task = "can"

    def reset(self, env, rng=None) -> None:
        raw = env.raw
        self.body = raw.objects[raw.object_to_id["can"]].root_body
        self.target = np.array(raw.target_bin_placements[raw.object_to_id["can"]], dtype=np.float64)
        super().reset(env, rng)

    def phases(self) -> list[Phase]:
        can = lambda env: _body_pos(env, self.body)  # noqa: E731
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


LOWER_NUT_Z = 0.975
"""Nut height [m] at which the Square expert lets go (the peg's top is at 0.95 m)."""
CARRY_NUT_Z = 1.06
"""Nut height [m] while carrying: a nut held by its handle tilts and sags up to ~5 cm."""


class SquareExpert(ScriptedExpert):
    """NutAssemblySquare: grasp the nut's handle, turn the nut square to the peg, lower it over
    the peg (closed loop on the nut's measured position), release."""

    task = "square"

    def reset(self, env, rng=None) -> None:
        raw = env.raw
        nut = raw.nuts[raw.nut_to_id["square"]]
        self.body = nut.root_body
        sim = raw.sim
        self.handle_site = sim.model.site_name2id(nut.important_sites["handle"])
        self.peg = np.array(sim.data.body_xpos[raw.peg1_body_id])
        super().reset(env, rng)

    def phases(self) -> list[Phase]:
        def handle(env):
            return np.array(env.raw.sim.data.site_xpos[self.handle_site])

        def grasp_R(env):
            # grip site x axis along the nut's x axis (mod π): measured to lift the nut reliably,
            # while closing across the handle (nut y) lost the nut in 2 of 4 trials
            return self.remember("R", lambda: self.top_down_R(_yaw_of(_body_R(env, self.body)), np.pi))

        def place_R(env):
            def turn():
                nut_yaw = _yaw_of(_body_R(env, self.body))
                return Rotation.from_euler("z", -_wrap(nut_yaw, np.pi / 2)).as_matrix() @ env.eef_pose()[1]

            return self.remember("place_R", turn)

        def above(s, env):
            return handle(env) + [0, 0, 0.08], grasp_R(env)

        def at(s, env):
            return s.remember("grasp", lambda: handle(env) + [0, 0, 0.006]), grasp_R(env)

        def lift(s, env):
            g = s.remember("grasp", lambda: handle(env))
            return np.array([g[0], g[1], CARRY_NUT_Z + 0.02]), grasp_R(env)

        def turn(s, env):
            return s.remember("turn_pos", lambda: env.eef_pose()[0]), place_R(env)

        def nut_over_peg(s, env):
            err = _body_pos(env, self.body)[:2] - self.peg[:2]
            yaw = _wrap(_yaw_of(_body_R(env, self.body)), np.pi / 2)
            tilt = np.degrees(np.arccos(np.clip(_body_R(env, self.body)[2, 2], -1.0, 1.0)))
            return bool(np.linalg.norm(err) < 0.003 and abs(yaw) < np.radians(4) and tilt < 3.0)

        def over(s, env):
            return s.carry_goal(env, self.body, [self.peg[0], self.peg[1], CARRY_NUT_Z], place_R(env)), place_R(env)

        def lower(s, env):
            return s.carry_goal(env, self.body, [self.peg[0], self.peg[1], LOWER_NUT_Z], place_R(env)), place_R(env)

        def release(s, env):
            return s.remember("release", lambda: env.eef_pose()[0]), place_R(env)

        def retreat(s, env):
            return s.remember("release", lambda: env.eef_pose()[0]) + [0, 0, 0.12], place_R(env)

        return [
            Phase("approach", above, -1.0, tol=0.012),
            Phase("descend", at, -1.0, tol=0.01),
            Phase("grasp", at, 1.0, tol=0.02, wait=6),
            Phase("lift", lift, 1.0, tol=0.02),
            Phase("turn", turn, 1.0, tol=0.02, wait=3),
            Phase("over", over, 1.0, tol=0.03, wait=2, max_steps=200, done=nut_over_peg, speed=0.12),
            Phase("lower", lower, 1.0, tol=0.03, wait=2, max_steps=120, done=nut_over_peg, speed=0.05),
            Phase("release", release, -1.0, tol=0.05, wait=6),
            Phase("retreat", retreat, -1.0, tol=0.02),
            Phase("hold", retreat, -1.0, tol=1.0, wait=1000, max_steps=1000),
        ]


EXPERTS: dict[str, type[ScriptedExpert]] = {
    "lift": LiftExpert,
    "stack": StackExpert,
    "can": CanExpert,
}
"""Experts that reach >= 95 % success with noise off (``tests/test_sim_env.py``, slow)."""

EXPERIMENTAL_EXPERTS: dict[str, type[ScriptedExpert]] = {"square": SquareExpert}  # noqa: E501
"""Not reliable yet: SquareExpert placed the nut in 1 of 6 clean trials (the nut, held by its
handle, tilts and jams on the peg's top). ``make_expert("square", experimental=True)`` builds it."""


def make_expert(task: str, experimental: bool = False, **kwargs) -> ScriptedExpert:
    """The scripted expert of ``task``; raises ``ConfigError`` listing the tasks that have one."""
    table = {**EXPERTS, **EXPERIMENTAL_EXPERTS} if experimental else EXPERTS
    if task not in table:
        hint = f" ({sorted(EXPERIMENTAL_EXPERTS)} with experimental=True)" if EXPERIMENTAL_EXPERTS else ""
        raise ConfigError(f"no scripted expert for task {task!r}; available: {sorted(EXPERTS)}{hint}")
    return table[task](**kwargs)
