"""Batched evaluation (several Lift simulators, one policy call per tick) plays the same episodes as
the one-at-a-time path: same seeds, metrics and stored rollouts, for every controller."""

import dataclasses

import numpy as np
import pytest
import torch

from fgo_studio.checkpoint import save_checkpoint
from fgo_studio.config import make_policy_config
from fgo_studio.policies import make_policy
from trainers.evaluate.runner import EvalConfig, load_rollout, run_eval

SHAPES = {"agent_pos": (16,), "object_state": (10,)}


def _ckpt(path, method, seed):
    torch.manual_seed(seed)
    cfg = make_policy_config(method, SHAPES, 10, preset="cpu-small", n_action_steps=8)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, down_dims=(16, 32)),
                              scheduler=dataclasses.replace(cfg.scheduler, num_inference_steps=2))
    pol = make_policy(cfg)
    home = np.array([-0.1, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0])
    pol.set_normalizer_stats({"action": {"min": home - 0.05, "max": home + 0.05},
                              **{k: {"min": -np.ones(s[0]), "max": np.ones(s[0])} for k, s in SHAPES.items()}})
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, pol, extra={"step": 1})
    return str(path)


@pytest.fixture(scope="module")
def envs():
    from fgo_studio.data.render import dataset_spec
    from fgo_studio.data.sim_env import make_dataset_env

    made = [make_dataset_env(dataset_spec("lift", None), obs_mode="lowdim") for _ in range(3)]
    yield made
    for e in made:
        e.close()


@pytest.mark.parametrize("method,baseline", [("fgo", "none"), ("dp3", "lowpass4"), ("dp3", "ensemble")])
def test_batched_evaluation_plays_the_unbatched_episodes(tmp_path, envs, method, baseline):
    from fgo_studio.checkpoint import load_checkpoint
    from trainers.evaluate.batched import evaluate_policy_batched
    from trainers.evaluate.runner import evaluate_policy

    torch.set_num_threads(1)
    policy = load_checkpoint(_ckpt(tmp_path / "ck.pt", method, 3)).policy
    seeds = [11, 12, 13, 14]
    with torch.no_grad():
        a = evaluate_policy(policy, envs[0], seeds, baseline, 18, rollout_dir=tmp_path / "one", rollout_rel="r/")
        b = evaluate_policy_batched(policy, envs, seeds, baseline, 18, rollout_dir=tmp_path / "many", rollout_rel="r/")
    assert [e["seed"] for e in b] == seeds  # 3 simulators, 4 seeds: one slot plays a second episode
    for x, y in zip(a, b):
        assert (x["seed"], x["success"], x["length"], x["n_plans"], x["rollout"]) == (y["seed"], y["success"], y["length"],
                                                                                    y["n_plans"], y["rollout"])
        assert y["atv"] == pytest.approx(x["atv"], rel=1e-5) and y["jerk_rms"] == pytest.approx(x["jerk_rms"], rel=1e-5)
        name = x["rollout"][len("r/"):]
        ra, rb = load_rollout(tmp_path / "one" / name), load_rollout(tmp_path / "many" / name)
        assert set(ra) == set(rb)
        for k in ra:
            np.testing.assert_allclose(rb[k], ra[k], rtol=1e-5, atol=1e-6, err_msg=k)
    assert a[0]["n_plans"] == (18 if baseline == "ensemble" else 3)  # ensembling re-plans every step
    assert len({round(e["jerk_rms"], 6) for e in a}) == len(seeds)  # the seeds give different episodes


def test_run_eval_with_batch_envs_writes_the_same_results(tmp_path):
    ck = _ckpt(tmp_path / "ck.pt", "fgo", 5)
    common = dict(checkpoints=(ck,), episodes=3, seed=2, max_steps=9, threads=1, task="lift")
    one = run_eval(EvalConfig(out=str(tmp_path / "one.json"), **common), progress=False)
    two = run_eval(EvalConfig(out=str(tmp_path / "two.json"), batch_envs=2, **common), progress=False)
    strip = [[{k: v for k, v in e.items() if k not in ("latency_ms", "atv", "jerk_rms")} for e in r["checkpoints"][0]["episodes"]]
             for r in (one, two)]
    assert strip[0] == strip[1] and [e["seed"] for e in two["checkpoints"][0]["episodes"]] == [2, 3, 4]
    for x, y in zip(one["checkpoints"][0]["episodes"], two["checkpoints"][0]["episodes"]):
        assert y["jerk_rms"] == pytest.approx(x["jerk_rms"], rel=1e-5)


def test_batch_envs_must_be_positive(tmp_path):
    from fgo_studio.errors import ConfigError

    with pytest.raises(ConfigError, match="batch_envs must be >= 1"):
        EvalConfig(checkpoints=("x.pt",), batch_envs=0)
