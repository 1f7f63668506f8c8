"""Issue 23 item 2: FreqPolicy's ladder iterations lined up with FGO's f_t ramp in Inspect's
bands/numbers text and the .rrd's ``trace/ladder`` (tiny untrained policies, in-process)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from _inspect_helpers import read_rrd


@pytest.fixture(scope="module")
def traces(tmp_path_factory):
    from trainers.synthetic import make_synthetic_store
    from viewers.inspect.traces import compute_traces, load_policies, observation_from_dataset, untrained_inputs_from_dataset

    root = tmp_path_factory.mktemp("ladder")
    ds = make_synthetic_store(root / "ds.zarr", n_episodes=2, T=20, seed=0)
    shapes, stats, action_dim = untrained_inputs_from_dataset(ds)
    pair = load_policies([("dp3", None, "dp3"), ("fgo", None, "fgo"), ("freqpolicy", None, "freqpolicy")],
                         obs_shapes=shapes, action_dim=action_dim, stats=stats)
    obs = observation_from_dataset(ds, 0, 5, sorted(shapes), pair.cfg.n_obs_steps)
    return compute_traces(pair, obs, seed=3), root


def test_bands_and_numbers_line_the_ladder_up_with_the_ramp(traces):
    from viewers.inspect.ladder import FILLED, KNOWN, MASKED, is_ladder
    from viewers.inspect.plots import bands_markdown, numbers_markdown

    tp, _ = traces
    fp, fgo = tp.freqpolicy, tp.fgo
    assert is_ladder(fp) and not is_ladder(fgo) and not is_ladder(tp.dp3)
    assert list(fp.cutoffs) == [0, 5, 10, 16] and fp.horizon == 16
    for s in range(fp.n_steps):
        text = bands_markdown(tp, s)
        k = min(s, fgo.n_steps - 1)
        assert f"FGO at step **{k}** is on the manifold of cut-off f_t = **{int(fgo.cutoffs[k])}**" in text
        assert f"FreqPolicy at iteration **{s}** is at cut-off core[{s}] = **{int(fp.cutoffs[s])}**" in text
        first = int(np.argmax(fgo.cutoffs >= fp.cutoffs[s]))
        assert f"FGO reaches it at step {first}" in text
        ex = fp.trace.steps[s].extras
        row = "".join(KNOWN if not m else (FILLED if f else MASKED) for m, f in zip(ex["masked"], ex["filled"]))
        assert f"{row} tokens at iteration {s}" in text and f"{row} tokens" in numbers_markdown(tp, s, None)
        # the masking schedule 14, 11, 6, 0 of N = 16: known on entry, filled by the iteration, left masked
        still = [14, 11, 6, 0][s]
        entering = 16 if s == 0 else [14, 11, 6, 0][s - 1]
        assert (row.count(KNOWN), row.count(FILLED), row.count(MASKED)) == (16 - entering, entering - still, still)
    from viewers.inspect.plots import dct_bars
    from viewers.inspect.traces import chunk_labels

    assert chunk_labels("freqpolicy")["x0_hat"] == "handed on L_core[s+1]" and chunk_labels("fgo")["x0_hat"] == "x̂0"
    assert not dct_bars(fp, 1, None)[3].any() and dct_bars(fgo, 1, None)[3].any()  # no base band shaded for a ladder
    assert "Cut-off ladders" not in bands_markdown(type(tp)({"dp3": tp.dp3, "fgo": fgo}, tp.seed, tp.observation, tp.x_T), 0)


def test_a_method_without_the_capability_is_recognised_by_its_masked_extras(traces):
    from fgo_studio.registry import METHODS, register_method
    from viewers.inspect.ladder import is_ladder, is_ladder_method

    tp, _ = traces
    info = METHODS["freqpolicy"]
    assert is_ladder_method("freqpolicy") and not is_ladder_method("fgo")
    register_method(dataclasses.replace(info, extra=()), replace=True)
    try:
        assert not is_ladder_method("freqpolicy") and is_ladder(tp.freqpolicy)  # from extras["masked"]
    finally:
        register_method(info, replace=True)


def test_the_rrd_holds_the_ladder_text_and_the_extras(traces):
    from viewers.inspect.plots import bands_markdown
    from viewers.rerun.log import write_trace_rrd

    tp, root = traces
    rrd = read_rrd(write_trace_rrd(root / "ladder.rrd", tp))
    rows = sorted(rrd["/trace/ladder"]["rows"]["denoise_step"], key=lambda r: r[0])
    assert [t for t, _ in rows] == list(range(tp.n_steps))
    for t, v in rows:
        text = next(x for k, x in v.items() if k.endswith("text"))
        text = text[0] if isinstance(text, list) else text
        assert f"FreqPolicy at iteration **{min(t, 3)}** is at cut-off" in text and text in bands_markdown(tp, t)
    for key in ("masked", "filled"):
        assert len(rrd[f"/trace/freqpolicy/extras/{key}"]["rows"]["denoise_step"]) == tp.freqpolicy.n_steps


def test_the_ladder_view_and_the_rrd_show_the_heads_inner_steps(traces):
    from viewers.inspect.ladder import head_steps_block, token_row, value_row
    from viewers.inspect.plots import bands_markdown
    from viewers.rerun.log import write_trace_rrd

    tp, root = traces
    fp = tp.freqpolicy
    for s in range(fp.n_steps):
        ex = fp.trace.steps[s].extras
        h = ex["head_steps"]
        assert h.shape == (10, 16, fp.trace.steps[s].output.shape[2])
        np.testing.assert_array_equal(h[-1], fp.trace.steps[s].output[0])
        text = bands_markdown(tp, s)
        scale = float(np.abs(h[:, :, 0]).max())
        assert f"FreqPolicy iteration {s}, the head's 10 reverse steps inside this iteration" in text
        for j, t in enumerate([900, 800, 700, 600, 500, 400, 300, 200, 100, 0]):  # small multiples, one row a step
            assert f"\n{j + 1:>2}/10  {t:>3}  {value_row(h[j, :, 0], scale)}  " in text
        assert f"\n10/10    0  {value_row(h[-1, :, 0], scale)}  0.00\n" in text
        assert f"\n{'tokens':<12}{token_row(ex, 16)}\n" in text  # under the cells (12 = len("10/10    0  "))
    assert value_row(np.array([-2.0, -1.0, 0.0, 1.0, 2.0]), 1.0) == "▁▁▅██"  # clamped beyond the scale
    assert head_steps_block({"masked": np.ones(16, bool)}, 16) == []  # a ladder step without head steps: nothing
    assert "head step" not in bands_markdown(type(tp)({"dp3": tp.dp3, "fgo": tp.fgo}, tp.seed, tp.observation, tp.x_T), 0)

    rrd = read_rrd(write_trace_rrd(root / "head.rrd", tp))
    rows = sorted(rrd["/trace/freqpolicy/extras/head_steps"]["rows"]["denoise_step"], key=lambda r: r[0])
    assert [t for t, _ in rows] == list(range(fp.n_steps))
    for t, v in rows:
        data = v["Tensor:data"]
        data = data[0] if isinstance(data, list) else data
        h = fp.trace.steps[t].extras["head_steps"]
        assert data["shape"] == list(h.shape) and data["names"] == ["head_step", "chunk", "dim"]
        np.testing.assert_array_equal(np.asarray(data["buffer"], np.float32).reshape(h.shape), h)
    ts = rrd["/trace/freqpolicy/extras/head_timesteps"]["rows"]["denoise_step"]
    assert len(ts) == fp.n_steps
    assert "/trace/fgo/extras/head_steps" not in rrd
