"""Each method's own settings (fgo_studio.methods): typed parsing with clear errors, the checkpoint
round trip, old checkpoints' shared ``guidance`` field, and ``train --settings``."""

from __future__ import annotations

import dataclasses

import pytest

from fgo_studio.config import PolicyConfig, make_policy_config
from fgo_studio.errors import ConfigError
from fgo_studio.methods import NoSettings, parse_settings, settings_class, settings_from_dict, settings_hint
from fgo_studio.methods.fgo import FrequencyGuidance

SHAPES = {"agent_pos": (9,), "object_state": (10,)}


def test_each_builtin_names_its_settings_class():
    assert settings_class("fgo") is FrequencyGuidance
    assert settings_class("dp3") is NoSettings
    assert isinstance(make_policy_config("fgo", SHAPES, 10).settings, FrequencyGuidance)
    assert make_policy_config("dp3", SHAPES, 10).settings == NoSettings()


def test_parse_settings_reads_each_fields_type():
    g = parse_settings("fgo", ["f_base=5", "kfc-beta=0.25", "schedule=cosine", "branch_mode=batched"])
    assert (g.f_base, g.kfc_beta, g.schedule, g.branch_mode) == (5, 0.25, "cosine", "batched")
    assert isinstance(g.f_base, int) and isinstance(g.kfc_beta, float)
    assert g.p_base == FrequencyGuidance().p_base  # untouched fields keep their defaults


@pytest.mark.parametrize("pair,message", [
    ("f_base", "NAME=VALUE"),
    ("guidance_weight=2", "has no setting 'guidance_weight'; its settings: f_base, p_base"),
    ("f_base=2.5", "must be an integer, got '2.5'"),
    ("p_base=lots", "must be a number"),
    ("p_base=nan", "finite number"),
    ("p_base=1.5", "p_base must be in"),  # the class's own check
    ("schedule=exp", "must be one of 'linear', 'cosine', 'constant'"),
])
def test_bad_settings_are_refused_with_what_was_expected(pair, message):
    with pytest.raises(ConfigError, match=message):
        parse_settings("fgo", [pair])


def test_a_method_without_settings_refuses_any():
    with pytest.raises(ConfigError, match="'dp3' has no setting 'f_base'; its settings: none"):
        parse_settings("dp3", ["f_base=3"])
    assert "no settings" in settings_hint("dp3") and "f_base=3" in settings_hint("fgo")


def test_settings_round_trip_through_the_checkpoint_dict():
    cfg = make_policy_config("fgo", SHAPES, 10, settings=FrequencyGuidance(f_base=4, schedule="cosine"))
    d = cfg.to_dict()
    assert d["settings"]["f_base"] == 4 and "guidance" not in d
    assert PolicyConfig.from_dict(d) == cfg
    with pytest.raises(ConfigError, match="unknown settings \\['bogus'\\]"):
        PolicyConfig.from_dict({**d, "settings": {**d["settings"], "bogus": 1}})
    with pytest.raises(ConfigError, match="f_base must be <= horizon"):  # the class's validate(cfg)
        dataclasses.replace(cfg, settings=FrequencyGuidance(f_base=17))
    with pytest.raises(ConfigError, match="must be a FrequencyGuidance, got NoSettings"):
        dataclasses.replace(cfg, settings=NoSettings())


def test_checkpoints_with_the_old_shared_guidance_field_still_load():
    new = make_policy_config("fgo", SHAPES, 10, settings=FrequencyGuidance(p_base=0.0)).to_dict()
    old = {k: v for k, v in new.items() if k != "settings"} | {"guidance": new["settings"]}
    assert PolicyConfig.from_dict(old).settings.p_base == 0.0
    dp3_old = {**old, "policy": "dp3"}  # DP3 checkpoints carried FGO's defaults too: dropped
    assert PolicyConfig.from_dict(dp3_old).settings == NoSettings()
    assert settings_from_dict("fgo", {"f_base": 2}, preset="paper").f_base == 2


def test_train_settings_flag_reaches_the_policy_config():
    from trainers.train.config import TrainConfig
    from trainers.train.loop import build_policy_config

    cfg = TrainConfig(dataset="d.zarr", policy="fgo", settings=("kfc_beta=0.1", "constant_weight=1.5"), f_base=4)
    st = build_policy_config(cfg, SHAPES, 10).settings
    assert (st.kfc_beta, st.constant_weight, st.f_base) == (0.1, 1.5, 4)
    with pytest.raises(ConfigError, match="has no setting 'w'"):
        TrainConfig(dataset="d.zarr", policy="fgo", settings=("w=1",))
    # FGO's shorthand flags are ignored by a method without those fields, as before
    assert build_policy_config(TrainConfig(dataset="d.zarr", policy="dp3", f_base=4), SHAPES, 10).settings == NoSettings()
