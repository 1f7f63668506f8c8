"""Rerun logging: trace, dataset and eval .rrd files read back; bad input leaves no file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _inspect_helpers import INFERENCE_STEPS, bar_values, read_rrd, series, train_tiny_pair
from fgo_studio.cli import main as cli
from fgo_studio.frequency import dct


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    return train_tiny_pair(tmp_path_factory.mktemp("inspect"))


def _rrd_files(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith((".rrd", ".tmp")))


def test_log_trace_reads_back_equal_to_the_in_memory_trace(ckpts, tmp_path, capsys):
    from viewers.inspect.traces import action_dim_names
    from viewers.rerun.commands import LogTraceArgs, trace_pair_from_args

    ds, dp3, fgo = ckpts
    out = tmp_path / "trace.rrd"
    argv = ["--dp3", dp3, "--fgo", fgo, "--dataset", ds, "--episode", "1", "--frame", "5", "--seed", "7"]
    assert cli(["log", "trace", *argv, "--out", str(out)]) == 0
    assert "open it with: rerun" in capsys.readouterr().out
    pair = trace_pair_from_args(LogTraceArgs(dp3=dp3, fgo=fgo, dataset=ds, episode=1, frame=5, seed=7, out=str(out)))
    assert pair.dp3.n_steps == pair.fgo.n_steps == INFERENCE_STEPS
    # both samplers start from the same x_T
    np.testing.assert_array_equal(pair.dp3.normalised["x_t"][0], pair.fgo.normalised["x_t"][0])

    rrd = read_rrd(out)
    dims = action_dim_names(10)
    for p in ("dp3", "fgo"):
        for c in ("x_t", "x_base", "x_fine", "x0_hat"):
            assert f"/world/{p}/{c}" in rrd and f"/trace/{p}/{c}/{dims[0]}" in rrd and f"/trace/{p}/{c}/gripper" in rrd
        for name in ("f_t", "omega_t", "timestep", "energy_above_f_t", "dct/x_t", "dct/x0_hat", "haar/x0_hat/energy",
                     "haar/x0_hat/A4", "haar/x0_hat/D1", "haar/x_t/D2"):
            assert f"/trace/{p}/{name}" in rrd, name
    assert {"/trace/compare/x0_hat_distance", "/trace/summary", "/world/fgo/x0_hat/executed"} <= set(rrd)
    from rerun.chunk import RrdReader

    assert len(RrdReader(out).blueprints()) == 1  # the default layout travels with the file

    for p in ("dp3", "fgo"):
        t = pair.traces[p]
        # denoise_step values = the checkpoints' inference steps
        steps, strips = series(rrd[f"/world/{p}/x0_hat"], "denoise_step", "LineStrips3D:strips")
        assert list(steps) == list(range(INFERENCE_STEPS))
        got = np.asarray([s[0] for s in strips], dtype=np.float32)
        np.testing.assert_array_equal(got, t.action["x0_hat"][:, :, :3])
        _, xs = series(rrd[f"/trace/{p}/x_t/y"], "denoise_step", "Scalars:scalars")
        np.testing.assert_array_equal(np.asarray(xs, np.float32), t.action["x_t"][:, :, 1])
        _, ft = series(rrd[f"/trace/{p}/f_t"], "denoise_step", "Scalars:scalars")
        assert [v[0] for v in ft] == list(t.cutoffs)
        _, om = series(rrd[f"/trace/{p}/omega_t"], "denoise_step", "Scalars:scalars")
        np.testing.assert_allclose([v[0] for v in om], t.weights)
        # the spectrum is the DCT energy of x_t (normalised units)
        _, bars = series(rrd[f"/trace/{p}/dct/x_t"], "denoise_step", "BarChart:values")
        want = (dct(t.normalised["x_t"][2].astype(np.float64)) ** 2).sum(axis=1)
        np.testing.assert_allclose(bar_values(bars[2]), want, rtol=1e-6)
    assert list(pair.fgo.cutoffs) != list(pair.dp3.cutoffs)  # FGO's f_t grows, DP3's stays N
    assert pair.fgo.cutoffs[0] == 3 and pair.dp3.cutoffs[0] == 16


def test_log_trace_untrained_weights_from_a_dataset(ckpts, tmp_path):
    ds, _, _ = ckpts
    out = tmp_path / "u.rrd"
    assert cli(["log", "trace", "--dataset", ds, "--frame", "3", "--out", str(out)]) == 0
    rrd = read_rrd(out)
    summary = rrd["/trace/summary"]["static"][0]["TextDocument:text"][0]
    assert "untrained weights" in summary
    steps, _ = series(rrd["/trace/fgo/f_t"], "denoise_step", "Scalars:scalars")
    assert len(steps) == 10  # the default preset's inference steps
    # one checkpoint: the other policy gets untrained weights of the same config
    _, _, fgo = ckpts
    assert cli(["log", "trace", "--fgo", fgo, "--dataset", ds, "--out", str(tmp_path / "half.rrd")]) == 0
    text = read_rrd(tmp_path / "half.rrd")["/trace/summary"]["static"][0]["TextDocument:text"][0]
    assert "| weights | untrained weights | " + fgo in text
    steps, _ = series(read_rrd(tmp_path / "half.rrd")["/trace/dp3/f_t"], "denoise_step", "Scalars:scalars")
    assert len(steps) == INFERENCE_STEPS


@pytest.mark.parametrize("case", ["missing", "swapped", "mismatch", "frame", "source", "suffix"])
def test_log_trace_bad_input_is_one_line_exit_2_and_no_file(ckpts, tmp_path, capsys, case):
    import dataclasses

    from fgo_studio.checkpoint import load_checkpoint, save_checkpoint
    from viewers.inspect.traces import make_untrained

    ds, dp3, fgo = ckpts
    out = tmp_path / "bad.rrd"
    args = {"missing": ["--dp3", str(tmp_path / "none.pt"), "--fgo", fgo, "--dataset", ds],
            "swapped": ["--dp3", fgo, "--fgo", dp3, "--dataset", ds],
            "frame": ["--dp3", dp3, "--fgo", fgo, "--dataset", ds, "--frame", "99"],
            "source": ["--dp3", dp3, "--fgo", fgo],
            "suffix": ["--dp3", dp3, "--fgo", fgo, "--dataset", ds]}.get(case)
    if case == "mismatch":
        ck = load_checkpoint(fgo)
        other = make_untrained("fgo", {}, 0, ck.policy.normalizer.stats(), like=dataclasses.replace(ck.config, horizon=8, n_action_steps=4))
        save_checkpoint(tmp_path / "h8.pt", other)
        args = ["--dp3", dp3, "--fgo", str(tmp_path / "h8.pt"), "--dataset", ds]
    target = tmp_path / "bad.txt" if case == "suffix" else out
    assert cli(["log", "trace", *args, "--out", str(target)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error:" in err and "Traceback" not in err
    expect = {"missing": "not found", "swapped": "expected 'dp3'", "mismatch": "disagree on horizon: DP3",
              "frame": "frame 99 out of range", "source": "exactly one observation source", "suffix": "must end in .rrd"}[case]
    assert expect in err
    assert _rrd_files(tmp_path) == []


def test_atomic_rrd_keeps_the_old_file_when_logging_fails(tmp_path):
    import rerun as rr

    from viewers.rerun.log import atomic_rrd

    path = tmp_path / "x.rrd"
    with atomic_rrd(path) as rec:
        rec.log("a", rr.Scalars(1.0))
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        with atomic_rrd(path) as rec:
            rec.log("a", rr.Scalars(2.0))
            raise RuntimeError("boom")
    assert path.read_bytes() == before and _rrd_files(tmp_path) == ["x.rrd"]
    assert "/a" in read_rrd(path)


def test_log_dataset_point_clouds_actions_and_metrics(tmp_path):
    from fgo_studio.data.store import ReplayStore
    from trainers.synthetic import synthetic_episode

    path = tmp_path / "pc.zarr"
    rng = np.random.default_rng(0)
    store = ReplayStore.create(path, {"task": "synthetic", "control_rate": 20, "action_space": "abs_pose_6d", "source": "synthetic"})
    eps = []
    for T in (12, 9):
        ep = synthetic_episode(T, rng)
        ep["point_cloud_front"] = rng.standard_normal((T, 20, 3)).astype(np.float32)
        store.append_episode(ep)
        eps.append(ep)
    store.close()
    out = tmp_path / "data.rrd"
    assert cli(["log", "dataset", str(path), "--out", str(out)]) == 0
    rrd = read_rrd(out)
    assert {"/dataset/point_cloud/front", "/dataset/eef", "/dataset/action/x", "/dataset/action/gripper", "/dataset/dct",
            "/dataset/metrics/atv", "/dataset/metrics/jerk_rms"} <= set(rrd)
    frames, pts = series(rrd["/dataset/point_cloud/front"], "frame", "Points3D:positions")
    assert list(frames) == list(range(21))
    np.testing.assert_array_equal(np.asarray(pts[12], np.float32), eps[1]["point_cloud_front"][0])
    _, q = series(rrd["/dataset/eef/pose"], "frame", "Transform3D:quaternion")
    np.testing.assert_allclose(np.asarray(q[3]).ravel(), eps[0]["agent_pos"][3, 3:7], rtol=1e-6)
    _, z = series(rrd["/dataset/action/z"], "frame", "Scalars:scalars")
    np.testing.assert_allclose(np.asarray(z)[:, 0], np.concatenate([e["action"][:, 2] for e in eps]), rtol=1e-6)
    from fgo_studio.metrics import atv

    e_idx, a = series(rrd["/dataset/metrics/atv"], "episode", "Scalars:scalars")
    assert list(e_idx) == [0, 1] and a[1][0] == pytest.approx(atv(eps[1]["action"]), rel=1e-5)
    # one episode only; an episode out of range is one line, exit 2, no file
    assert cli(["log", "dataset", str(path), "--episodes", "1", "--out", str(tmp_path / "one.rrd")]) == 0
    assert list(series(read_rrd(tmp_path / "one.rrd")["/dataset/action/x"], "frame", "Scalars:scalars")[0]) == list(range(12, 21))
    assert cli(["log", "dataset", str(path), "--episodes", "0", "5", "--out", str(tmp_path / "bad.rrd")]) == 2
    assert not (tmp_path / "bad.rrd").exists()


def test_log_eval_per_episode_metrics(tmp_path):
    def ep(seed, ok, a):
        return {"seed": seed, "success": ok, "length": 50 + seed, "atv": a, "jerk_rms": 10.0 * a, "latency_ms": 3.0, "n_plans": 4}

    def agg(v):
        return {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v)}

    entries = []
    for policy, atvs in (("dp3", [0.1, 0.2, 0.3]), ("fgo", [0.05, 0.1, 0.15])):
        e = [ep(i, i != 1, a) for i, a in enumerate(atvs)]
        entries.append({"checkpoint": f"runs/{policy}/checkpoints/latest.pt", "policy": policy, "step": 3, "uses_ema": True,
                        "episodes": e, "aggregate": {"success_rate": agg([float(x["success"]) for x in e]), "length": agg([x["length"] for x in e]),
                                                     "atv": agg(atvs), "jerk_rms": agg([10 * a for a in atvs]), "latency_ms": agg([3.0] * 3)}})
    results = {"task": "lift", "obs_mode": "lowdim", "baseline": "none", "seeds": [0, 1, 2], "episodes": 3, "checkpoints": entries}
    rp = tmp_path / "results.json"
    rp.write_text(json.dumps(results))
    out = tmp_path / "eval.rrd"
    assert cli(["log", "eval", str(rp), "--out", str(out)]) == 0
    rrd = read_rrd(out)
    idx, v = series(rrd["/eval/01_fgo_latest/atv"], "episode", "Scalars:scalars")
    assert list(idx) == [0, 1, 2] and [x[0] for x in v] == [0.05, 0.1, 0.15]
    _, s = series(rrd["/eval/00_dp3_latest/success"], "episode", "Scalars:scalars")
    assert [x[0] for x in s] == [1.0, 0.0, 1.0]
    assert "fgo" in rrd["/eval/summary"]["static"][0]["TextDocument:text"][0]
    rp.write_text(json.dumps({"checkpoints": []}))
    assert cli(["log", "eval", str(rp), "--out", str(tmp_path / "e2.rrd")]) == 2
    assert not (tmp_path / "e2.rrd").exists()


def test_log_trace_on_a_fresh_simulator_scene(ckpts, tmp_path):
    ds, dp3, fgo = ckpts
    out = tmp_path / "sim.rrd"
    assert cli(["log", "trace", "--dp3", dp3, "--fgo", fgo, "--task", "lift", "--sim-seed", "1", "--out", str(out)]) == 0
    rrd = read_rrd(out)
    assert "sim lift seed 1" in rrd["/trace/summary"]["static"][0]["TextDocument:text"][0]
    eef = np.asarray(rrd["/world/observation/eef"]["static"][0]["Points3D:positions"][0])
    assert 0.8 < eef[2] < 1.3  # the Panda's gripper above the table, world frame [m]
    steps, _ = series(rrd["/world/dp3/x_t"], "denoise_step", "LineStrips3D:strips")
    assert len(steps) == INFERENCE_STEPS
