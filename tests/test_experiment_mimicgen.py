"""``experiment smoothness`` end to end on a MimicGen task (Stack Three), on a tiny budget: real
generation with the scripted expert, two trainings, evaluation in the rebuilt scene."""

import json

import pytest

from trainers.experiments.smoothness import SmoothnessArgs, run_smoothness


@pytest.mark.slow  # two expert demonstrations (about 200 steps each) and two 12-step episodes per method: about a minute on one core
def test_smoothness_experiment_runs_on_stack_three(tmp_path):
    from fgo_studio.data.store import ReplayStore

    args = SmoothnessArgs(task="stack_three", out=str(tmp_path / "exp"), demos=2, train_steps=2, episodes=1, max_steps=12,
                          batch_size=4, threads=1, device="cpu", lowpass=(), ensemble=False, parallel=1)
    res = run_smoothness(args)
    assert [r["method"] for r in res["rows"]] == ["DP3", "FGO"]
    store = ReplayStore.open(tmp_path / "exp" / "data" / "stack_three_human_lowdim.zarr")
    assert store.attrs["task"] == "stack_three" and store.n_episodes == 2
    assert store.get_episode(0)["object_state"].shape[1] == 36  # Stack Three's object state, not Lift's
    saved = json.loads((tmp_path / "exp" / "results.json").read_text())
    for key in ("dp3", "fgo"):
        ev = saved["evaluations"][key]
        ck = ev["checkpoints"][0]
        assert ck["policy"] == key and [e["seed"] for e in ck["episodes"]] == [0]
        assert [e["length"] for e in ck["episodes"]] == [12]  # the policy ran its 12 steps in the scene
    md = (tmp_path / "exp" / "results.md").read_text()
    assert md.startswith("# Smoothness experiment") and "Stack_three, obs **lowdim**" in md and "| FGO |" in md


@pytest.mark.slow  # two scripted Door demonstrations (100 control steps each, a few seconds) and two short episodes per method
def test_smoothness_experiment_runs_on_adroit_door(tmp_path):
    """The same experiment on an Adroit task (gymnasium-robotics): the hand's 24-D proprioception
    and 28-D joint-target actions go through generation, training and evaluation unchanged."""
    from fgo_studio.data.store import ReplayStore

    args = SmoothnessArgs(task="adroit_door", out=str(tmp_path / "exp"), noise="none", demos=2, train_steps=2, episodes=1,
                          max_steps=12, batch_size=4, threads=1, device="cpu", lowpass=(), ensemble=False, parallel=1)
    res = run_smoothness(args)
    assert [r["method"] for r in res["rows"]] == ["DP3", "FGO"]
    store = ReplayStore.open(tmp_path / "exp" / "data" / "adroit_door_none_lowdim.zarr")
    assert store.attrs["task"] == "adroit_door" and store.n_episodes == 2
    ep = store.get_episode(0)
    assert ep["agent_pos"].shape[1] == 24 and ep["action"].shape[1] == 28  # DP3's Adroit Door shapes
    saved = json.loads((tmp_path / "exp" / "results.json").read_text())
    for key in ("dp3", "fgo"):
        ck = saved["evaluations"][key]["checkpoints"][0]
        assert ck["policy"] == key and [e["length"] for e in ck["episodes"]] == [12]
