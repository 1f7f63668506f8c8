"""The phase machine every scripted expert is built on, and pose helpers for its subclasses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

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


def body_pos(env, body: str) -> np.ndarray:
    sim = env.raw.sim
    return np.array(sim.data.body_xpos[sim.model.body_name2id(body)])


def body_R(env, body: str) -> np.ndarray:
    sim = env.raw.sim
    return np.array(sim.data.body_xmat[sim.model.body_name2id(body)]).reshape(3, 3)


def yaw_of(R: np.ndarray) -> float:
    """Heading of a frame's x axis projected on the world xy plane [rad]."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(a: float, period: float) -> float:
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
        dyaw = wrap_angle(yaw_target - yaw_of(self.R0), period)
        return Rotation.from_euler("z", dyaw).as_matrix() @ self.R0

    def carry_goal(
        self,
        env,
        body: str,
        desired: np.ndarray,
        R_goal: np.ndarray,
        max_fix: float = 0.03,
        gain: float = 0.04,
        vertical: bool = False,
        window: float | None = None,
    ) -> np.ndarray:
        """Eef goal that brings the held ``body`` to ``desired`` [m].

        Open loop from the body's offset in the eef frame (measured once, after the grasp),
        plus an integral correction of the body's measured horizontal error (``gain`` per
        step), clipped to ``max_fix`` [m] so a slipped object cannot drag the goal away. The
        integral removes the OSC controller's steady-state error. ``vertical`` also corrects
        the height (by default the height is open loop: the object rests on the fingers).
        With ``window`` [m] the integral only runs while the error is smaller than that, so it
        does not wind up during the transfer and overshoot on arrival.
        """
        pos, R = env.eef_pose()
        off = self.remember(f"offset_{body}", lambda: R.T @ (body_pos(env, body) - pos))
        goal = np.asarray(desired, np.float64) - R_goal @ off
        err = np.asarray(desired, np.float64) - body_pos(env, body)
        if not vertical:
            err[2] = 0.0
        fix = self.memo.get("i_fix", np.zeros(3))
        if window is None or np.linalg.norm(err) < window:
            fix = fix + gain * err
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
