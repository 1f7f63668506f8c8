"""DiT-Policy's transformer (adaLN-Zero, identity attention) and ACG + DiT-Policy's guidance rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fgo_studio.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from fgo_studio.cli import main as cli_main
from fgo_studio.errors import ConfigError
from fgo_studio.methods import parse_settings
from fgo_studio.methods.acg_dit import ACGSettings
from fgo_studio.methods.dit import DiTSettings
from fgo_studio.networks.dit import DiTNoiseNet
from fgo_studio.policies import make_scheduler
from trainers.synthetic import make_synthetic_store
from trainers.train.config import TrainConfig
from trainers.train.loop import train

from _policy_helpers import tiny_batch, tiny_obs, tiny_policy

B, N, DA, C = 3, 16, 4, 12


def _net(seed: int = 0, randomise: bool = True, **kw) -> DiTNoiseNet:
    """A tiny transformer; ``randomise`` replaces the zero-initialised adaLN-Zero layers by random
    weights (a fresh network outputs 0, so attention would have nothing to show)."""
    torch.manual_seed(seed)
    net = DiTNoiseNet(DA, N, C, **{"width": 32, "n_layers": 6, "n_heads": 4, "mlp_ratio": 2.0, "time_embed_dim": 16, **kw})
    if randomise:
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.2 * torch.randn_like(p))
    return net.eval()


def _inputs(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, N, DA, generator=g), torch.randint(0, 100, (B,), generator=g), torch.randn(B, C, generator=g)


def _perturb_qk(net: DiTNoiseNet, block: int) -> None:
    """Add noise to the q and k projections (rows [0, 2D) of the fused qkv) of 1-based ``block``."""
    qkv = net.blocks[block - 1].attn.qkv
    d = qkv.out_features // 3
    with torch.no_grad():
        qkv.weight[: 2 * d] += torch.randn_like(qkv.weight[: 2 * d])
        qkv.bias[: 2 * d] += torch.randn_like(qkv.bias[: 2 * d])


def test_a_fresh_network_is_adaln_zero():
    net = _net(randomise=False)
    x, k, cond = _inputs()
    h = torch.randn(B, N, 32)
    c = torch.randn(B, C + 16)
    for block in net.blocks:  # gates zero: every block starts as the identity
        torch.testing.assert_close(block(h, c), h, atol=0, rtol=0)
        assert not block.adaLN_modulation[-1].weight.any() and not block.adaLN_modulation[-1].bias.any()
    assert torch.equal(net(x, k, cond), torch.zeros(B, N, DA))  # final linear zero
    assert net.pos_embed.std() > 0.01 and net.input_encoder[0].weight.std() > 0.01


def test_identity_attention_bypasses_attention_only_in_the_chosen_blocks():
    x, k, cond = _inputs()
    layers = frozenset({4, 5, 6})  # 1-based, as the paper's "blocks 4, 5, 6 of 12"
    ref = _net()
    coherent, incoherent = ref(x, k, cond), ref(x, k, cond, incoherent_layers=layers)
    assert (coherent - incoherent).abs().max() > 1e-3  # the incoherent pass is a different prediction
    for block in (4, 5, 6):
        net = _net()
        _perturb_qk(net, block)
        torch.testing.assert_close(net(x, k, cond, incoherent_layers=layers), incoherent, atol=0, rtol=0)
        assert (net(x, k, cond) - coherent).abs().max() > 1e-3  # the coherent pass does use those weights
    for block in (1, 3):
        net = _net()
        _perturb_qk(net, block)
        assert (net(x, k, cond, incoherent_layers=layers) - incoherent).abs().max() > 1e-3


def test_identity_attention_outputs_proj_of_v():
    net = _net()
    attn = net.blocks[0].attn
    h = torch.randn(B, N, 32)
    v = attn.qkv(h)[..., 64:]
    torch.testing.assert_close(attn(h, identity=True), attn.proj(v), atol=1e-6, rtol=0)


def test_per_row_identity_in_one_pass_equals_two_passes():
    net = _net()
    x, k, cond = _inputs()
    layers = (2, 5)
    rows = torch.tensor([False, True, False])
    mixed = net(x, k, cond, incoherent_layers=layers, incoherent_rows=rows)
    plain, inc = net(x, k, cond), net(x, k, cond, incoherent_layers=layers)
    torch.testing.assert_close(mixed[[0, 2]], plain[[0, 2]], atol=1e-6, rtol=0)
    torch.testing.assert_close(mixed[1], inc[1], atol=1e-6, rtol=0)


@pytest.mark.parametrize("layers", [(2, 5), (1,), (6,), ()])
def test_a_pair_pass_equals_the_plain_and_the_incoherent_pass(layers):
    net = _net()
    x, k, cond = _inputs()
    pair = net(x, k, cond, incoherent_layers=layers, pair=True)  # blocks before min(layers) run once
    assert pair.shape == (2 * B, N, DA)
    # float rounding of GEMMs over another batch size only (outputs are O(1); a wrong branch is off by > 1e-3)
    torch.testing.assert_close(pair[:B], net(x, k, cond), atol=2e-5, rtol=0)
    torch.testing.assert_close(pair[B:], net(x, k, cond, incoherent_layers=layers), atol=2e-5, rtol=0)


def test_bad_network_input_is_named():
    net = _net()
    x, k, cond = _inputs()
    with pytest.raises(ValueError, match=r"1-based block numbers in \[1, 6\], got \[0, 7\]"):
        net(x, k, cond, incoherent_layers=(0, 3, 7))
    with pytest.raises(ValueError, match="no cut-off input"):
        net(x, k, cond, torch.zeros(B, dtype=torch.long))
    with pytest.raises(ValueError, match="divisible by n_heads"):
        DiTNoiseNet(DA, N, C, width=30, n_heads=4)


# ---------------------------------------------------------------- policies
def _tiny_settings(cls, **kw):
    extra = {"incoherent_layers": (2, 3)} if cls is ACGSettings else {}
    return cls(**{"n_layers": 4, "width": 32, "n_heads": 4, "mlp_ratio": 2.0, "time_embed_dim": 16, **extra, **kw})


def _tiny(name: str, seed: int = 0, **kw):
    """A tiny ``dit``/``acg_dit`` policy with its zero-initialised layers randomised (see :func:`_net`)."""
    p = tiny_policy(name, seed=seed, settings=_tiny_settings(ACGSettings if name == "acg_dit" else DiTSettings, **kw))
    with torch.no_grad():
        for q in p.unet.parameters():
            q.add_(0.2 * torch.randn_like(q))
    return p.eval()


def _naive_acg(policy, obs, noise):
    """ACG written out from the formula: two plain passes per step, x̂0 = (1 + w)·p − w·p_ic."""

    cfg, w, layers = policy.cfg, policy.cfg.settings.guidance_weight, policy.cfg.settings.incoherent_layers
    sched = make_scheduler(cfg)
    sched.set_timesteps(cfg.scheduler.num_inference_steps)
    cond = policy.encode_obs(obs)
    x, outs = noise.clone(), []
    for t in sched.timesteps:
        tt = torch.full((x.shape[0],), int(t), dtype=torch.long)
        p = policy.unet(x, tt, cond)
        p_ic = policy.unet(x, tt, cond, incoherent_layers=layers)
        outs.append((p, p_ic))
        x = sched.step((1 + w) * p - w * p_ic, int(t), x).prev_sample
    return policy.normalizer.unnormalize("action", x), outs


@torch.no_grad()
def test_acg_step_by_step_equals_the_naive_loop():

    policy = _tiny("acg_dit", guidance_weight=3.0)
    obs, noise = tiny_obs(2), torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(1))
    out = policy.predict_action(obs, initial_noise=noise, trace=True)
    naive, outs = _naive_acg(policy, obs, noise)
    # float rounding only (the one 2B pass reorders sums; w = 3 amplifies it 4×); a wrong rule is off by > 1e-2
    torch.testing.assert_close(out.action_pred, naive, atol=1e-4, rtol=0)
    tr = out.trace
    assert tr.branch_labels == ("incoherent", "coherent") and tr.weights == [4.0] * 10
    assert tr.n_network_evaluations == 20 and all(s.evaluated == ("base", "fine") for s in tr.steps)
    for s, (p, p_ic) in zip(tr.steps, outs):
        np.testing.assert_allclose(s.output_fine, p.numpy(), atol=1e-4)
        np.testing.assert_allclose(s.output_base, p_ic.numpy(), atol=1e-4)
        np.testing.assert_allclose(s.output, (1 - s.weight) * s.output_base + s.weight * s.output_fine, atol=1e-5)
        np.testing.assert_array_equal(s.sample_base, s.sample)
    assert np.abs(tr.steps[5].output_fine - tr.steps[5].output_base).max() > 1e-3  # the branches differ
    # the guidance moved the result: the plain model from the same x_T lands elsewhere
    plain = _tiny("acg_dit", guidance_weight=0.0)
    plain.load_state_dict(policy.state_dict())
    assert (plain.predict_action(obs, initial_noise=noise).action_pred - out.action_pred).abs().max() > 1e-3


@torch.no_grad()
def test_one_pass_per_step_and_w0_is_exactly_the_plain_dit():

    dit, acg0, acg = _tiny("dit"), _tiny("acg_dit", guidance_weight=0.0), _tiny("acg_dit")
    acg0.load_state_dict(dit.state_dict())
    acg.load_state_dict(dit.state_dict())
    obs, noise = tiny_obs(1), torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(2))
    calls = {}
    for name, p in (("dit", dit), ("acg0", acg0), ("acg", acg)):
        calls[name] = []
        p.unet.register_forward_hook(lambda m, i, o, c=calls[name]: c.append(o.shape[0]))  # rows predicted
    a = dit.predict_action(obs, initial_noise=noise).action_pred
    b = acg0.predict_action(obs, initial_noise=noise).action_pred
    acg.predict_action(obs, initial_noise=noise)
    assert torch.equal(a, b)
    assert calls == {"dit": [1] * 10, "acg0": [1] * 10, "acg": [2] * 10}  # ACG: one pass, both predictions, per step
    tr = acg0.predict_action(obs, initial_noise=noise, trace=True).trace  # display-only incoherent branch
    assert tr.steps[0].evaluated == ("fine",) and tr.weights == [1.0] * 10
    np.testing.assert_array_equal(tr.final_action, a.numpy())
    # ACG trains exactly as DiT-Policy

    la = dit.compute_loss(tiny_batch(4), torch.Generator().manual_seed(0))
    lb = acg.compute_loss(tiny_batch(4), torch.Generator().manual_seed(0))
    assert la.item() == lb.item() > 0


def test_dit_trace_is_one_branch_and_the_same_seed_starts_from_dp3s_x_T():

    tr = _tiny("dit").predict_action(tiny_obs(1), torch.Generator().manual_seed(3), trace=True).trace
    dp3 = tiny_policy("dp3").predict_action(tiny_obs(1), torch.Generator().manual_seed(3), trace=True).trace
    np.testing.assert_array_equal(tr.initial_noise, dp3.initial_noise)
    assert tr.n_network_evaluations == 10 and tr.cutoffs == [16] * 10 and tr.weights == [1.0] * 10
    np.testing.assert_array_equal(tr.steps[3].output_base, tr.steps[3].output_fine)


def test_settings_presets_and_checks():

    paper = DiTSettings.for_preset("paper")
    assert (paper.n_layers, paper.width, paper.n_heads, paper.mlp_ratio, paper.time_embed_dim) == (12, 768, 12, 4.0, 256)
    acg = ACGSettings.for_preset("cpu-small")
    assert acg.guidance_weight == 3.0 and acg.incoherent_layers == (4, 5, 6) and acg.n_layers == 12
    assert acg.width == DiTSettings.for_preset("cpu-small").width
    st = parse_settings("acg_dit", ["guidance_weight=2", "incoherent_layers=3,4"], base=acg)
    assert st.guidance_weight == 2.0 and st.incoherent_layers == (3, 4) and st.width == acg.width
    for pairs, msg in ((["incoherent_layers=4,13"], r"in \[1, n_layers=12\], got \[13\]"),
                       (["n_layers=4"], r"got \[5, 6\]"),
                       (["guidance_weight=-1"], "must be >= 0"),
                       (["incoherent_layers=4,4"], "must not repeat"),
                       (["width=100", "n_heads=12"], "divisible by n_heads")):
        with pytest.raises(ConfigError, match=msg):
            parse_settings("acg_dit", pairs, base=acg)
    with pytest.raises(ConfigError, match="unknown preset"):
        DiTSettings.for_preset("huge")


def test_checkpoint_round_trip_samples_the_same(tmp_path):


    policy = _tiny("acg_dit", guidance_weight=1.5)
    save_checkpoint(tmp_path / "a.pt", policy, extra={"step": 1})
    ck = load_checkpoint(tmp_path / "a.pt")
    assert type(ck.policy).__name__ == "ACGDiTPolicy" and ck.config.settings == policy.cfg.settings
    obs = tiny_obs(1)
    a = policy.predict_action(obs, torch.Generator().manual_seed(4)).action_pred
    b = ck.policy.predict_action(obs, torch.Generator().manual_seed(4)).action_pred
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


# ---------------------------------------------------------------- training through the CLI
TINY_SETTINGS = ["n_layers=2", "width=32", "n_heads=4", "time_embed_dim=16", "mlp_ratio=2"]


def _train(dataset, out, policy, steps, *extra):
    return cli_main(["train", "--dataset", dataset, "--out", str(out), "--policy", policy, "--steps", str(steps),
                     "--batch-size", "4", "--num-inference-steps", "2", "--val-every", "2", "--ckpt-every", "2",
                     "--log-every", "1", "--warmup-steps", "1", "--seed", "3", "--device", "cpu", *extra])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_synthetic_store(tmp_path_factory.mktemp("ds") / "ds.zarr", n_episodes=3, T=24, seed=0)


def test_train_dit_resumes_where_an_uninterrupted_run_ends(dataset, tmp_path):
    settings = ["--settings", *TINY_SETTINGS]
    assert _train(dataset, tmp_path / "full", "dit", 4, *settings) == 0
    part = TrainConfig(dataset=dataset, out=str(tmp_path / "part"), policy="dit", steps=4, batch_size=4,
                       num_inference_steps=2, val_every=2, ckpt_every=2, log_every=1, warmup_steps=1, seed=3,
                       device="cpu", settings=tuple(TINY_SETTINGS))
    assert train(part, stop_at=3, progress=False).status == "stopped"  # interrupted mid-interval
    assert _train(dataset, tmp_path / "part", "dit", 4, "--resume", *settings) == 0
    a, b = read_checkpoint(tmp_path / "full/checkpoints/latest.pt"), read_checkpoint(tmp_path / "part/checkpoints/latest.pt")
    assert a["extra"]["step"] == b["extra"]["step"] == 4
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], b["state_dict"][k], atol=1e-6, rtol=1e-5, msg=k)
    ck = load_checkpoint(tmp_path / "part/checkpoints/latest.pt")
    assert type(ck.policy).__name__ == "DiTPolicy" and ck.config.settings == _tiny_settings(DiTSettings, n_layers=2)
    assert ck.policy.predict_action(tiny_obs_for(ck.config)).action.shape == (1, 8, 10)


def test_train_acg_dit_takes_its_settings_from_the_cli(dataset, tmp_path):
    assert _train(dataset, tmp_path / "acg", "acg_dit", 2, "--settings", "guidance_weight=2.0", "incoherent_layers=2",
                  *TINY_SETTINGS) == 0
    ck = load_checkpoint(tmp_path / "acg/checkpoints/latest.pt")
    assert type(ck.policy).__name__ == "ACGDiTPolicy"
    assert ck.config.settings.guidance_weight == 2.0 and ck.config.settings.incoherent_layers == (2,)
    tr = ck.policy.predict_action(tiny_obs_for(ck.config), trace=True).trace
    assert tr.weights == [3.0, 3.0] and tr.branch_labels == ("incoherent", "coherent")


def test_train_refuses_a_layer_outside_the_network(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _train(dataset, tmp_path / "bad", "acg_dit", 2, "--settings", "incoherent_layers=3", *TINY_SETTINGS)
    err = " ".join(capsys.readouterr().err.replace("│", " ").split())  # tyro's box wraps the message
    assert e.value.code == 2 and "block numbers in [1, n_layers=2], got [3]" in err
    assert not (tmp_path / "bad" / "checkpoints").exists()


def tiny_obs_for(cfg) -> dict:
    g = torch.Generator().manual_seed(0)
    return {k: torch.rand(1, cfg.n_obs_steps, *s, generator=g) for k, s in cfg.obs_shape_dict.items()}
