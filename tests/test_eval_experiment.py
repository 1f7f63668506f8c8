"""The smoothness experiment end to end on a tiny budget (real generation, training, evaluation)."""

import json

import pytest

from trainers.experiment import SmoothnessArgs, run_smoothness


@pytest.mark.slow
def test_smoothness_experiment_smoke(tmp_path):
    args = SmoothnessArgs(out=str(tmp_path / "exp"), demos=2, train_steps=2, episodes=2, max_steps=16, batch_size=4,
                          threads=1, device="cpu")
    res = run_smoothness(args)
    assert [r["method"] for r in res["rows"]] == ["DP3", "DP3 + low-pass (f=4)", "FGO"]
    md = (tmp_path / "exp" / "results.md").read_text()
    assert "obs **lowdim**" in md and "| FGO |" in md
    saved = json.loads((tmp_path / "exp" / "results.json").read_text())
    plain = saved["evaluations"]["plain"]
    assert [c["policy"] for c in plain["checkpoints"]] == ["dp3", "fgo"]
    seeds = [[e["seed"] for e in c["episodes"]] for c in plain["checkpoints"]]
    assert seeds == [[0, 1], [0, 1]]  # the same seeds for every method
    lp = saved["evaluations"]["lowpass"]["checkpoints"][0]["aggregate"]["atv"]["mean"]
    assert lp < plain["checkpoints"][0]["aggregate"]["atv"]["mean"]  # post-hoc low-pass smooths DP3
