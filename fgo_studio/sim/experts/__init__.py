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

import importlib

from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts.base import Phase, ScriptedExpert
from fgo_studio.sim.experts.can import CanExpert
from fgo_studio.sim.experts.lift import LiftExpert
from fgo_studio.sim.experts.square import SquareExpert
from fgo_studio.sim.experts.stack import StackExpert
from fgo_studio.sim.tasks import TASKS


def expert_class(task: str) -> type[ScriptedExpert] | None:
    """The expert class the task registry names for ``task`` (``TaskSpec.expert``), or None."""
    spec = TASKS.get(task)
    if spec is None or not spec.expert:
        return None
    module, _, attr = spec.expert.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"task {task!r}: cannot import its expert {spec.expert} ({e})") from e


def expert_tasks() -> tuple[str, ...]:
    """Registered tasks that name an expert. Each expert passes
    ``tests/test_sim_env.py::test_expert_success_rates`` (slow): over 20 episodes, at least 95 %
    success with noise off (Square: 90 %) and 80 % with human noise."""
    return tuple(name for name, spec in TASKS.items() if spec.expert)


def make_expert(task: str, **kwargs) -> ScriptedExpert:
    """The scripted expert of ``task``; raises ``ConfigError`` listing the tasks that have one."""
    cls = expert_class(task)
    if cls is None:
        raise ConfigError(f"no scripted expert for task {task!r}; available: {', '.join(expert_tasks())}")
    return cls(**kwargs)


__all__ = [
    "expert_class",
    "expert_tasks",
    "CanExpert",
    "LiftExpert",
    "Phase",
    "ScriptedExpert",
    "SquareExpert",
    "StackExpert",
    "make_expert",
]
