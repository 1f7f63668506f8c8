"""Human-likeness noise model: seeded, serialisable, and it adds high-frequency energy."""

import numpy as np
import pytest
from scipy.fft import dct

from fgo_studio.errors import ConfigError
from fgo_studio.sim.actions import make_abs10
from fgo_studio.sim.human_noise import HumanNoise, HumanNoiseParams


def _smooth_path(T=160):
    """A clean expert-like command: a minimum-jerk move of 30 cm, then a hold, then another move."""
    s = np.linspace(0, 1, T // 2)
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    x = np.r_[0.3 * mj, 0.3 + 0.2 * mj]
    R = np.diag([1.0, -1.0, -1.0])
    return [make_abs10([x[t], 0.0, 1.0], R, -1.0) for t in range(T)]


def _run(params, seed, T=160):
    noise = HumanNoise(params, np.random.default_rng(seed))
    clean = _smooth_path(T)
    out, i = [], 0
    for _ in range(T):
        if noise.pausing():
            out.append(noise.held_action())
        else:
            out.append(noise.perturb(clean[min(i, T - 1)]))
            i += 1
    return np.asarray(out), noise


def _high_freq_energy(actions, N=16, f_cut=8):
    """Mean energy of DCT coefficients >= f_cut over sliding 16-step windows of the position."""
    pos = actions[:, :3]
    e = []
    for s in range(0, len(pos) - N, 4):
        c = dct(pos[s : s + N], axis=0, norm="ortho")
        e.append(np.sum(c[f_cut:] ** 2))
    return float(np.mean(e))


def test_noise_adds_high_frequency_energy():
    clean, _ = _run(HumanNoiseParams().scaled(0.0), seed=0)
    noisy, _ = _run(HumanNoiseParams(), seed=0)
    np.testing.assert_allclose(clean, np.asarray(_smooth_path()), atol=1e-12)  # level 0 is the identity
    e_clean, e_noisy = _high_freq_energy(clean), _high_freq_energy(noisy)
    assert e_noisy > 20 * max(e_clean, 1e-12)
    # jitter alone: its std matches the parameter (band-limited, so measured on the difference)
    p = HumanNoiseParams(pause_prob=0, jerk_prob=0, overshoot_prob=0)
    jit, _ = _run(p, seed=1, T=2000)
    resid = jit[:, 0] - np.asarray(_smooth_path(2000))[:, 0]
    assert 0.6 * p.jitter_pos_m < resid.std() < 1.4 * p.jitter_pos_m


def test_jitter_is_band_limited():
    p = HumanNoiseParams(pause_prob=0, jerk_prob=0, overshoot_prob=0, jitter_band_hz=(2.0, 8.0))
    jit, _ = _run(p, seed=2, T=4000)
    resid = jit[:, 1]  # y is 0 in the clean path
    spec = np.abs(np.fft.rfft(resid)) ** 2
    f = np.fft.rfftfreq(len(resid), d=1 / 20)
    in_band = spec[(f > 2.5) & (f < 7.5)].mean()
    assert in_band > 10 * spec[f < 0.5].mean()


def test_pauses_jerks_and_overshoots_happen_and_are_seeded():
    p = HumanNoiseParams(pause_prob=0.05, jerk_prob=0.05, overshoot_prob=1.0)
    a1, n1 = _run(p, seed=3)
    a2, n2 = _run(p, seed=3)
    a3, _ = _run(p, seed=4)
    np.testing.assert_array_equal(a1, a2)
    assert not np.allclose(a1, a3)
    assert n1.events["pauses"] > 0 and n1.events["jerks"] > 0 and n1.events["overshoots"] > 0
    # a pause holds the command exactly: some consecutive actions are identical
    assert np.any(np.all(np.diff(a1, axis=0) == 0, axis=1))


def test_overshoot_runs_past_the_waypoint_then_corrects():
    p = HumanNoiseParams(jitter_pos_m=0, jitter_rot_rad=0, pause_prob=0, jerk_prob=0, overshoot_prob=1.0, overshoot_m=0.02)
    noise = HumanNoise(p, np.random.default_rng(0))
    R = np.eye(3)
    xs = [noise.perturb(make_abs10([0.01 * t, 0, 1], R, -1))[0] for t in range(10)]  # moving +x at 1 cm/step
    xs += [noise.perturb(make_abs10([0.09, 0, 1], R, -1))[0] for _ in range(30)]  # stop at 0.09
    xs = np.asarray(xs)
    assert xs.max() > 0.09 + 0.015  # ran past the stop
    assert abs(xs[-1] - 0.09) < 1e-3  # and came back


def test_params_round_trip_and_validation():
    p = HumanNoiseParams(jitter_pos_m=0.004, pause_steps=(2, 5))
    d = p.to_dict()
    import json

    assert HumanNoiseParams.from_dict(json.loads(json.dumps(d))) == p
    with pytest.raises(ConfigError, match="unknown human-noise parameters"):
        HumanNoiseParams.from_dict({**d, "wobble": 1})
    with pytest.raises(ConfigError, match="jitter_band_hz"):
        HumanNoiseParams(jitter_band_hz=(2.0, 12.0))
    with pytest.raises(ConfigError, match="pause_prob"):
        HumanNoiseParams(pause_prob=1.5)
