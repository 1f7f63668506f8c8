"""The paper's success-hold rule as an evaluation setting: an episode counts (and ends) only once
the task's check has held ``success_hold`` consecutive steps (default 1, the paper 11)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from fgo_studio.errors import ConfigError
from fgo_studio.sim.rollout import PAPER_SUCCESS_HOLD, SuccessHold

os.environ.setdefault("MUJOCO_GL", "egl")


def test_success_hold_counts_consecutive_steps_only():
    h = SuccessHold(3)
    assert [h.update(x) for x in (True, True, False, True, True, True)] == [False, False, False, False, False, True]
    assert SuccessHold().update(True) and PAPER_SUCCESS_HOLD == 11
    with pytest.raises(ConfigError, match="success_hold must be >= 1"):
        SuccessHold(0)


def test_eval_config_checks_the_hold():
    from trainers.evaluate.runner import EvalConfig

    assert EvalConfig(checkpoints=("x.pt",)).success_hold == 1  # today's rule by default
    with pytest.raises(ConfigError, match="success_hold must be >= 1"):
        EvalConfig(checkpoints=("x.pt",), success_hold=0)


class ExpertController:
    """Plans one step at a time with Lift's scripted expert (a real controller for ``rollout``)."""

    def __init__(self, env) -> None:
        from fgo_studio.sim.experts import make_expert

        self.env, self.expert = env, make_expert("lift")

    def reset(self) -> None:
        self.expert.reset(self.env, np.random.default_rng(0))

    def plan(self, obs, generator=None):
        return [self.expert.act(self.env)]


def test_rollout_ends_hold_minus_one_steps_after_the_first_success():
    from fgo_studio.sim import make_env
    from trainers.evaluate.runner import rollout

    env = make_env("lift", obs_mode="lowdim", seed=0)
    try:
        ctl = ExpertController(env)
        first = rollout(env, ctl, ["agent_pos"], 1, seed=2, max_steps=200)
        paper = rollout(env, ctl, ["agent_pos"], 1, seed=2, max_steps=200, success_hold=PAPER_SUCCESS_HOLD)
        assert first["success"] and paper["success"]
        assert paper["length"] == first["length"] + PAPER_SUCCESS_HOLD - 1
        # a hold longer than what is left of the episode: the same run is a failure
        short = rollout(env, ctl, ["agent_pos"], 1, seed=2, max_steps=first["length"] + 5, success_hold=PAPER_SUCCESS_HOLD)
        assert not short["success"] and short["length"] == first["length"] + 5
    finally:
        env.close()
