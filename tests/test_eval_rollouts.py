"""Evaluation on the real Lift simulator: deterministic for fixed seeds, same seeds for all checkpoints."""

import json

import numpy as np
import pytest
import torch

from fgo_studio.checkpoint import save_checkpoint
from fgo_studio.cli import main as cli_main
from fgo_studio.config import make_policy_config
from fgo_studio.policies import make_policy
from trainers.evaluate.runner import EvalConfig, run_eval
from trainers.run_folder import read_events

SHAPES = {"agent_pos": (16,), "object_state": (10,)}


def make_ckpt(path, policy_name, seed):
    torch.manual_seed(seed)
    cfg = make_policy_config(policy_name, SHAPES, 10, preset="cpu-small", n_action_steps=8)
    import dataclasses

    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, down_dims=(16, 32)),
                              scheduler=dataclasses.replace(cfg.scheduler, num_inference_steps=2))
    pol = make_policy(cfg)
    home = np.array([-0.1, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0])
    pol.set_normalizer_stats({
        "action": {"min": home - 0.05, "max": home + 0.05},
        **{k: {"min": -np.ones(s[0]), "max": np.ones(s[0])} for k, s in SHAPES.items()},
    })
    (path.parent / "events.jsonl").parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, pol, extra={"step": 7})
    return str(path)


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    (d / "a" / "checkpoints").mkdir(parents=True)
    (d / "a" / "events.jsonl").write_text("")
    return [make_ckpt(d / "a" / "checkpoints" / "latest.pt", "fgo", 0), make_ckpt(d / "b.pt", "dp3", 1)]


def strip_latency(res):
    return [[{k: v for k, v in e.items() if k != "latency_ms"} for e in c["episodes"]] for c in res["checkpoints"]]


def test_eval_is_deterministic_and_uses_same_seeds(ckpts, tmp_path):
    cfg = EvalConfig(checkpoints=tuple(ckpts), episodes=2, seed=5, max_steps=20, out=str(tmp_path / "r1.json"), threads=1)
    r1 = run_eval(cfg, progress=False)
    r2 = run_eval(EvalConfig(**{**cfg.__dict__, "out": str(tmp_path / "r2.json")}), progress=False)
    assert strip_latency(r1) == strip_latency(r2)
    assert r1["seeds"] == [5, 6] and r1["task"] == "lift" and r1["obs_mode"] == "lowdim"
    for c in r1["checkpoints"]:
        assert [e["seed"] for e in c["episodes"]] == [5, 6]
        for e in c["episodes"]:
            assert e["length"] == 20 and not e["success"]  # an untrained policy does not lift the cube
            assert e["n_plans"] == 3  # ceil(20 / 8) chunks
            assert e["atv"] > 0 and np.isfinite(e["jerk_rms"]) and e["jerk_rms"] > 0 and e["latency_ms"] > 0
        agg = c["aggregate"]
        assert agg["success_rate"]["mean"] == 0.0 and agg["atv"]["n"] == 2
        assert agg["atv"]["mean"] == pytest.approx(np.mean([e["atv"] for e in c["episodes"]]))
    # the two checkpoints differ, and another seed gives another rollout
    assert strip_latency(r1)[0] != strip_latency(r1)[1]
    r3 = run_eval(EvalConfig(**{**cfg.__dict__, "seed": 9, "checkpoints": (ckpts[0],), "out": str(tmp_path / "r3.json")}), progress=False)
    assert r3["checkpoints"][0]["episodes"][0]["atv"] != r1["checkpoints"][0]["episodes"][0]["atv"]
    on_disk = json.loads((tmp_path / "r1.json").read_text())
    assert strip_latency(on_disk) == strip_latency(r1)
    # an "eval" event reached the run folder of the checkpoint that has one
    [ev] = [e for e in read_events(ckpts[0].replace("checkpoints/latest.pt", "events.jsonl"), "eval")][:1]
    assert ev["step"] == 7 and ev["aggregate"]["success_rate"]["n"] == 2


def test_baselines_change_executed_actions(ckpts, tmp_path):
    base = dict(checkpoints=(ckpts[0],), episodes=1, seed=0, max_steps=16, threads=1)
    plain = run_eval(EvalConfig(**base, out=str(tmp_path / "p.json")), progress=False)
    lp = run_eval(EvalConfig(**base, baseline="lowpass4", out=str(tmp_path / "l.json")), progress=False)
    ens = run_eval(EvalConfig(**{**base, "max_steps": 4}, baseline="ensemble", out=str(tmp_path / "e.json")), progress=False)
    e_plain, e_lp = plain["checkpoints"][0]["episodes"][0], lp["checkpoints"][0]["episodes"][0]
    assert e_lp["atv"] < e_plain["atv"]  # the low-pass smooths the executed commands
    assert ens["checkpoints"][0]["episodes"][0]["n_plans"] == 4  # re-plans every step


def test_cli_bad_checkpoint_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    rc = cli_main(["eval", str(bad), "--episodes", "1", "--out", str(tmp_path / "x.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot read checkpoint" in err and "Traceback" not in err
    rc = cli_main(["eval", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "not found" in capsys.readouterr().err
