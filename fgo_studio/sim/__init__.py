"""Simulation: robosuite tasks, world-frame point clouds, 10-D absolute actions, scripted experts.

``make_env`` and the other heavy names are imported lazily (robosuite takes seconds to import).
"""

from __future__ import annotations

import importlib
from typing import Any

from fgo_studio.sim.tasks import DEFAULT_TASK, TASKS, TaskSpec, get_task

_LAZY = {
    "make_env": "fgo_studio.sim.env",
    "SimEnv": "fgo_studio.sim.env",
    "ObservationPipeline": "fgo_studio.sim.observations",
    "make_expert": "fgo_studio.sim.experts",
    "expert_tasks": "fgo_studio.sim.experts",
    "HumanNoise": "fgo_studio.sim.human_noise",
    "HumanNoiseParams": "fgo_studio.sim.human_noise",
    "record_episode": "fgo_studio.sim.rollout",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fgo_studio.sim' has no attribute {name!r}")


__all__ = ["DEFAULT_TASK", "TASKS", "TaskSpec", "get_task", *sorted(_LAZY)]
