"""f_t / ω_t schedules and KFC training cut-offs."""

import math

import numpy as np
import pytest
import torch

from fgo_studio.config import FrequencyGuidance
from fgo_studio.schedules import (
    cutoff_at, guidance_schedule, kfc_upper_bound, progress, round_half_up, sample_kfc_cutoffs, weight_at,
)

TS = list(range(90, -1, -10))  # DDIM, 10 of 100 steps


def test_progress_defined_once():
    assert progress(90, 90) == 0.0 and progress(0, 90) == 1.0 and progress(45, 90) == 0.5
    assert progress(0, 0) == 1.0
    assert round_half_up(2.5) == 3 and round_half_up(3.5) == 4  # not banker's rounding


@pytest.mark.parametrize("schedule", ["linear", "cosine"])
def test_schedule_endpoints_and_monotone(schedule):
    g = FrequencyGuidance(f_base=3, schedule=schedule)
    plan = guidance_schedule(TS, g, horizon=16)
    ts, fs, ws = zip(*plan)
    assert list(ts) == TS
    assert fs[0] == 3 and fs[-1] == 16
    assert ws[0] == 0.0 and ws[-1] == pytest.approx(1.0)
    assert all(b >= a for a, b in zip(fs, fs[1:]))
    assert all(b >= a for a, b in zip(ws, ws[1:]))
    if schedule == "linear":
        assert fs == (3, 4, 6, 7, 9, 10, 12, 13, 15, 16)
        assert ws[3] == pytest.approx(1 / 3)
    else:
        assert ws[3] == pytest.approx((1 - math.cos(math.pi / 3)) / 2)
        assert fs[1] < 4 + 1  # cosine starts slower than linear


def test_schedule_other_step_counts_and_constant():
    plan = guidance_schedule(list(range(99, -1, -1)), FrequencyGuidance(), 16)
    assert plan[0][1:] == (3, 0.0) and plan[-1][1:] == (16, 1.0) and len(plan) == 100
    const = guidance_schedule(TS, FrequencyGuidance(schedule="constant", constant_weight=1.5), 16)
    assert {w for _, _, w in const} == {1.5}
    assert [f for _, f, _ in const] == [f for _, f, _ in guidance_schedule(TS, FrequencyGuidance(), 16)]
    assert cutoff_at(0.5, 0, 16) == 8 and weight_at(0.25) == 0.25


def test_kfc_bounds_and_p_base_share():
    g = FrequencyGuidance(f_base=3, p_base=0.2, kfc_beta=0.5)
    gen = torch.Generator().manual_seed(0)
    k = torch.randint(0, 100, (20000,), generator=gen)
    f = sample_kfc_cutoffs(k, g, 16, 100, generator=gen)
    f_max = kfc_upper_bound(k, 100, 3, 16, 0.5)
    assert (f >= 3).all() and (f <= f_max).all()
    # expected share at f_base: p_base + (1 - p_base) * P(uniform draw rounds to f_base)
    share = (f == 3).float().mean().item()
    assert 0.2 < share < 0.35
    # with f_max == f_base (high k, beta=1 would be linear), everything is f_base
    k_hi = torch.full((1000,), 100)
    assert (sample_kfc_cutoffs(k_hi, g, 16, 100, generator=gen) == 3).all()
    # p_base share measured where f_max is large (k = 0 → f_max = 16): ≈ p_base + (1-p)·(0.5/13)
    k0 = torch.zeros(20000, dtype=torch.long)
    s0 = (sample_kfc_cutoffs(k0, g, 16, 100, generator=gen) == 3).float().mean().item()
    assert s0 == pytest.approx(0.2 + 0.8 * 0.5 / 13, abs=0.015)


def test_kfc_beta_zero_and_one():
    k = torch.arange(100)
    assert (kfc_upper_bound(k, 100, 3, 16, 0.0) == 16).all()
    lin = kfc_upper_bound(k, 100, 3, 16, 1.0)
    assert lin[0] == 16 and lin[50] == round_half_up(3 + 13 * 0.5) and (lin[1:] <= lin[:-1]).all()
    same = sample_kfc_cutoffs(k, FrequencyGuidance(), 16, 100, torch.Generator().manual_seed(5))
    again = sample_kfc_cutoffs(k, FrequencyGuidance(), 16, 100, torch.Generator().manual_seed(5))
    assert torch.equal(same, again)
    assert not np.array_equal(same.numpy(), sample_kfc_cutoffs(k, FrequencyGuidance(), 16, 100, torch.Generator().manual_seed(6)).numpy())
