"""CFG + DP3 (issue #22): the guidance rule step by step against a loop written from the formula,
w = 1 / w = 0 against the plain conditional / unconditional models, the null-condition rate in
training, settings checks, and a train → resume → checkpoint round trip."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from _policy_helpers import tiny_batch, tiny_obs, tiny_policy
from fgo_studio.errors import ConfigError
from fgo_studio.methods import parse_settings
from fgo_studio.methods.cfg_dp3 import CFGSettings
from fgo_studio.networks.conditional_unet1d import batch_folded_conv
from fgo_studio.policies import make_scheduler
from fgo_studio.policies.cfg_dp3 import CFGDP3Policy
from fgo_studio.policies.dp3 import DP3Policy
from fgo_studio.registry import get_method


def cfg_policy(w: float = 1.5, p: float = 0.2, seed: int = 0) -> CFGDP3Policy:
    """A tiny CFG policy whose null condition is far from any observation feature (so u ≠ c)."""
    pol = tiny_policy("cfg_dp3", seed=seed, settings=CFGSettings(guidance_weight=w, p_uncond=p)).eval()
    with torch.no_grad():
        pol.null_cond.copy_(torch.randn(pol.null_cond.shape, generator=torch.Generator().manual_seed(9)) * 3)
    return pol


@torch.no_grad()
def naive_cfg(policy, obs, noise, w: float):
    """Classifier-free guidance written from the formula: at every step two separate passes,
    c = model(x, t, O) and u = model(x, t, ∅), then x̂0 = u + w·(c − u) to a fresh DDIM scheduler.
    Returns the per-step (u, c, blend) and the final chunk (action units)."""
    cfg = policy.cfg
    sched = make_scheduler(cfg)
    sched.set_timesteps(cfg.scheduler.num_inference_steps)
    cond = policy.encode_obs(obs)
    null = policy.null_cond[None].expand_as(cond)
    x, steps = noise.clone(), []
    for t in [int(t) for t in sched.timesteps]:
        tt = torch.full((x.shape[0],), t, dtype=torch.long)
        c = policy.unet(x, tt, cond, None)
        u = policy.unet(x, tt, null, None)
        blend = u + w * (c - u)
        steps.append((u, c, blend))
        x = sched.step(blend, t, x).prev_sample
    return steps, policy.normalizer.unnormalize("action", x)


def test_registry_entry_and_settings():
    info = get_method("cfg_dp3")
    assert info.has_branches and not info.uses_cutoff and info.branch_labels == ("uncond", "cond")
    assert CFGSettings() == CFGSettings(guidance_weight=1.5, p_uncond=0.2) == CFGSettings.for_preset("paper")
    assert parse_settings("cfg_dp3", ["guidance_weight=2", "p_uncond=0.3"]) == CFGSettings(2.0, 0.3)
    for bad, msg in ((["guidance_weight=abc"], "must be a number"), (["guidance_weight=-1"], ">= 0"),
                     (["p_uncond=1.5"], r"\[0, 1\]"), (["p_uncond=0"], "never trains the null condition"),
                     (["w=2"], "no setting 'w'")):
        with pytest.raises(ConfigError, match=msg):
            parse_settings("cfg_dp3", bad)
    assert parse_settings("cfg_dp3", ["p_uncond=0", "guidance_weight=1"]).p_uncond == 0.0  # no guidance: fine


def test_guided_sampling_equals_the_formula_step_by_step():
    w = 1.5
    pol = cfg_policy(w)
    obs = tiny_obs(2)
    noise = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(1))
    res = pol.predict_action(obs, initial_noise=noise, trace=True)
    naive, final = naive_cfg(pol, obs, noise, w)
    tr = res.trace
    assert tr.branch_labels == ("uncond", "cond") and len(tr.steps) == len(naive) == pol.cfg.scheduler.num_inference_steps
    for s, (u, c, blend) in zip(tr.steps, naive):
        np.testing.assert_allclose(s.output_base, u.numpy(), atol=1e-5)  # uncond
        np.testing.assert_allclose(s.output_fine, c.numpy(), atol=1e-5)  # cond
        np.testing.assert_allclose(s.output, blend.numpy(), atol=1e-5)
        # the trace contract: output = (1 − weight)·base + weight·fine with weight = w
        assert s.weight == w and s.cutoff == 16 and s.evaluated == ("base", "fine")
        np.testing.assert_allclose(s.output, (1 - w) * s.output_base + w * s.output_fine, atol=1e-5)
        # Pearce et al.'s form of the same rule: (1 + w')·c − w'·u with w' = w − 1 = 0.5
        np.testing.assert_allclose(s.output, (1 + 0.5) * s.output_fine - 0.5 * s.output_base, atol=1e-5)
        np.testing.assert_array_equal(s.sample_base, s.sample)  # both branches see x_t itself
        assert np.abs(s.output_fine - s.output_base).max() > 1e-3  # u ≠ c, so the checks above can fail
    torch.testing.assert_close(res.action_pred, final, atol=1e-5, rtol=0)
    assert tr.n_network_evaluations == 2 * len(tr.steps)


def test_one_doubled_batch_per_step():
    pol = cfg_policy(1.5)
    rows = []
    pol.unet.register_forward_pre_hook(lambda m, args: rows.append(args[0].shape[0]))
    pol.predict_action(tiny_obs(3), generator=torch.Generator().manual_seed(0))
    assert rows == [6] * pol.cfg.scheduler.num_inference_steps  # 2B rows, one pass per step


@torch.no_grad()
def test_w_one_is_the_plain_conditional_model_exactly():
    pol = cfg_policy(w=1.0)
    dp3 = tiny_policy("dp3").eval()
    missing, unexpected = dp3.load_state_dict(pol.state_dict(), strict=False)
    assert unexpected == ["null_cond"] and not missing
    obs = tiny_obs(2)
    noise = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(2))
    a = pol.predict_action(obs, initial_noise=noise, trace=True)
    b = DP3Policy.predict_action(dp3, obs, initial_noise=noise)
    torch.testing.assert_close(a.action_pred, b.action_pred, atol=0, rtol=0)  # the same numbers
    assert all(s.evaluated == ("fine",) for s in a.trace.steps)  # conditional only, one pass per step
    # with w = 1.5 the result moves (the comparison above can fail)
    g = cfg_policy(w=1.5).predict_action(obs, initial_noise=noise).action_pred
    assert (g - b.action_pred).abs().max() > 1e-3


@torch.no_grad()
def test_w_zero_is_the_unconditional_model_exactly():
    pol = cfg_policy(w=0.0)
    obs = tiny_obs(2)
    noise = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(4))
    res = pol.predict_action(obs, initial_noise=noise, trace=True)
    # the unconditional model: ∅ in place of the observation at every step, same kernels as sampling
    cfg = pol.cfg
    sched = make_scheduler(cfg)
    sched.set_timesteps(cfg.scheduler.num_inference_steps)
    x = noise.clone()
    with batch_folded_conv(pol._folds(2)):
        for t in [int(t) for t in sched.timesteps]:
            x = sched.step(pol.unet(x, torch.full((2,), t), pol.null_cond[None].expand(2, -1), None), t, x).prev_sample
    torch.testing.assert_close(res.action_pred, pol.normalizer.unnormalize("action", x), atol=0, rtol=0)
    assert all(s.evaluated == ("base",) for s in res.trace.steps)
    # ...and it ignores the observation
    other = pol.predict_action(tiny_obs(2, seed=5), initial_noise=noise).action_pred
    torch.testing.assert_close(other, res.action_pred, atol=0, rtol=0)


def _null_rows_seen_in_training(p_uncond: float, batch: int = 1000, seed: int = 0) -> tuple[float, torch.Tensor]:
    """Fraction of rows of one training batch that reach the network with the null condition,
    seen at the network's input by compute_loss itself, and the null condition's gradient."""
    pol = cfg_policy(p=p_uncond, w=1.5 if p_uncond > 0 else 1.0).train()
    seen = []
    pol.unet.register_forward_pre_hook(lambda m, args: seen.append(args[2].detach().clone()))
    loss = pol.compute_loss(tiny_batch(batch), generator=torch.Generator().manual_seed(seed))
    loss.backward()
    (cond,) = seen
    is_null = (cond == pol.null_cond.detach()[None]).all(dim=1)
    return float(is_null.float().mean()), pol.null_cond.grad


def test_null_condition_is_used_at_the_stated_rate_in_training():
    rate, grad = _null_rows_seen_in_training(0.2)
    assert abs(rate - 0.2) < 0.04  # 1000 rows: sd of the rate 0.013
    assert grad is not None and grad.abs().sum() > 0  # ∅ is learned through the replaced rows
    rate5, _ = _null_rows_seen_in_training(0.5)
    assert abs(rate5 - 0.5) < 0.05 and rate5 != rate  # the rate follows the setting
    assert _null_rows_seen_in_training(0.0, batch=200)[0] == 0.0


def test_train_resume_and_checkpoint_round_trip(tmp_path):
    from fgo_studio.checkpoint import load_checkpoint, read_checkpoint
    from trainers.synthetic import make_synthetic_store
    from trainers.train.config import TrainConfig
    from trainers.train.loop import train

    ds = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=0)

    def tiny(out, **kw):
        base = dict(dataset=ds, out=str(out), policy="cfg_dp3", steps=6, batch_size=4, down_dims=(16, 32),
                    num_inference_steps=3, val_every=0, ckpt_every=3, log_every=1, warmup_steps=1, seed=1,
                    device="cpu", threads=1, settings=("guidance_weight=2.0", "p_uncond=0.5"))
        return TrainConfig(**{**base, **kw})

    full = train(tiny(tmp_path / "full"), progress=False)
    part = train(tiny(tmp_path / "part"), stop_at=3, progress=False)
    assert part.status == "stopped" and part.step == 3
    res = train(tiny(tmp_path / "part", resume=True), progress=False)
    assert full.status == res.status == "finished" and res.step == 6
    a, b = read_checkpoint(full.latest), read_checkpoint(res.latest)
    torch.testing.assert_close(a["state_dict"]["null_cond"], b["state_dict"]["null_cond"], atol=1e-6, rtol=1e-5)
    ck = load_checkpoint(res.latest)
    assert isinstance(ck.policy, CFGDP3Policy) and ck.config.policy == "cfg_dp3"
    assert ck.config.settings == CFGSettings(guidance_weight=2.0, p_uncond=0.5)
    assert dataclasses.asdict(ck.config.settings) == {"guidance_weight": 2.0, "p_uncond": 0.5}
    # the null condition moved in training and travels in the checkpoint (EMA weights)
    torch.testing.assert_close(ck.policy.null_cond.detach(), b["ema_state_dict"]["null_cond"])
    assert ck.policy.null_cond.abs().sum() > 0
    obs = {k: np.zeros((1, ck.config.n_obs_steps, *s), np.float32) for k, s in ck.config.obs_shape_dict.items()}
    tr = ck.policy.predict_action(obs, generator=torch.Generator().manual_seed(0), trace=True).trace
    assert [s.weight for s in tr.steps] == [2.0] * 3 and tr.n_network_evaluations == 6
