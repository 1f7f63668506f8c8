"""CLI: jobs list/cancel on real job folders, eval jobs, one-line errors, the bench JSON line."""

import json
import subprocess
import sys

import numpy as np
import torch

from fgo_studio.checkpoint import save_checkpoint
from fgo_studio.cli import main as cli_main
from fgo_studio.config import make_policy_config
from fgo_studio.policies import make_policy
from trainers.jobs.manager import JobManager

SLEEPER = "import signal, sys, time\nsignal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\ntime.sleep(60)"


def test_jobs_list_and_cancel_cli(tmp_path, capsys):
    jm = JobManager(tmp_path)
    jm.submit("command", {"argv": [sys.executable, "-c", SLEEPER]}, name="sleepy")
    jm.submit("command", {"argv": [sys.executable, "-c", "pass"]}, name="waiting")
    assert cli_main(["jobs", "list", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "sleepy" in out and "running" in out and "waiting" in out and "queued" in out
    assert cli_main(["jobs", "cancel", "sleepy", "--root", str(tmp_path), "--wait", "30"]) == 0
    assert "sleepy: cancelled" in capsys.readouterr().out
    assert JobManager(tmp_path).wait("waiting", timeout=30).state == "finished"  # the freed slot started it
    assert cli_main(["jobs", "cancel", "nope", "--root", str(tmp_path)]) == 2
    assert "no job 'nope'" in capsys.readouterr().err


def test_eval_job_writes_results_and_progress(tmp_path):
    torch.manual_seed(0)
    cfg = make_policy_config("dp3", {"agent_pos": (16,), "object_state": (10,)}, 10, preset="cpu-small")
    import dataclasses

    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, down_dims=(8, 16)),
                              scheduler=dataclasses.replace(cfg.scheduler, num_inference_steps=2))
    pol = make_policy(cfg)
    pol.set_normalizer_stats({"action": {"min": -np.ones(10), "max": np.ones(10)},
                              "agent_pos": {"min": -np.ones(16), "max": np.ones(16)},
                              "object_state": {"min": -np.ones(10), "max": np.ones(10)}})
    ck = save_checkpoint(tmp_path / "p.pt", pol, extra={"step": 1})
    jm = JobManager(tmp_path / "runs")
    out = tmp_path / "runs" / "res.json"
    jm.submit("eval", {"config": {"checkpoints": [str(ck)], "episodes": 2, "max_steps": 8, "out": str(out), "threads": 1}}, name="e")
    rec = jm.wait("e", timeout=120)
    assert rec.state == "finished", (tmp_path / "runs" / "e" / "worker.log").read_text()[-2000:]
    res = json.loads(out.read_text())
    assert [e["seed"] for e in res["checkpoints"][0]["episodes"]] == [0, 1]
    prog = [e["progress"] for e in jm.events("e") if e["event"] == "eval"]
    assert prog == [0.5, 1.0]


def test_train_cli_bad_dataset_is_one_line_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "train", "--dataset", str(tmp_path / "nope.zarr"),
                        "--out", str(tmp_path / "r"), "--steps", "1"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "error: no dataset at" in p.stderr and "Traceback" not in p.stderr


def test_bench_train_json_is_last_line():
    p = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "bench", "train", "--steps", "2", "--rounds", "2",
                        "--warmup", "1", "--batch-size", "4", "--eval-episodes", "0", "--threads", "1", "--json"],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.strip().splitlines()
    rec = json.loads(lines[-1])
    assert rec["bench"] == "train" and rec["dp3_samples_per_s"] > 0 and rec["fgo_samples_per_s"] > 0
    assert rec["fgo_dp3_step_ratio"] == rec["fgo_step_ms"] / rec["dp3_step_ms"]
    assert any("FGO/DP3 step-time ratio" in line for line in lines[:-1])  # the human table comes first


def test_cancel_right_after_start_counts_as_cancelled(tmp_path):
    """A SIGTERM that lands before the worker installed its handler is still a cancel, not a failure."""
    jm = JobManager(tmp_path)
    jm.submit("command", {"argv": [sys.executable, "-c", SLEEPER]}, name="early")
    rec = jm.cancel("early")  # within milliseconds of the spawn: the worker is still importing
    assert rec.cancel_requested is not None
    rec = jm.wait("early", timeout=30)
    assert rec.state == "cancelled", (rec.state, rec.error)
    again = JobManager(tmp_path).get("early")  # rediscovered from job.json after a "restart"
    assert again.state == "cancelled"


def test_bench_train_pointcloud_reference_rows():
    p = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "bench", "train", "--obs", "pointcloud", "--points", "64",
                        "--methods", "dp3", "fgo", "--reference", "--steps", "2", "--rounds", "2", "--warmup", "1", "--batch-size", "4",
                        "--eval-episodes", "0", "--threads", "1", "--json"], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    rec = json.loads(p.stdout.strip().splitlines()[-1])
    assert rec["obs"] == "pointcloud" and set(rec["step_ms"]) == {"dp3", "fgo", "dp3-ref", "fgo-ref"}
    assert rec["keep_memory"] is True and rec["threads"] == 1
    assert rec["speedup_over_reference"]["fgo"] == rec["step_ms"]["fgo-ref"] / rec["step_ms"]["fgo"]
    assert "two 64-point clouds" in p.stdout


def test_bench_train_times_every_registered_method_against_the_baseline(capsys):
    """The default --methods is every registered method (read at parse time); the flat keys follow the methods."""
    from fgo_studio import registry
    from tests._example_method import EXAMPLE
    from trainers.bench import main

    registry.register_method(EXAMPLE)
    try:
        registered = list(registry.method_names())
        assert main(["--steps", "2", "--rounds", "2", "--warmup", "1", "--batch-size", "4", "--eval-episodes", "0",
                     "--no-keep-memory", "--json"], prog="fgo-studio bench train") == 0
    finally:
        registry.unregister_method(EXAMPLE.name)
    out = capsys.readouterr().out.strip().splitlines()
    rec = json.loads(out[-1])
    ex = EXAMPLE.name
    assert registered[:2] == ["dp3", "fgo"] and registered[-1] == ex
    assert rec["methods"] == registered and rec["baseline"] == "dp3" and set(rec["step_ms"]) == set(rec["methods"])
    assert rec["ratio_vs_baseline"] == {m: rec["step_ms"][m] / rec["step_ms"]["dp3"] for m in rec["methods"]}
    assert rec[f"{ex}_dp3_step_ratio"] == rec[f"{ex}_step_ms"] / rec["dp3_step_ms"] and rec[f"{ex}_samples_per_s"] > 0
    assert rec["fgo_dp3_step_ratio"] == rec["ratio_vs_baseline"]["fgo"]
    lo, hi = rec["ratio_round_range"][ex]
    assert 0 < lo <= hi
    assert any(line.startswith("MLP head/DP3 step-time ratio") and "target" not in line for line in out)  # no cut-off
    assert any(line.startswith("FGO/DP3 step-time ratio") and "target <= 1.05" in line for line in out)
