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

from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts.base import Phase, ScriptedExpert
from fgo_studio.sim.experts.can import CanExpert
from fgo_studio.sim.experts.lift import LiftExpert
from fgo_studio.sim.experts.square import SquareExpert
from fgo_studio.sim.experts.stack import StackExpert

EXPERTS: dict[str, type[ScriptedExpert]] = {
    "lift": LiftExpert,
    "stack": StackExpert,
    "can": CanExpert,
    "square": SquareExpert,
}
"""Experts that pass ``tests/test_sim_env.py::test_expert_success_rates`` (slow): over 20 episodes,
at least 95 % success with noise off (Square: 90 %) and 80 % with human noise."""

EXPERIMENTAL_EXPERTS: dict[str, type[ScriptedExpert]] = {}
"""Experts not reliable enough for ``EXPERTS``, built with ``make_expert(task, experimental=True)``
(none at present)."""


def make_expert(task: str, experimental: bool = False, **kwargs) -> ScriptedExpert:
    """The scripted expert of ``task``; raises ``ConfigError`` listing the tasks that have one."""
    table = {**EXPERTS, **EXPERIMENTAL_EXPERTS} if experimental else EXPERTS
    if task not in table:
        hint = f" ({sorted(EXPERIMENTAL_EXPERTS)} with experimental=True)" if EXPERIMENTAL_EXPERTS else ""
        raise ConfigError(f"no scripted expert for task {task!r}; available: {sorted(EXPERTS)}{hint}")
    return table[task](**kwargs)


__all__ = [
    "EXPERIMENTAL_EXPERTS",
    "EXPERTS",
    "CanExpert",
    "LiftExpert",
    "Phase",
    "ScriptedExpert",
    "SquareExpert",
    "StackExpert",
    "make_expert",
]
