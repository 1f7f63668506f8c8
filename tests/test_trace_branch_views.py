"""Inspect's plots and the Rerun log name a method's two branches after its trace's
``branch_labels`` (FGO base/fine, CFG uncond/cond), draw the band diagram of the branches it blends,
and log a step's ``extras`` arrays generically; DP3/FGO entity paths stay as they were."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from _inspect_helpers import bar_values, read_rrd, series

SHAPES = {"agent_pos": (16,), "object_state": (10,)}


@pytest.fixture(scope="module")
def traces():
    from viewers.inspect.traces import Observation, compute_traces, default_stats, load_policies

    obs = {k: np.linspace(-0.5, 0.5, 2 * s[0], dtype=np.float32).reshape(2, *s) for k, s in SHAPES.items()}
    stats = default_stats(SHAPES, 10)
    pset = load_policies([("dp3", None, "dp3"), ("fgo", None, "fgo"), ("cfg_dp3", None, "cfg_dp3")],
                         obs_shapes=SHAPES, action_dim=10, stats=stats)
    return compute_traces(pset, Observation(obs, "test frame"), seed=3)


def test_plots_take_branch_names_from_the_trace(traces):
    from viewers.inspect import plots as ip
    from viewers.inspect.traces import CHUNK_LABELS, chunk_labels

    cfg, fgo = traces.cfg_dp3, traces.fgo
    assert ip.branch_labels(cfg) == ("uncond", "cond") and ip.branch_labels(fgo) == ("base", "fine")
    assert ip.branch_series("cfg_dp3") == ["uncond", "cond", "blend"] and ip.branch_series("fgo") == ["base", "fine", "blend"]
    assert chunk_labels("fgo") == CHUNK_LABELS == chunk_labels("dp3")
    assert chunk_labels("cfg_dp3")["x_base"] == "uncond input (x_t)" and chunk_labels("cfg_dp3")["x_fine"] == "cond input (x_t)"
    n, u, c, blend = ip.branch_curves(cfg, 2, 1)
    s = cfg.trace.steps[2]
    np.testing.assert_array_equal(u, s.output_base[0][:, 1]) and np.testing.assert_array_equal(c, s.output_fine[0][:, 1])
    np.testing.assert_allclose(blend, u + 1.5 * (c - u), atol=1e-5)  # CFG's u + w(c − u), w = 1.5

    md = ip.bands_markdown(traces, 2)
    cfg_part = md[md.index("CFG + DP3"):]
    fgo_part = md[md.index("FGO"):md.index("CFG + DP3")]
    assert "uncond and cond both see the whole band `[0, 16)`" in cfg_part
    assert "output = (1 − ω)·uncond + ω·cond with ω = **1.500**" in cfg_part
    assert "evaluated at this step: uncond + cond" in cfg_part
    f_t = int(fgo.cutoffs[2])
    assert f"▓ base band `[0, 3)` ⊂ ▒ fine band `[0, {f_t})`" in fgo_part and "·base + ω·fine" in fgo_part
    assert not md.startswith("**DP3") and md.count("bands at this step** (the branches it blends)") == 2  # DP3 blends nothing


def test_rerun_log_branches_labels_and_extras(traces, tmp_path):
    from viewers.inspect.traces import TraceSet
    from viewers.rerun.log import write_trace_rrd

    cfg = traces.cfg_dp3
    n = cfg.horizon
    # a step's method-specific arrays (as FreqPolicy's token mask): any key, any shape
    steps = [dataclasses.replace(s, extras={"token mask": np.arange(n) < s.index + 1, "score": np.float32(s.index),
                                            "grid": np.full((2, 3), s.index, np.float32)}) for s in cfg.trace.steps]
    cfg.trace.steps[:] = steps
    out = write_trace_rrd(tmp_path / "t.rrd", TraceSet(dict(traces.traces), traces.seed, traces.observation, traces.x_T))
    rrd = read_rrd(out)
    for p in ("dp3", "fgo", "cfg_dp3"):  # the entity paths DP3 and FGO had are all still there
        for c in ("x_t", "x_base", "x_fine", "x0_hat"):
            assert f"/world/{p}/{c}" in rrd and f"/trace/{p}/{c}/x" in rrd
    assert "/trace/fgo/branches/base/x" in rrd and "/trace/fgo/branches/fine/gripper" in rrd
    assert not any(e.startswith("/trace/dp3/branches") for e in rrd)  # DP3 has no branches
    for label, fld in (("uncond", "output_base"), ("cond", "output_fine"), ("blend", "output")):
        steps_logged, vals = series(rrd[f"/trace/cfg_dp3/branches/{label}/y"], "denoise_step", "Scalars:scalars")
        assert list(steps_logged) == list(range(cfg.n_steps))
        want = np.stack([getattr(s, fld)[0][:, 1] for s in cfg.trace.steps])
        np.testing.assert_allclose(np.asarray(vals, np.float64), want, rtol=1e-6)
    label = rrd["/world/cfg_dp3/x_base"]["static"][0]["LineStrips3D:labels"]
    assert "uncond input (x_t)" in str(label)
    k, bars = series(rrd["/trace/cfg_dp3/extras/token_mask"], "denoise_step", "BarChart:values")
    assert list(k) == list(range(cfg.n_steps))
    np.testing.assert_array_equal(bar_values(bars[2]), (np.arange(n) < 3).astype(np.float64))
    _, score = series(rrd["/trace/cfg_dp3/extras/score"], "denoise_step", "Scalars:scalars")
    assert [v[0] for v in score] == list(range(cfg.n_steps))
    assert "/trace/cfg_dp3/extras/grid" in rrd and not any("/extras/" in e for e in rrd if e.startswith("/trace/fgo"))
