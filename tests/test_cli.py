"""The fgo-studio front door: command listing, unknown commands, clean errors, bench sampling."""

import json
import os
import subprocess
import sys

import pytest

EXE = [sys.executable, "-m", "fgo_studio.cli"]


def _run(*args, timeout=300):
    return subprocess.run([*EXE, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_help_lists_every_registered_command():
    r = _run("--help")
    assert r.returncode == 0
    for cmd in ("bench sampling", "bench sim", "bench train", "generate", "dataset info", "train", "eval", "jobs list"):
        assert f"fgo-studio {cmd}" in r.stdout
    group = _run("bench")
    assert group.returncode == 0 and "fgo-studio bench sampling" in group.stdout and "fgo-studio train" not in group.stdout


def test_unknown_command_is_a_clear_error():
    r = _run("frobnicate")
    assert r.returncode == 2 and "unknown command 'frobnicate'" in r.stderr and "Traceback" not in r.stderr


def test_bench_sampling_prints_table_and_json():
    r = _run("bench", "sampling", "--obs", "lowdim", "--methods", "dp3", "fgo", "--calls", "2", "--warmup", "1",
             "--train-steps", "3", "--train-warmup", "1", "--train-batch", "4", "--reference", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout.strip().splitlines()[-1])
    assert data["preset"] == "cpu-small" and data["obs"] == "lowdim"
    assert set(data["latency_ms"]) == {"dp3", "fgo_batched", "fgo_sequential", "fgo_naive", "dp3_ref", "fgo_batched_ref"}
    assert data["folded_conv_speedup"] == pytest.approx(
        data["latency_ms"]["fgo_batched_ref"] / data["latency_ms"]["fgo_batched"], rel=1e-3)
    assert data["ref_fgo_over_dp3"] == pytest.approx(
        data["latency_ms"]["fgo_batched_ref"] / data["latency_ms"]["dp3_ref"], rel=1e-3)
    assert all(v > 0 for v in data["latency_ms"].values())
    assert data["fgo_default_mode"] in ("fgo_batched", "fgo_sequential")
    assert data["fgo_over_dp3_sampling"] == pytest.approx(
        data["latency_ms"][data["fgo_default_mode"]] / data["latency_ms"]["dp3"], rel=1e-3)
    assert 0 < data["frequency_ops_share"] < 1
    assert "ms/chunk" in r.stderr  # the human table goes to stderr with --json
    auto = data["fgo_auto"]  # what 'auto' measured, and the mode it reports
    assert "fgo_" + auto["mode"] == data["fgo_default_mode"] and auto["measurements"] == 1
    assert auto["batched_ms"] > 0 and auto["sequential_ms"] > 0
    assert f"branch mode 'auto' chose {auto['mode']}" in r.stderr
    # the generic entries, by method, against the baseline of the same run; the flat keys derive from them
    assert data["methods"] == ["dp3", "fgo"] and data["baseline"] == "dp3"
    assert data["ratio_vs_baseline"] == {"dp3": 1.0, "fgo": data["fgo_over_dp3_sampling"]}
    assert data["default_variant"] == {"dp3": "dp3", "fgo": data["fgo_default_mode"]}
    assert data["fgo_naive_over_dp3"] == data["latency_vs_baseline"]["fgo_naive"]
    assert data["folded_conv_speedup_dp3"] == data["folded_conv_speedup_by_method"]["dp3"]
    # the training step: median of the paired per-step ratios, with the repetitions and the p25-p75
    assert data["train_steps"] == 3 and data["train_warmup"] == 1
    assert data["fgo_over_dp3_train_step"] == data["train_step_ratio_vs_baseline"]["fgo"] > 0
    lo, hi = data["train_step_ratio_p25_p75"]["fgo"]
    assert lo <= data["fgo_over_dp3_train_step"] <= hi
    ci_lo, ci_hi = data["train_step_ratio_ci95"]["fgo"]
    assert ci_lo <= data["fgo_over_dp3_train_step"] <= ci_hi and data["train_step_cpu_ratio_vs_baseline"]["fgo"] > 0
    assert "FGO/DP3 = " in r.stderr and "median of 3 paired steps, p25–p75" in r.stderr and "95% CI of the median" in r.stderr


@pytest.fixture
def example_method():
    """The example method of tests/_example_method.py, registered for the test (in-process)."""
    from fgo_studio import registry
    from tests._example_method import EXAMPLE

    registry.register_method(EXAMPLE)
    try:
        yield EXAMPLE.name
    finally:
        registry.unregister_method(EXAMPLE.name)


def test_bench_sampling_times_any_registered_method_against_the_baseline(example_method, capsys):
    """--methods takes any registered method; the baseline is added, the branch rows follow capabilities."""
    from fgo_studio.bench.sampling import main

    assert main(["--obs", "lowdim", "--methods", example_method, "--calls", "1", "--warmup", "0", "--train-steps", "2",
                 "--train-warmup", "0", "--train-batch", "2", "--reference", "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out.strip().splitlines()[-1])
    assert data["methods"] == ["dp3", example_method]
    assert set(data["latency_ms"]) == {"dp3", example_method, "dp3_ref", f"{example_method}_ref"}  # no branches: one row
    assert set(data["ratio_vs_baseline"]) == {"dp3", example_method} and data["auto"] == {}
    assert data[f"{example_method}_over_dp3_sampling"] == data["ratio_vs_baseline"][example_method]
    assert data[f"{example_method}_over_dp3_train_step"] == data["train_step_ratio_vs_baseline"][example_method]
    assert "fgo_over_dp3_sampling" not in data and "frequency_ops_share" not in data  # no cut-off: no frequency ops
    assert "MLP head/DP3 = " in out.err and "branch mode" not in out.err


def test_bench_default_methods_are_read_from_the_registry_at_parse_time(example_method):
    import tyro

    from fgo_studio.bench.sampling import BenchSamplingConfig
    from trainers.bench import BenchTrainArgs
    from viewers.bench.viewer import BenchViewerArgs

    from fgo_studio.bench.sampling import bench_methods
    from fgo_studio.registry import method_names

    assert method_names()[:2] == ("dp3", "fgo") and method_names()[-1] == example_method
    for cls in (BenchSamplingConfig, BenchTrainArgs, BenchViewerArgs):
        assert tyro.cli(cls, args=[]).methods == method_names()
        assert tyro.cli(cls, args=["--methods", "fgo"]).methods == ("fgo",)
    for cls in (BenchSamplingConfig, BenchTrainArgs):  # --methods all: every registered method, the baseline first
        assert bench_methods(tyro.cli(cls, args=["--methods", "all"]).methods) == method_names()
        assert tyro.cli(cls, args=["--preset", "all"]).preset == "all"


def test_bench_viewer_trace_times_of_any_registered_method(example_method):
    from viewers.bench.viewer import trace_times

    t = trace_times("cpu-small", 1, [example_method, "fgo"])
    assert list(t["seconds"]) == ["dp3", example_method, "fgo"]  # the baseline first, added
    assert t["ratio_vs_baseline"]["dp3"] == 1.0 and t[f"{example_method}_s"] == t["seconds"][example_method] > 0
    assert t["dp3_evals"] == t["evals"]["dp3"] and t["fgo_s"] > 0


def test_bench_sampling_bad_device_is_clear():
    r = _run("bench", "sampling", "--device", "cuda", "--calls", "1")
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA present: the error path does not apply")
    assert r.returncode == 2 and "torch.cuda.is_available() is False" in r.stderr and "Traceback" not in r.stderr


def test_commands_keep_robosuite_start_up_warnings_off_the_terminal(tmp_path):
    """robosuite warns about 20 lines per environment built (controller parts a Panda lacks,
    optional packages); ``generate`` shows none of them, ``FGO_STUDIO_VERBOSE=1`` lets them through."""
    import os
    import subprocess
    import sys

    def run(verbose: bool) -> str:
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
        env.pop("FGO_STUDIO_VERBOSE", None)
        if verbose:
            env["FGO_STUDIO_VERBOSE"] = "1"
        r = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "generate", "--task", "lift", "--episodes", "1", "--obs", "none",
                            "--out", str(tmp_path / f"d{int(verbose)}.zarr")], capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout + r.stderr

    assert "[robosuite" not in run(False)
    assert run(True).count("[robosuite WARNING]") >= 5
