"""The smoothness experiment end to end on a tiny budget (real generation, training, evaluation)."""

import json
import os

import numpy as np
import pytest

from trainers.experiments.smoothness import SmoothnessArgs, run_seeds, run_smoothness


@pytest.mark.slow
def test_smoothness_experiment_smoke(tmp_path):
    from PIL import Image

    args = SmoothnessArgs(out=str(tmp_path / "exp"), demos=2, train_steps=2, episodes=2, max_steps=16, batch_size=4,
                          threads=1, device="cpu", lowpass=(2, 8), parallel=1)
    res = run_smoothness(args)
    assert [r["method"] for r in res["rows"]] == [
        "DP3", "DP3 + low-pass (f=2)", "DP3 + low-pass (f=8)", "DP3 + temporal ensemble", "FGO"]
    md = (tmp_path / "exp" / "results.md").read_text()
    assert "obs **lowdim**" in md and "| FGO |" in md and md.startswith("# Smoothness experiment")
    saved = json.loads((tmp_path / "exp" / "results.json").read_text())
    ev = saved["evaluations"]
    keys = ("dp3", "dp3_lowpass2", "dp3_lowpass8", "dp3_ensemble", "fgo")
    assert [ev[k]["checkpoints"][0]["policy"] for k in keys] == ["dp3", "dp3", "dp3", "dp3", "fgo"]
    assert [ev[k]["baseline"] for k in keys] == ["none", "lowpass2", "lowpass8", "ensemble", "none"]
    seeds = [[e["seed"] for e in ev[k]["checkpoints"][0]["episodes"]] for k in keys]
    assert seeds == [[0, 1]] * 5  # the same seeds for every method
    atv = {k: ev[k]["checkpoints"][0]["aggregate"]["atv"]["mean"] for k in keys}
    assert atv["dp3_lowpass2"] < atv["dp3_lowpass8"] < atv["dp3"]  # a lower cut-off smooths more
    for png in ("success_vs_jerk.png", "val_loss.png"):
        img = np.asarray(Image.open(tmp_path / "exp" / png).convert("L"), dtype=float)
        assert img.shape[0] > 200 and img.std() > 10, png  # a drawn figure, not a blank canvas
    assert [p["method"] for p in saved["points"]] == [r["method"] for r in res["rows"]]

    # Running again on the same folder keeps every finished evaluation (resume, no recompute).
    stamps = {k: os.stat(tmp_path / "exp" / "eval" / f"{k}.json").st_mtime_ns for k in keys}
    again = run_smoothness(args)
    assert {k: os.stat(tmp_path / "exp" / "eval" / f"{k}.json").st_mtime_ns for k in keys} == stamps
    assert again["rows"] == res["rows"]
    assert "eval 0 of 5 methods" in again["timings_s"]
    # the first run's phase times are kept beside the resumed run's
    assert again["timings_history"] == [res["timings_s"], again["timings_s"]]
    assert "Earlier runs into this folder (min): run 1: " in (tmp_path / "exp" / "results.md").read_text()

    # Ablations asked for later: finished evaluations stay; one FGO is trained with p_base = 0 and
    # FGO's own checkpoint is sampled with f_base = N.
    from dataclasses import replace

    abl = run_smoothness(replace(args, ablations=("full_band", "p_base0")))
    assert [r["method"] for r in abl["rows"]][5:] == ["FGO, f_base = N = 16 (sampled like DP3)", "FGO, p_base = 0"]
    assert {k: os.stat(tmp_path / "exp" / "eval" / f"{k}.json").st_mtime_ns for k in keys} == stamps
    ev = json.loads((tmp_path / "exp" / "results.json").read_text())["evaluations"]
    assert ev["fgo_full_band"]["sampling_overrides"] == {"f_base": 16} and ev["fgo"]["sampling_overrides"] == {}
    assert ev["fgo_full_band"]["checkpoints"][0]["checkpoint"] == ev["fgo"]["checkpoints"][0]["checkpoint"]
    assert "fgo_p_base0" in ev["fgo_p_base0"]["checkpoints"][0]["checkpoint"]
    from fgo_studio.checkpoint import load_checkpoint

    trained = load_checkpoint(ev["fgo_p_base0"]["checkpoints"][0]["checkpoint"]).config
    assert trained.policy == "fgo" and trained.settings.p_base == 0.0
    assert load_checkpoint(ev["fgo"]["checkpoints"][0]["checkpoint"]).config.settings.p_base == 0.2
    assert set(abl["val_loss"]) == {"DP3", "FGO", "FGO_P_BASE0"}


@pytest.mark.slow
def test_curve_evaluates_the_periodic_checkpoints_on_the_same_seeds(tmp_path):
    from PIL import Image

    from trainers.experiments.smoothness import curve_steps

    assert curve_steps(6000) == [1500, 3000, 4500, 6000] and curve_steps(2) == [1, 2] and curve_steps(5) == [1, 2, 3, 4, 5]
    args = SmoothnessArgs(out=str(tmp_path / "exp"), demos=2, train_steps=2, episodes=2, max_steps=12, batch_size=4,
                          threads=1, device="cpu", lowpass=(), ensemble=False, parallel=1, curve=True)
    res = run_smoothness(args)
    assert [r["method"] for r in res["rows"]] == ["DP3", "FGO"]
    assert {k: [p["step"] for p in v] for k, v in res["curve"].items()} == {"DP3": [1, 2], "FGO": [1, 2]}
    for run, label in (("dp3", "DP3"), ("fgo", "FGO")):
        first = json.loads((tmp_path / "exp" / "eval" / "curve" / f"{run}_step_0000001.json").read_text())
        ck = first["checkpoints"][0]
        assert ck["step"] == 1 and ck["policy"] == run and ck["checkpoint"].endswith(f"{run}/checkpoints/step_0000001.pt")
        assert first["seeds"] == [0, 1]  # the experiment's own seeds
        at1, last = res["curve"][label]
        assert at1["success_mean"] == ck["aggregate"]["success_rate"]["mean"]
        assert at1["jerk_mean"] == ck["aggregate"]["jerk_rms"]["mean"]
        main = res["evaluations"][run]["checkpoints"][0]
        assert main["step"] == 2 and last["jerk_mean"] == main["aggregate"]["jerk_rms"]["mean"]  # the last step is latest.pt
    md = (tmp_path / "exp" / "results.md").read_text()
    assert "| training step | DP3: success (%) / JerkRMS | FGO: success (%) / JerkRMS |" in md
    assert f"| 1 | {100 * res['curve']['DP3'][0]['success_mean']:.1f} / {res['curve']['DP3'][0]['jerk_mean']:.2f} |" in md
    img = np.asarray(Image.open(tmp_path / "exp" / "success_vs_step.png").convert("L"), dtype=float)
    assert img.shape[1] > 600 and img.std() > 10

    # Run again: the checkpoint evaluations are kept, not recomputed.
    stamp = os.stat(tmp_path / "exp" / "eval" / "curve" / "fgo_step_0000001.json").st_mtime_ns
    again = run_smoothness(args)
    assert os.stat(tmp_path / "exp" / "eval" / "curve" / "fgo_step_0000001.json").st_mtime_ns == stamp
    assert "eval 0 of 2 methods + 0 of 2 checkpoints" in again["timings_s"] and again["curve"] == res["curve"]

    # A checkpoint that is gone leaves its step out instead of failing the experiment.
    os.remove(tmp_path / "exp" / "runs" / "dp3" / "checkpoints" / "step_0000001.pt")
    gone = run_smoothness(args)
    assert [p["step"] for p in gone["curve"]["DP3"]] == [2] and [p["step"] for p in gone["curve"]["FGO"]] == [1, 2]


@pytest.mark.slow
def test_smoothness_over_seeds_reports_mean_and_std(tmp_path):
    args = SmoothnessArgs(out=str(tmp_path / "exp"), demos=2, train_steps=2, episodes=2, max_steps=12, batch_size=4,
                          threads=1, device="cpu", lowpass=(4,), ensemble=False, parallel=1, seeds=(3, 4), curve=True)
    out = run_seeds(args)
    assert [p["method"] for p in out["points"]] == ["DP3", "DP3 + low-pass (f=4)", "FGO"]
    per = {s: json.loads((tmp_path / "exp" / f"seed_{s}" / "results.json").read_text()) for s in (3, 4)}
    for i, p in enumerate(out["points"]):
        jerks = [per[s]["points"][i]["jerk_mean"] for s in (3, 4)]
        assert p["jerk_mean"] == pytest.approx(np.mean(jerks)) and p["jerk_std"] == pytest.approx(np.std(jerks, ddof=1))
    seeds_used = [per[s]["evaluations"]["fgo"]["seeds"] for s in (3, 4)]
    assert seeds_used == [[3, 4], [4, 5]]
    assert "mean ± std over seeds" in (tmp_path / "exp" / "results.md").read_text()
    # the curve over seeds: at each checkpoint, the mean and std of the seeds' own curves
    for label in ("DP3", "FGO"):
        assert [p["step"] for p in out["curve"][label]] == [1, 2]
        for i, p in enumerate(out["curve"][label]):
            succ = [per[s]["curve"][label][i]["success_mean"] for s in (3, 4)]
            assert p["success_mean"] == pytest.approx(np.mean(succ)) and p["success_err"] == pytest.approx(np.std(succ, ddof=1))
    assert (tmp_path / "exp" / "success_vs_step.png").stat().st_size > 10_000


def test_bad_experiment_arguments_name_what_was_expected():
    from fgo_studio.errors import ConfigError

    with pytest.raises(ConfigError, match="--lowpass cut-off must be an integer >= 1"):
        SmoothnessArgs(lowpass=(0, 4))
    with pytest.raises(ConfigError, match="must not repeat"):
        SmoothnessArgs(seeds=(1, 1))
    with pytest.raises(ConfigError, match="episodes must be >= 1"):
        SmoothnessArgs(episodes=0)
