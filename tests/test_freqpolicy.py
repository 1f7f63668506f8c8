"""FreqPolicy: its ladder and masking schedule, a sampler run against a known head computed by
hand, uniform training cut-offs, a one-batch overfit, and the CLI train/resume/checkpoint round trip."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
import torch
from scipy import stats
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.errors import ConfigError
from fgo_studio.frequency import low_pass
from fgo_studio.methods import parse_settings
from fgo_studio.methods.freqpolicy import FreqPolicySettings, default_ladder, masked_counts
from fgo_studio.policies import make_policy
from fgo_studio.policies.freqpolicy import FreqPolicy, truncated_normal
from tests._policy_helpers import tiny_batch, tiny_config, tiny_obs, tiny_stats

TINY = FreqPolicySettings(mae_width=32, mae_heads=2, encoder_depth=1, decoder_depth=1, head_width=32, head_depth=1)


def tiny_freq(seed: int = 0, **settings) -> FreqPolicy:
    torch.manual_seed(seed)
    p = make_policy(tiny_config("freqpolicy", settings=dataclasses.replace(TINY, **settings)))
    p.set_normalizer_stats(tiny_stats())
    return p


def test_ladder_and_masking_schedule_are_the_authors():
    assert default_ladder(16, 4) == (0, 5, 10, 16)
    assert masked_counts(16, 4) == (14, 11, 6, 0)
    assert default_ladder(8, 4) == (0, 5, 6, 8)  # core[1] = 2 < 5: respaced from 5, as mae.py
    assert default_ladder(16, 1) == (0,) and masked_counts(16, 1) == (0,)
    assert masked_counts(10, 3) == (8, 5, 0)
    p = tiny_freq()
    assert p.core == (0, 5, 10, 16) and p.n_masked == (14, 11, 6, 0)
    assert FreqPolicySettings.for_preset("paper") == FreqPolicySettings()
    assert FreqPolicySettings().mae_width == 512 and FreqPolicySettings().head_width == 1024
    assert not FreqPolicySettings().use_loss_weight  # the authors switch the paper's loss weight off
    st = parse_settings("freqpolicy", ["core=0,4,8,16", "use_loss_weight=true"], base=TINY)
    assert st.core == (0, 4, 8, 16) and st.use_loss_weight
    with pytest.raises(ConfigError, match="core must have num_iter = 4 rungs"):
        FreqPolicySettings(core=(0, 8, 16))
    with pytest.raises(ConfigError, match="start at 0 and never decrease"):
        FreqPolicySettings(core=(0, 9, 5, 16))
    with pytest.raises(ConfigError, match="<= horizon = 16"):
        tiny_config("freqpolicy", settings=dataclasses.replace(TINY, core=(0, 5, 10, 17)))
    with pytest.raises(ConfigError, match="no setting 'width'"):
        parse_settings("freqpolicy", ["width=3"])
    cfg = tiny_config("freqpolicy", settings=TINY)
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg


class PassThroughMAE(nn.Module):
    """A stand-in MAE: z = the tokens it is given (B, N, Da); records each call's inputs."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def forward(self, x, obs, c, mask):
        self.calls.append((x.clone(), c.clone(), mask.clone()))
        return x.clone()


def known(c: int, n: int, d: int) -> torch.Tensor:
    """(N, Da) the known head's addition at cut-off c."""
    t = torch.arange(n, dtype=torch.float32)[:, None]
    return torch.cos(0.3 * (c + 1) * (t + 1) + torch.arange(d)[None]) * (1 + c / 16)


def test_sampler_with_a_known_head_gives_the_chunk_computed_by_hand():
    p = tiny_freq()
    p.unet.mae = PassThroughMAE()
    b, n, d = 2, 16, 4
    # the head returns z + g(c) per token (ignoring its noise): the ladder is then exact arithmetic
    def head(net, noise, z, c, generator, steps=None):  # records a start and its result as two inner steps
        out = z + known(int(c[0]), n, d).repeat(b, 1)
        if steps is not None:
            steps += [noise, out]
        return out

    p.diffusion.sample = head
    out = p.predict_action(tiny_obs(b), generator=torch.Generator().manual_seed(7), trace=True)

    g = torch.Generator().manual_seed(7)  # the documented draw order: x_T, then the token order
    torch.randn(b, n, d, generator=g)
    orders = torch.argsort(torch.rand(b, n, generator=g), dim=1)
    tokens, mask = torch.zeros(b, n, d), torch.ones(b, n, dtype=torch.bool)
    core, left = (0, 5, 10, 16), (14, 11, 6, 0)
    for s in range(4):
        x_in, c_in, m_in = p.unet.mae.calls[s]
        torch.testing.assert_close(x_in, tokens)
        assert (c_in == core[s]).all() and torch.equal(m_in, mask)
        sampled = tokens + known(core[s], n, d)
        handed = low_pass(sampled, core[s + 1]) if s < 3 else sampled
        nxt_mask = torch.zeros(b, n, dtype=torch.bool)
        for r in range(b):
            nxt_mask[r, orders[r, :left[s]]] = True
        step = out.trace.steps[s]
        assert step.cutoff == core[s] and step.timestep == s and step.weight == 1.0 and step.evaluated == ("fine",)
        np.testing.assert_allclose(step.sample, tokens.numpy(), atol=1e-6)
        np.testing.assert_allclose(step.output, sampled.numpy(), atol=1e-5)
        np.testing.assert_allclose(step.pred_original, handed.numpy(), atol=1e-5)
        np.testing.assert_array_equal(step.extras["masked"], mask[0].numpy())
        np.testing.assert_array_equal(step.extras["filled"], (mask[0] & ~nxt_mask[0]).numpy())
        assert step.extras["head_steps"].shape == (2, n, d)  # batch row 0 of the head's B·N tokens
        np.testing.assert_array_equal(step.extras["head_steps"][1], step.output[0])
        if s == 0:
            np.testing.assert_array_equal(step.extras["head_steps"][0], out.trace.initial_noise[0])
        assert int(mask[0].sum()) == (16 if s == 0 else left[s - 1])
        tokens = torch.where(nxt_mask[..., None], 0.0, handed)
        mask = nxt_mask
    assert not mask.any()
    np.testing.assert_allclose(out.trace.final_normalized, tokens.numpy(), atol=1e-5)
    want = p.normalizer.unnormalize("action", tokens)
    torch.testing.assert_close(out.action_pred, want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.action, want[:, 1:9], atol=1e-5, rtol=1e-5)


def test_real_sampler_shapes_seeding_and_trace():
    p = tiny_freq().eval()
    obs = tiny_obs(3)
    a = p.predict_action(obs, generator=torch.Generator().manual_seed(0))
    b = p.predict_action(obs, generator=torch.Generator().manual_seed(0), trace=True)
    c = p.predict_action(obs, generator=torch.Generator().manual_seed(1))
    assert a.action.shape == (3, 8, 4) and a.action_pred.shape == (3, 16, 4) and torch.isfinite(a.action_pred).all()
    torch.testing.assert_close(a.action_pred, b.action_pred)  # tracing does not change the result
    assert not torch.allclose(a.action_pred, c.action_pred)
    tr = b.trace
    assert tr.cutoffs == [0, 5, 10, 16] and tr.timesteps == [0, 1, 2, 3] and tr.n_network_evaluations == 4
    assert [int(s.extras["filled"].sum()) for s in tr.steps] == [2, 3, 5, 6]
    assert tr.steps[0].sample.shape == (3, 16, 4) and not tr.steps[0].sample.any()  # all masked at the start
    torch.testing.assert_close(torch.as_tensor(tr.final_action), b.action_pred)
    x_T = torch.randn(3, 16, 4, generator=torch.Generator().manual_seed(0))
    e = p.predict_action(obs, generator=torch.Generator().manual_seed(5), initial_noise=x_T, trace=True)
    np.testing.assert_array_equal(e.trace.initial_noise, x_T.numpy())
    assert p.diffusion.timesteps() == [900, 800, 700, 600, 500, 400, 300, 200, 100, 0]
    ddim = tiny_freq(head_sampler="ddim").eval()
    d1 = ddim.predict_action(obs, generator=torch.Generator().manual_seed(0)).action_pred
    assert torch.isfinite(d1).all() and d1.shape == (3, 16, 4)


def test_the_trace_records_the_heads_inner_steps_and_the_plain_path_records_none():
    p = tiny_freq().eval()
    obs = tiny_obs(2)
    calls = []
    sample = p.diffusion.sample

    def spy(*args, steps=None, **kw):
        calls.append(steps)
        return sample(*args, steps=steps, **kw)

    p.diffusion.sample = spy
    plain = p.predict_action(obs, generator=torch.Generator().manual_seed(4))
    assert len(calls) == 4 and all(c is None for c in calls)  # trace=False: nothing is kept
    traced = p.predict_action(obs, generator=torch.Generator().manual_seed(4), trace=True)
    assert torch.equal(plain.action_pred, traced.action_pred)  # bit for bit
    tr, core = traced.trace, (0, 5, 10, 16)
    for s, step in enumerate(tr.steps):
        h = step.extras["head_steps"]
        assert h.shape == (10, 16, 4) and h.dtype == np.float32
        assert list(step.extras["head_timesteps"]) == [900, 800, 700, 600, 500, 400, 300, 200, 100, 0]
        np.testing.assert_array_equal(h[-1], step.output[0])  # the head's last step is the tokens it sampled
        assert np.abs(h[0] - h[-1]).max() > 1e-3  # the steps differ (noise → tokens)
        filled = step.extras["filled"]
        assert filled.any()
        # the tokens this iteration fills: its last head step, low-passed to core[s + 1] (the last iteration keeps it)
        got = tr.steps[s + 1].sample[0] if s < 3 else tr.final_normalized[0]
        want = low_pass(torch.as_tensor(h[-1])[None], core[s + 1])[0].numpy() if s < 3 else h[-1]
        np.testing.assert_allclose(got[filled], want[filled], rtol=0, atol=1e-6)
    p.record_head_steps = False
    light = p.predict_action(obs, generator=torch.Generator().manual_seed(4), trace=True)
    assert torch.equal(light.action_pred, plain.action_pred)
    assert all("head_steps" not in st.extras and "masked" in st.extras for st in light.trace.steps)


def test_the_head_is_unclipped_as_the_authors_and_clip_denoised_clamps_it():
    obs = tiny_obs(2)
    # the zero-initialised head predicts ε̂ = 0, so x̂0 = x_t/√ᾱ_t: unclipped (the authors' and MAR's
    # clip_denoised=False) the untrained chunk leaves [−1, 1] far behind
    plain = tiny_freq().eval().predict_action(obs, generator=torch.Generator().manual_seed(0), trace=True).trace
    assert np.abs(plain.final_normalized).max() > 3.0
    st = parse_settings("freqpolicy", ["clip_denoised=true"], base=TINY)
    assert st.clip_denoised and not TINY.clip_denoised
    for sampler in ("ancestral", "ddim"):
        tr = tiny_freq(clip_denoised=True, head_sampler=sampler).eval().predict_action(
            obs, generator=torch.Generator().manual_seed(0), trace=True).trace
        assert np.abs(tr.final_normalized).max() <= 1.0 + 1e-6
        assert all(np.abs(step.output).max() <= 1.0 + 1e-6 for step in tr.steps)  # x̂0 clamped at t = 0: x_{−1} = x̂0


def test_training_draws_cutoffs_uniformly_and_masks_with_the_truncated_normal():
    p = tiny_freq()
    g = torch.Generator().manual_seed(0)
    c, mask = p.training_draws(17 * 300, g)
    counts = np.bincount(c.numpy(), minlength=17)
    assert counts.shape == (17,) and counts.min() > 0
    assert stats.chisquare(counts).pvalue > 1e-3
    assert (mask.sum(1) == mask.sum(1)[0]).all()  # one ratio per batch
    per_batch = [int(p.training_draws(2, g)[1][0].sum()) for _ in range(400)]
    assert set(per_batch) <= set(range(12, 17)) and len(set(per_batch)) >= 4  # ⌈16·r⌉, r ∈ [0.7, 1]
    r = truncated_normal(20000, 1.0, 0.25, 0.7, 1.0, torch.Generator().manual_seed(1)).numpy()
    ref = stats.truncnorm((0.7 - 1.0) / 0.25, 0.0, loc=1.0, scale=0.25)
    assert r.min() >= 0.7 and r.max() <= 1.0
    assert abs(r.mean() - ref.mean()) < 0.003 and stats.kstest(r, ref.cdf).pvalue > 1e-3


def test_loss_weight_switch_and_one_batch_overfit():
    p = tiny_freq(use_loss_weight=True)
    p.diffusion.loss = lambda net, x0, z, c, generator: torch.ones(x0.shape[0])
    want = np.mean([2 - math.sin(math.pi / 2 * (k + 1) / 16) for k in range(16)])
    assert float(p.compute_loss(tiny_batch(4))) == pytest.approx(want)
    q = tiny_freq()
    q.diffusion.loss = lambda net, x0, z, c, generator: torch.ones(x0.shape[0])
    assert float(q.compute_loss(tiny_batch(4))) == pytest.approx(1.0)

    p = tiny_freq(seed=1)
    batch = tiny_batch(8)
    opt = torch.optim.AdamW(p.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(80):
        loss = p.compute_loss(batch, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all()
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5]), losses


def test_train_resume_checkpoint_and_eval_through_the_cli(tmp_path, capsys):
    from fgo_studio.checkpoint import load_checkpoint, read_checkpoint
    from fgo_studio.cli import main
    from trainers.synthetic import make_synthetic_store
    from trainers.train.config import TrainConfig
    from trainers.train.loop import train

    data = make_synthetic_store(tmp_path / "ds.zarr", n_episodes=3, T=24, seed=0)
    tiny = ("mae_width=32", "mae_heads=2", "encoder_depth=1", "decoder_depth=1", "head_width=32", "head_depth=1",
            "head_sample_steps=2")
    base = dict(dataset=str(data), policy="freqpolicy", steps=4, batch_size=4, val_every=2, ckpt_every=2,
                warmup_steps=1, device="cpu", threads=1, seed=3, settings=tiny)
    full = train(TrainConfig(out=str(tmp_path / "full"), **base), progress=False)
    part = train(TrainConfig(out=str(tmp_path / "part"), **base), stop_at=3, progress=False)
    assert full.step == 4 and part.status == "stopped" and part.step == 3
    res = train(TrainConfig(out=str(tmp_path / "part"), resume=True, **base), progress=False)
    assert res.status == "finished" and res.step == 4
    a, r = read_checkpoint(full.latest), read_checkpoint(res.latest)
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], r["state_dict"][k], atol=1e-6, rtol=1e-5, msg=k)

    out = tmp_path / "cli"
    assert main(["train", "--policy", "freqpolicy", "--dataset", str(data), "--out", str(out), "--steps", "2",
                 "--batch-size", "4", "--val-every", "0", "--ckpt-every", "2", "--device", "cpu", "--threads", "1",
                 "--settings", *tiny]) == 0
    ck = load_checkpoint(out / "checkpoints" / "latest.pt")
    assert isinstance(ck.policy, FreqPolicy) and ck.config.settings.mae_width == 32
    assert ck.config.settings.head_sample_steps == 2 and ck.policy.diffusion.timesteps() == [500, 0]
    obs = {k: torch.zeros((2, 2, *s)) for k, s in ck.config.obs_shape_dict.items()}
    pred = ck.policy.eval().predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert pred.action.shape == (2, 8, ck.config.action_dim) and torch.isfinite(pred.action).all()
    # log trace: one trace step per ladder iteration, its token masks beside the chunks
    from tests._inspect_helpers import read_rrd

    rrd = tmp_path / "trace.rrd"
    assert main(["log", "trace", "--ckpt", f"freqpolicy={out / 'checkpoints' / 'latest.pt'}", "--dataset", str(data),
                 "--frame", "3", "--out", str(rrd)]) == 0
    assert {"/trace/freqpolicy/extras/masked", "/trace/freqpolicy/extras/filled", "/trace/freqpolicy/f_t",
            "/world/freqpolicy/x0_hat", "/world/freqpolicy/final"} <= set(read_rrd(rrd))
    capsys.readouterr()
    with pytest.raises(SystemExit) as bad:  # a width the heads do not divide: one clear line, exit 2
        main(["train", "--policy", "freqpolicy", "--dataset", str(data), "--out", str(tmp_path / "bad"),
              "--settings", "mae_width=33"])
    err = " ".join(re.sub(r"[│╭╮╰╯─]", " ", capsys.readouterr().err).split())  # tyro's box, wrapped to the terminal
    assert bad.value.code == 2 and "freqpolicy setting mae_width must be divisible by mae_heads, got mae_width=33" in err


def test_head_step_is_the_authors_ancestral_step_and_the_vlb_vanishes_for_a_perfect_head():
    from fgo_studio.networks.diffusion_head import TokenDiffusion

    diff = TokenDiffusion(1000, 10, "ancestral", learn_sigma=True)
    ts = diff.timesteps()
    # IDDPM's respaced process by hand (float64): β'_i = 1 − ᾱ_{t_i}/ᾱ_{t_{i−1}} on the kept steps
    ab = diff.train_scheduler.alphas_cumprod.double()
    kept = sorted(ts)
    ab_k = ab[kept]
    ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab_k[:-1]])
    beta = 1 - ab_k / ab_prev
    post_var = beta * (1 - ab_prev) / (1 - ab_k)
    g = torch.Generator().manual_seed(0)
    x, eps, v = (torch.randn(6, 4, generator=g) for _ in range(3))
    v = v.clamp(-1, 1)
    for t in ts[:-1]:  # t = 0 adds no noise in either
        i = kept.index(t)
        x0 = (x.double() - (1 - ab_k[i]).sqrt() * eps.double()) / ab_k[i].sqrt()
        mean = (beta[i] * ab_prev[i].sqrt() / (1 - ab_k[i])) * x0 + ((1 - ab_prev[i]) * (1 - beta[i]).sqrt() / (1 - ab_k[i])) * x.double()
        frac = (v.double() + 1) / 2
        log_var = frac * beta[i].log() + (1 - frac) * post_var[i].log()
        noise = torch.randn(6, 4, generator=torch.Generator().manual_seed(t))
        want = mean + (0.5 * log_var).exp() * noise.double()
        got = diff.sample_scheduler.step(torch.cat([eps, v], 1), t, x, generator=torch.Generator().manual_seed(t)).prev_sample
        torch.testing.assert_close(got.double(), want, atol=2e-4, rtol=1e-4)

    x0 = torch.rand(4000, 4, generator=g) * 2 - 1

    def head(v_value):
        def net(xt, t, z, c):
            a, b = diff._at("sqrt_ab", t, xt), diff._at("sqrt_1mab", t, xt)
            return torch.cat([(xt - a * x0) / b, torch.full_like(xt, v_value)], dim=1)
        return net

    z, c = torch.zeros(4000, 1), torch.zeros(4000)
    t = torch.randint(0, 1000, (4000,), generator=torch.Generator().manual_seed(1))  # the loss's first draw
    perfect = diff.loss(head(-1.0), x0, z, c, torch.Generator().manual_seed(1))  # true ε, posterior variance
    assert perfect[t > 0].abs().max() < 1e-5  # ‖ε − ε̂‖² = 0 and KL = 0; t = 0 keeps the decoder NLL
    assert (perfect[t == 0] > 0.01).all() and (t == 0).any()
    wrong = diff.loss(head(1.0), x0, z, c, torch.Generator().manual_seed(1))  # variance β_t instead: KL > 0
    assert wrong[(t > 0) & (t < 50)].min() > 1e-4
