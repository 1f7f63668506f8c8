"""Baselines keep the chunk shape; the low-pass really removes high frequencies; ensembling averages."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from fgo_studio.errors import ConfigError
from fgo_studio.frequency import dct
from trainers.evaluate.baselines import ChunkController, LowPassPolicy, TemporalEnsemble, make_controller

N, To, Ta, Da = 16, 2, 8, 3


class ScriptedPolicy:
    """Returns a fixed chunk (optionally shifted by the call count), like a core policy's output."""

    def __init__(self, chunk, per_call_offset=0.0):
        self.cfg = SimpleNamespace(horizon=N, n_obs_steps=To, n_action_steps=Ta)
        self.chunk = torch.as_tensor(chunk, dtype=torch.float32)
        self.calls = 0
        self.offset = per_call_offset

    def predict_action(self, obs, generator=None):
        c = self.chunk[None] + self.offset * self.calls
        self.calls += 1
        return SimpleNamespace(action=c[:, To - 1 : To - 1 + Ta], action_pred=c)


def noisy_chunk(seed=0):
    g = np.random.default_rng(seed)
    t = np.linspace(0, 1, N)[:, None]
    smooth = np.concatenate([np.sin(np.pi * t), t**2, 1 - t], 1)
    alternating = (-1.0) ** np.arange(N)[:, None] * 0.5  # the highest DCT frequency
    return smooth + alternating + 0.1 * g.standard_normal((N, Da))


@pytest.mark.parametrize("f", [4, 8])
def test_lowpass_keeps_shape_and_removes_high_frequencies(f):
    chunk = noisy_chunk()
    pol = LowPassPolicy(ScriptedPolicy(chunk), f)
    out = pol.predict_action({})
    assert out.action_pred.shape == (1, N, Da) and out.action.shape == (1, Ta, Da)
    spec_in = dct(torch.as_tensor(chunk, dtype=torch.float32)).abs()
    spec_out = dct(out.action_pred[0]).abs()
    assert spec_in[f:].max() > 0.1  # there was high-frequency content
    assert spec_out[f:].max() < 1e-5  # and it is gone
    torch.testing.assert_close(spec_out[:f], spec_in[:f], atol=1e-5, rtol=1e-5)  # the rest is untouched
    torch.testing.assert_close(out.action, out.action_pred[:, To - 1 : To - 1 + Ta])
    # the executed commands are smoother
    assert np.abs(np.diff(out.action[0].numpy(), axis=0)).mean() < np.abs(np.diff(chunk[To - 1 : To - 1 + Ta], axis=0)).mean()


def test_chunk_controller_executes_ta_steps():
    ctrl = make_controller(ScriptedPolicy(noisy_chunk()), "none")
    assert isinstance(ctrl, ChunkController)
    acts = ctrl.plan({})
    np.testing.assert_allclose(acts, noisy_chunk()[To - 1 : To - 1 + Ta], atol=1e-6)


def test_temporal_ensemble_weights_oldest_first():
    base = np.zeros((N, Da))
    base[:, 0] = np.arange(N)  # chunk value at index i is i; each call adds +100
    pol = ScriptedPolicy(base, per_call_offset=100.0)
    m = 0.5
    ens = TemporalEnsemble(pol, m=m)
    a0 = ens.plan({})
    assert a0.shape == (1, Da)
    assert a0[0, 0] == pytest.approx(To - 1)  # only one chunk so far: its first executed step
    a1 = ens.plan({})
    # step 1: chunk 0 predicts index To (value To), chunk 1 predicts index To-1 plus 100
    w = np.exp(-m * np.arange(2))
    expect = (w[0] * To + w[1] * (To - 1 + 100)) / w.sum()
    assert a1[0, 0] == pytest.approx(expect)
    ens.reset()
    assert ens.plan({})[0, 0] == pytest.approx(To - 1 + 200)  # history cleared


def test_temporal_ensemble_forgets_chunks_that_no_longer_cover_the_step():
    pol = ScriptedPolicy(np.zeros((N, Da)), per_call_offset=1.0)
    ens = TemporalEnsemble(pol, m=0.0, span=3)
    vals = [ens.plan({})[0, 0] for _ in range(6)]
    # with span 3 and equal weights, step t averages calls t-2..t
    assert vals[5] == pytest.approx((3 + 4 + 5) / 3)


def test_unknown_baseline_and_bad_cutoff():
    pol = ScriptedPolicy(noisy_chunk())
    for bad in ("lowpassX", "lowpass0", "lowpass", "median"):
        with pytest.raises(ConfigError, match="expected 'none', 'ensemble' or 'lowpass<f>'"):
            make_controller(pol, bad)
    assert isinstance(make_controller(pol, "lowpass2").policy, LowPassPolicy)
    with pytest.raises(ConfigError, match="cut-off"):
        LowPassPolicy(pol, 17)


def test_sampling_ablations_change_the_fgo_schedule_and_refuse_dp3():
    """EvalConfig's sample_* overrides (the experiment's sampling ablations) reach the sampler."""
    from types import SimpleNamespace

    import torch

    from fgo_studio.errors import ConfigError
    from tests._policy_helpers import tiny_obs, tiny_policy
    from trainers.evaluate.runner import EvalConfig, apply_sampling_overrides

    def trace_of(over):
        pol = tiny_policy("fgo")
        if over:
            apply_sampling_overrides([SimpleNamespace(config=pol.cfg, policy=pol)], EvalConfig(checkpoints=("x",), **over).sampling_overrides())
        with torch.no_grad():
            out = pol.predict_action(tiny_obs(1), generator=torch.Generator().manual_seed(0), trace=True)
        return out, [(s.cutoff, s.weight, s.evaluated) for s in out.trace.steps]

    base, steps = trace_of({})
    assert steps[0][1] == 0.0 and steps[-1][1] == 1.0 and any(e == ("base", "fine") for *_, e in steps)
    full, steps = trace_of({"sample_f_base": 16})  # f_t = N throughout: one full-band branch per step, like DP3
    assert {(c, e) for c, _, e in steps} == {(16, ("base",))}
    fine, steps = trace_of({"sample_schedule": "constant", "sample_weight": 1.0})
    # one branch per step (at f_t = f_base the two coincide), f_t still ramping up to N
    assert all(w == 1.0 and len(e) == 1 for _, w, e in steps) and steps[0][0] < steps[-1][0] == 16
    assert [e for *_, e in steps[1:]] == [("fine",)] * (len(steps) - 1)
    assert not torch.allclose(base.action, full.action) and not torch.allclose(base.action, fine.action)
    dp3 = tiny_policy("dp3")
    with pytest.raises(ConfigError, match="apply to methods with a cut-off"):
        apply_sampling_overrides([SimpleNamespace(config=dp3.cfg, policy=dp3)], {"f_base": 16})
    with pytest.raises(ConfigError, match="horizon"):
        pol = tiny_policy("fgo")
        apply_sampling_overrides([SimpleNamespace(config=pol.cfg, policy=pol)], {"f_base": 17})
    with pytest.raises(ConfigError, match="sample_schedule='constant'"):
        EvalConfig(checkpoints=("x",), sample_weight=0.5)
