"""Scripted source: an existing expert (``fgo_studio.sim.experts``) drives the recorder, so one
recorder path records everything (and the crash and benchmark tests need no human).

The expert's 10-D absolute action becomes the target pose and gripper. Once the task's success
has held ``spec.success_hold`` steps the source marks success and saves; when the expert is done
without success, or ``max_steps`` pass, it discards.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.sim.actions import split_abs10
from recorders.sources.base import Source, SourceCommand


class ScriptedSource(Source):
    name = "scripted"

    def __init__(self, task: str, seed: int = 0, max_steps: int | None = None) -> None:
        from fgo_studio.sim.experts import make_expert

        super().__init__()
        self.expert = make_expert(task)
        self._rng = np.random.default_rng(seed)
        self.max_steps = max_steps
        self._held = 0
        self._steps = 0
        self._ended = False

    def reset(self, env, target_pos, target_R) -> None:
        self.expert.reset(env, self._rng)
        self._held = self._steps = 0
        self._ended = False

    def poll(self, env, now, target_pos, target_R) -> SourceCommand:
        if not self._ended:
            self._held = self._held + 1 if env.is_success() else 0
            limit = self.max_steps or env.spec.episode_length
            if self._held >= env.spec.success_hold:
                self.emit("success")
                self.emit("save")
                self._ended = True
            elif self.expert.done or self._steps >= limit:
                self.emit("discard")
                self._ended = True
        self._steps += 1
        pos, R, g = split_abs10(self.expert.act(env))
        return SourceCommand(pos, R, g, True, self.take_events(), now)
