"""FGO's guidance settings (f_base, p_base, β, schedule) set from a training config reach the policy."""

import pytest

from fgo_studio.errors import ConfigError
from trainers.train.loop import build_policy_config
from trainers.train.config import TrainConfig

SHAPES = {"agent_pos": (16,)}


def test_overrides_reach_the_policy_config_and_defaults_stay():
    cfg = TrainConfig(dataset="d.zarr", policy="fgo", f_base=5, p_base=0.0, kfc_beta=1.0, guidance_schedule="cosine")
    g = build_policy_config(cfg, SHAPES, 10).settings
    assert (g.f_base, g.p_base, g.kfc_beta, g.schedule) == (5, 0.0, 1.0, "cosine")
    d = build_policy_config(TrainConfig(dataset="d.zarr", policy="fgo"), SHAPES, 10).settings
    assert (d.f_base, d.p_base, d.kfc_beta, d.schedule) == (3, 0.2, 0.5, "linear")  # docs/method.md defaults
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # round trip through config.json


@pytest.mark.parametrize("field, value, message", [
    ("p_base", 1.5, "p_base must be in [0, 1]"),
    ("kfc_beta", -0.1, "kfc_beta must be in [0, 1]"),
    ("f_base", -1, "f_base must be >= 0"),
    ("f_base", 17, "f_base must be <= horizon"),
    ("guidance_schedule", "exp", "schedule must be 'linear', 'cosine' or 'constant'"),
])
def test_bad_values_name_what_was_expected(field, value, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        TrainConfig(dataset="d.zarr", **{field: value})
