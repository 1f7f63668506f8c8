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
    ev = saved["evaluations"]
    assert [ev[k]["checkpoints"][0]["policy"] for k in ("dp3", "fgo", "lowpass")] == ["dp3", "fgo", "dp3"]
    seeds = [[e["seed"] for e in ev[k]["checkpoints"][0]["episodes"]] for k in ("dp3", "fgo", "lowpass")]
    assert seeds == [[0, 1], [0, 1], [0, 1]]  # the same seeds for every method
    lp = ev["lowpass"]["checkpoints"][0]["aggregate"]["atv"]["mean"]
    assert lp < ev["dp3"]["checkpoints"][0]["aggregate"]["atv"]["mean"]  # post-hoc low-pass smooths DP3
