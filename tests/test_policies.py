"""DP3 and FGO policies: training loss, determinism, traces, batched branches, step count, bad input."""

import numpy as np
import pytest
import torch

from fgo_studio.config import FrequencyGuidance, NoiseSchedulerConfig, PolicyConfig, make_policy_config
from fgo_studio.errors import ConfigError, ObservationError
from fgo_studio.frequency import low_pass
from fgo_studio.policies import make_scheduler
from fgo_studio.schedules import guidance_schedule

from _policy_helpers import tiny_batch, tiny_config, tiny_obs, tiny_policy


@pytest.mark.parametrize("name", ["dp3", "fgo"])
@pytest.mark.parametrize("prediction", ["sample", "epsilon"])
def test_loss_falls_when_overfitting(name, prediction):
    policy = tiny_policy(name, scheduler=NoiseSchedulerConfig(prediction_type=prediction))
    batch = tiny_batch(16)
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(120):
        loss = policy.compute_loss(batch, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = np.mean(losses[:10]), np.mean(losses[-10:])
    assert last < 0.5 * first, (first, last)


@pytest.mark.parametrize("name", ["dp3", "fgo"])
def test_fixed_generator_fixed_chunk_and_trace_does_not_change_result(name):
    policy = tiny_policy(name).eval()
    obs = tiny_obs(2)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(7))
    b = policy.predict_action(obs, generator=torch.Generator().manual_seed(7), trace=True)
    c = policy.predict_action(obs, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a.action_pred, b.action_pred)
    assert not torch.allclose(a.action_pred, c.action_pred)
    assert a.action.shape == (2, 8, 4) and a.action_pred.shape == (2, 16, 4)
    torch.testing.assert_close(a.action, a.action_pred[:, 1:9])
    tr = b.trace
    assert len(tr.steps) == 10 and tr.timesteps == list(range(90, -1, -10))
    np.testing.assert_array_equal(tr.final_action, b.action_pred.numpy())
    s = tr.steps[4]
    for field in ("sample", "sample_base", "sample_fine", "output_base", "output_fine", "output", "pred_original"):
        assert getattr(s, field).shape == (2, 16, 4), field
    # the sample entering step i+1 is the scheduler's output of step i
    assert not np.allclose(tr.steps[0].sample, tr.steps[1].sample)
    np.testing.assert_allclose(tr.steps[0].sample_base, low_pass(tr.steps[0].sample, 3), atol=1e-5)
    if name == "dp3":
        assert tr.cutoffs == [16] * 10 and tr.weights == [1.0] * 10 and tr.n_network_evaluations == 10
        np.testing.assert_array_equal(s.sample_fine, s.sample)
    else:
        assert tr.cutoffs == [3, 4, 6, 7, 9, 10, 12, 13, 15, 16] and tr.n_network_evaluations == 18
        assert tr.steps[0].evaluated == ("base",) and tr.steps[-1].evaluated == ("fine",)
        w = s.weight
        np.testing.assert_allclose(s.output, (1 - w) * s.output_base + w * s.output_fine, atol=1e-6)
        np.testing.assert_allclose(s.sample_fine, low_pass(s.sample, s.cutoff), atol=1e-5)


def test_same_seed_same_initial_noise_for_dp3_and_fgo():
    obs = tiny_obs(1)
    t_dp3 = tiny_policy("dp3").predict_action(obs, torch.Generator().manual_seed(3), trace=True).trace
    t_fgo = tiny_policy("fgo").predict_action(obs, torch.Generator().manual_seed(3), trace=True).trace
    np.testing.assert_array_equal(t_dp3.initial_noise, t_fgo.initial_noise)
    np.testing.assert_array_equal(t_dp3.steps[0].sample, t_fgo.steps[0].sample)


def _naive_fgo(policy, obs, noise):
    """Algorithm 2 written out plainly: both branches always, two passes, one scheduler per call."""
    cfg = policy.cfg
    sched = make_scheduler(cfg)
    sched.set_timesteps(cfg.scheduler.num_inference_steps)
    cond = policy.encode_obs(obs)
    x = noise.clone()
    b = x.shape[0]
    for t, f_t, w in guidance_schedule([int(t) for t in sched.timesteps], cfg.settings, cfg.horizon):
        tt = torch.full((b,), t, dtype=torch.long)
        e_base = policy.unet(low_pass(x, 3), tt, cond, torch.full((b,), 3))
        e_fine = policy.unet(low_pass(x, f_t), tt, cond, torch.full((b,), f_t))
        x = sched.step((1 - w) * e_base + w * e_fine, t, x).prev_sample
    return policy.normalizer.unnormalize("action", x)


@torch.no_grad()
def test_batched_step_equals_naive_two_pass():
    obs = tiny_obs(3)
    noise = torch.randn(3, 16, 4, generator=torch.Generator().manual_seed(1))
    results = {}
    for mode in ("batched", "sequential"):
        policy = tiny_policy("fgo", settings=FrequencyGuidance(branch_mode=mode)).eval()
        results[mode] = policy.predict_action(obs, initial_noise=noise).action_pred
    naive = _naive_fgo(policy, obs, noise)
    torch.testing.assert_close(results["batched"], naive, atol=1e-5, rtol=0)
    torch.testing.assert_close(results["sequential"], naive, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name,k,evals", [("dp3", 10, 10), ("fgo", 10, 18), ("fgo", 4, 6), ("dp3", 7, 7)])
def test_first_call_runs_exactly_k_steps(name, k, evals):
    # a fixed branch mode: 'auto' would add its timing trials to the count on its first call
    fixed = {"settings": FrequencyGuidance(branch_mode="batched")} if name == "fgo" else {}
    policy = tiny_policy(name, scheduler=NoiseSchedulerConfig(num_inference_steps=k), **fixed).eval()
    calls = []
    policy.unet.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    out = policy.predict_action(tiny_obs(1), trace=False)
    assert sum(calls) == evals  # batch-1 evaluations (a batched pair counts 2)
    assert out.action_pred.shape == (1, 16, 4)
    calls.clear()
    tr = policy.predict_action(tiny_obs(1), trace=True).trace
    assert len(tr.steps) == k and tr.n_network_evaluations == evals


def test_ddpm_and_batched_auto_mode():
    policy = tiny_policy("fgo", scheduler=NoiseSchedulerConfig(kind="ddpm", num_train_timesteps=20, num_inference_steps=20))
    out = policy.predict_action(tiny_obs(1), generator=torch.Generator().manual_seed(0), trace=True)
    assert len(out.trace.steps) == 20 and torch.isfinite(out.action_pred).all()
    # 'auto' on CPU measured both ways on the first two-branch step and kept one
    assert policy.branch_mode(1) in ("batched", "sequential")
    assert policy.branch_mode(5) == "auto"  # not measured for that batch size yet


def test_bad_observations_name_the_key_and_shape():
    policy = tiny_policy("fgo")
    obs = tiny_obs(2)
    with pytest.raises(ObservationError, match=r"missing key 'agent_pos' of shape \(B, 2, 5\)"):
        policy.predict_action({"point_cloud_front": obs["point_cloud_front"]})
    with pytest.raises(ObservationError, match=r"'point_cloud_front' must have shape \(B, 2, 32, 3\), got \(2, 2, 31, 3\)"):
        policy.predict_action({**obs, "point_cloud_front": obs["point_cloud_front"][:, :, :31]})
    nan = obs["agent_pos"].clone()
    nan[0, 1, 2] = float("nan")
    with pytest.raises(ObservationError, match="'agent_pos' contains NaN"):
        policy.predict_action({**obs, "agent_pos": nan})
    with pytest.raises(ObservationError, match="'action' must have shape"):
        policy.compute_loss({"obs": obs, "action": torch.zeros(2, 15, 4)})


def test_unset_normaliser_raises():
    from fgo_studio.policies import make_policy

    policy = make_policy(tiny_config("dp3"))
    with pytest.raises(ConfigError, match="not set"):
        policy.predict_action(tiny_obs(1))


def test_invalid_configs_name_the_value():
    with pytest.raises(ValueError, match="f_base must be <= horizon"):
        tiny_config(settings=FrequencyGuidance(f_base=17))
    with pytest.raises(ValueError, match=r"p_base must be in \[0, 1\], got self.p_base=1.5"):
        FrequencyGuidance(p_base=1.5)
    with pytest.raises(ValueError, match="n_action_steps"):
        tiny_config(n_action_steps=16)
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        make_policy_config("fgo", {"agent_pos": (3,)}, 4, preset="huge")
    with pytest.raises(ValueError, match=r"must have shape \(P, 3\)"):
        make_policy_config("fgo", {"point_cloud_x": (10, 4)}, 4)
    cfg = tiny_config("fgo")
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg


def test_pointnet_forward_matches_the_published_one_in_values_and_gradients():
    """ReLU after the max-pool and max instead of amax: the same outputs and weight gradients as DP3's forward,
    also with repeated (padding) points, whose gradient amax splits and max gives to one copy."""
    from fgo_studio.networks.dp3_encoder import PointNetXYZ, reference_forward

    torch.manual_seed(0)
    net = PointNetXYZ((8, 16, 32), 12)
    pts = torch.randn(2, 3, 40, 3)  # (B, To, P, 3)
    pts[..., 30:, :] = pts[..., :10, :]  # padded clouds repeat points
    grads = []
    for fwd in (PointNetXYZ.forward, reference_forward):
        net.zero_grad()
        out = fwd(net, pts)
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in net.parameters()]))
    (y, g), (y_ref, g_ref) = grads
    assert torch.equal(y, y_ref)
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert any(p.abs().sum() > 0 for p in g[:2])  # the first layer did get a gradient


def test_pointnet_distinct_winners_map_back_to_every_channel():
    """The distinct-winner slots and each channel's slot give back the winner of every channel."""
    from fgo_studio.networks.dp3_encoder import _unique_winners

    g = torch.Generator().manual_seed(1)
    win = torch.randint(0, 64, (6, 20), generator=g)
    win[2] = 7  # one point wins every channel
    slots, inv = _unique_winners(win)
    assert torch.equal(torch.gather(slots, 1, inv), win)
    assert slots.shape[1] == max(len(torch.unique(r)) for r in win)
    assert (inv[2] == 0).all()


@torch.no_grad()
def test_auto_mode_measures_with_trials_and_margin_then_rechecks_once(monkeypatch):
    from fgo_studio.policies.fgo import FGOPolicy

    policy = tiny_policy("fgo").eval()
    key = policy._auto_key(2)
    FGOPolicy._auto_log.pop(key, None)
    FGOPolicy._auto_choice.pop(key, None)
    timings = iter([{"batched": 1.0, "sequential": 0.97}, {"batched": 1.0, "sequential": 0.5}])
    monkeypatch.setattr(FGOPolicy, "_measure_branch_modes", lambda self, *a: next(timings))
    monkeypatch.setattr(FGOPolicy, "AUTO_RECHECK_STEPS", 8)
    obs = tiny_obs(2)
    policy.predict_action(obs)  # 8 two-branch steps: the first measures
    rep = policy.auto_report(2)
    assert rep["mode"] == "batched" and rep["measurements"] == 1  # 3 % faster is inside the 5 % margin
    assert policy.branch_mode(2) == "batched"
    policy.predict_action(obs)  # the re-check, warm: sequential now wins clearly
    rep = policy.auto_report(2)
    assert rep["mode"] == "sequential" and rep["measurements"] == 2 and rep["sequential_ms"] == 500.0
    policy.predict_action(obs)  # no third measurement (the iterator would raise StopIteration)
    assert policy.auto_report(2)["measurements"] == 2
    FGOPolicy._auto_log.pop(key, None)
    FGOPolicy._auto_choice.pop(key, None)


@torch.no_grad()
def test_batched_pass_runs_small_batches_without_onednn_and_restores_it():
    """The batch-2 pass takes PyTorch's native convolution (as batch 1 does) and the same values."""
    policy = tiny_policy("fgo", settings=FrequencyGuidance(branch_mode="batched")).eval()
    seen = []
    policy.unet.register_forward_hook(lambda m, i, o: seen.append((i[0].shape[0], torch.backends.mkldnn.enabled)))
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(2))
    out = policy.predict_action(tiny_obs(1), initial_noise=noise).action_pred
    assert (2, False) in seen and torch.backends.mkldnn.enabled
    torch.testing.assert_close(out, _naive_fgo(policy, tiny_obs(1), noise), atol=1e-5, rtol=0)


@pytest.mark.parametrize("layout", ["rows", "cols"])
@pytest.mark.parametrize("kernel,stride,padding", [(5, 1, 2), (3, 2, 1), (1, 1, 0), (3, 1, 0)])
def test_batch_folded_conv_equals_conv1d_in_values_and_gradients(kernel, stride, padding, layout, monkeypatch):
    """One GEMM over the batch gives nn.Conv1d's outputs and gradients (to float rounding), with
    the output positions as the GEMM's rows (small weights) or as its columns (large weights)."""
    import fgo_studio.networks.conditional_unet1d as unet_mod
    from fgo_studio.networks.conditional_unet1d import Conv1d, batch_folded_conv

    monkeypatch.setattr(unet_mod, "ROWS_MAX_WEIGHT_BYTES", 10**9 if layout == "rows" else 0)
    torch.manual_seed(0)
    conv = Conv1d(6, 10, kernel, stride, padding)
    x = torch.randn(3, 6, 16, requires_grad=True)
    ref = conv(x)
    (gx_ref, gw_ref) = torch.autograd.grad(ref.square().sum(), (x, conv.weight))
    with batch_folded_conv():
        out = conv(x)
    (gx, gw) = torch.autograd.grad(out.square().sum(), (x, conv.weight))
    assert out.shape == ref.shape
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(gx, gx_ref, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(gw, gw_ref, atol=1e-4, rtol=1e-5)


def test_sampling_folds_the_convolutions_of_both_policies_and_keeps_the_values(monkeypatch):
    """On the CPU, DP3's and FGO's sampling passes go through the folded convolution (FGO's
    two-branch pass at batch 2, single branches and DP3 at batch 1) and give the unfolded
    values; training and FOLDED_CONV = False keep PyTorch's kernels."""
    import fgo_studio.networks.conditional_unet1d as unet_mod

    calls = []
    real = unet_mod.folded_conv1d
    monkeypatch.setattr(unet_mod, "folded_conv1d", lambda x, *a: calls.append(x.shape[0]) or real(x, *a))
    policy = tiny_policy("fgo", settings=FrequencyGuidance(branch_mode="batched")).eval()
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        out = policy.predict_action(tiny_obs(1), initial_noise=noise).action_pred
        assert set(calls) == {1, 2}
        n_folded = len(calls)
        torch.testing.assert_close(out, _naive_fgo(policy, tiny_obs(1), noise), atol=1e-5, rtol=0)
        assert len(calls) == n_folded  # the naive reference ran unfolded
        dp3 = tiny_policy("dp3").eval()
        out = dp3.predict_action(tiny_obs(1), initial_noise=noise).action_pred
        assert len(calls) > n_folded and set(calls[n_folded:]) == {1}
        n_folded = len(calls)
        dp3.FOLDED_CONV = False
        torch.testing.assert_close(out, dp3.predict_action(tiny_obs(1), initial_noise=noise).action_pred, atol=1e-5, rtol=0)
    assert len(calls) == n_folded
    policy.train().compute_loss(tiny_batch(4)).backward()
    assert len(calls) == n_folded
