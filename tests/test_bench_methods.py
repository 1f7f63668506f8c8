"""The benches over registered methods: ``--methods all``, ``--preset all``, a method with branches
but no branch modes (CFG) timed as it samples, and the paper's Table 4 printed beside."""

from __future__ import annotations

import json

import pytest

from fgo_studio.bench import paper, sampling
from fgo_studio.registry import method_names


def test_table4_ratios_are_the_papers_figures_over_dp3():
    assert paper.paper_ratio("dp3", "inference_ms") == 1.0
    assert paper.paper_ratio("dit", "inference_ms") == pytest.approx(17.20 / 39.49)  # 0.44×
    assert paper.paper_ratio("fgo", "inference_ms") == pytest.approx(1.12, abs=0.005)
    assert paper.paper_ratio("freqpolicy", "inference_ms") == pytest.approx(0.85, abs=0.005)
    assert paper.paper_ratio("freqpolicy", "train_gpu_h") == pytest.approx(0.74, abs=0.005)
    assert paper.paper_ratio("dit", "train_gpu_h") == pytest.approx(0.42 / 0.47)
    assert paper.paper_ratio("cfg_dp3", "inference_ms") is None and paper.paper_cell("cfg_dp3", "inference_ms") == "—"
    text = paper.beside_table({"dp3": 1.0, "fgo": 1.1, "cfg_dp3": 1.2}, "inference_ms", "per-chunk latency")
    assert "1.12× (44.22 ms)" in text and "1.00× (39.49 ms)" in text and "CFG + DP3" in text


def test_variants_follow_capabilities_not_names():
    assert sampling.variant_names("dp3") == ("dp3",)
    assert sampling.variant_names("fgo") == ("fgo_batched", "fgo_sequential", "fgo_naive")
    assert sampling.variant_names("cfg_dp3") == ("cfg_dp3",)  # branches, but always one doubled batch
    assert sampling.reference_variant("cfg_dp3") == "cfg_dp3_ref" and sampling.reference_variant("fgo") == "fgo_batched_ref"
    assert sampling.bench_methods(("all",)) == method_names() and sampling.bench_methods(("cfg_dp3",)) == ("dp3", "cfg_dp3")


def test_bench_sampling_preset_all_times_cfg_against_dp3_with_table4(monkeypatch, capsys):
    monkeypatch.setattr(sampling, "PRESETS", ("cpu-small",))  # the paper preset is too slow for a test on 2 cores
    assert sampling.main(["--preset", "all", "--methods", "cfg_dp3", "--obs", "lowdim", "--calls", "2", "--warmup", "1",
                          "--train-steps", "2", "--train-warmup", "1", "--train-batch", "4", "--json"]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out.strip().splitlines()[-1])
    assert rec["presets"] == ["cpu-small"] and rec["methods"] == ["dp3", "cfg_dp3"]
    one = rec["by_preset"]["cpu-small"]
    assert set(one["latency_ms"]) == {"dp3", "cfg_dp3"} and one["default_variant"]["cfg_dp3"] == "cfg_dp3"
    assert rec["ratio_vs_baseline"]["cpu-small"]["cfg_dp3"] == pytest.approx(
        one["latency_ms"]["cfg_dp3"] / one["latency_ms"]["dp3"], rel=1e-3)
    assert rec["train_step_ratio_vs_baseline"]["cpu-small"]["cfg_dp3"] > 0
    assert rec["paper_table4"]["inference_ms"] == {"dp3": {"value": 39.49, "ratio_vs_dp3": 1.0}}
    assert "cfg_dp3_default_mode" not in one  # no branch modes to choose from
    assert "beside paper Table 4" in cap.err and "CFG + DP3" in cap.err and "1.00× (39.49 ms)" in cap.err


def test_bench_train_methods_and_table4(capsys):
    from trainers.bench import main

    assert main(["--methods", "cfg_dp3", "--steps", "2", "--rounds", "2", "--warmup", "1", "--batch-size", "4",
                 "--eval-episodes", "0", "--no-keep-memory", "--json"], prog="fgo-studio bench train") == 0
    out = capsys.readouterr().out.strip().splitlines()
    rec = json.loads(out[-1])
    assert rec["methods"] == ["dp3", "cfg_dp3"] and rec["ratio_vs_baseline"]["cfg_dp3"] > 0
    assert rec["paper_table4"]["train_gpu_h"] == {"dp3": {"value": 0.47, "ratio_vs_dp3": 1.0}}
    assert any("beside paper Table 4" in line for line in out) and any("1.00× (0.47 GPU-h)" in line for line in out)
