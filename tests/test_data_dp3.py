"""DP3's layout both ways: 'dataset export-dp3' read back the way DP3 reads it, and DP3's own
zarrs opened read-only (point_cloud xyz + pc_color, state as agent_pos), trained on, refused
where a simulator state is needed."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
import zarr

from fgo_studio.cli import main as cli
from fgo_studio.data.export_dp3 import export_dp3, farthest_point_indices
from fgo_studio.data.generate import generate_dataset
from fgo_studio.data.schema import DP3_TASK, SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore
from fgo_studio.data.windows import WindowDataset
from fgo_studio.errors import DatasetError
from _dp3_helpers import create_indices, dp3_episode, sample_sequence, write_dp3_zarr

CAMS = ("point_cloud_frontview", "point_cloud_robot0_eye_in_hand")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One Lift episode with point clouds (2 cameras, 96 points each, 64 px depth)."""
    path = tmp_path_factory.mktemp("dp3") / "lift.zarr"
    generate_dataset("lift", 1, noise="human", seed=3, out=path, obs_mode="pointcloud", progress=False,
                     n_points=96, camera_size=64)
    return path


@pytest.fixture()
def dp3_zarr(tmp_path):
    """A MetaWorld-style zarr as DP3's generators write it: xyz+rgb clouds, 9-D state, img, depth."""
    eps = [dp3_episode(i, T, points=16) for i, T in enumerate((20, 26, 18))]
    for e in eps:
        T = len(e["action"])
        e["img"] = np.full((T, 8, 8, 3), 7, np.uint8)
        e["depth"] = np.linspace(0, 1, T * 64, dtype=np.float32).reshape(T, 8, 8)
    path = tmp_path / "metaworld_like.zarr"
    write_dp3_zarr(path, eps)
    return path, eps


def _digest(path):
    out = {}
    for d, _, files in os.walk(path):
        for f in files:
            out[os.path.relpath(os.path.join(d, f), path)] = hashlib.sha256(open(os.path.join(d, f), "rb").read()).hexdigest()
    return out


def test_export_reads_back_as_dp3_reads_it(recorded, tmp_path):
    src = ReplayStore.open(recorded)
    dst = tmp_path / "one_cam.zarr"
    r = export_dp3(recorded, dst, camera="frontview", progress=False)
    assert SIM_STATE_KEY in r["dropped"] and "point_cloud_robot0_eye_in_hand" in r["dropped"] and "object_state" in r["dropped"]
    root = zarr.open(str(dst), "r")
    assert json.load(open(dst / ".zgroup"))["zarr_format"] == 2
    assert sorted(root["data"].array_keys()) == ["action", "point_cloud", "state"]
    T = src.n_steps
    pc, state, action = root["data"]["point_cloud"], root["data"]["state"], root["data"]["action"]
    assert (pc.shape, pc.dtype) == ((T, 96, 3), np.float32)
    assert (state.shape, state.dtype) == ((T, 16), np.float32)
    assert (action.shape, action.dtype) == ((T, 10), np.float32)
    ends = root["meta"]["episode_ends"][:]
    assert ends.dtype == np.int64 and ends.tolist() == src.episode_ends.tolist()
    for arr in (pc, state, action, root["meta"]["episode_ends"]):
        assert arr.compressor.cname == "zstd" and arr.compressor.clevel == 3 and arr.compressor.shuffle == 1
    np.testing.assert_array_equal(pc[:], src.read(CAMS[0]))
    np.testing.assert_array_equal(state[:], src.read("agent_pos"))  # proprioception, never the MuJoCo state
    np.testing.assert_array_equal(action[:], src.read("action"))
    # DP3's SequenceSampler at horizon 16, pad_before 1, pad_after 7 == our windows
    idx = create_indices(ends, 16, pad_before=1, pad_after=7)
    ours = WindowDataset(src, ["agent_pos", CAMS[0]], horizon=16, n_obs_steps=2, n_action_steps=8)
    assert len(idx) == len(ours) == T - 16 + 1 + 1 + 7
    for i in (0, 1, len(idx) // 2, len(idx) - 1):
        w = ours[i]
        seq = {k: sample_sequence(root["data"][k][:], 16, *idx[i]) for k in ("point_cloud", "state", "action")}
        np.testing.assert_array_equal(seq["action"], w["action"])
        np.testing.assert_array_equal(seq["state"][:2], w["obs"]["agent_pos"])
        np.testing.assert_array_equal(seq["point_cloud"][:2], w["obs"][CAMS[0]])
    assert (idx[0][2], idx[-1][3]) == (1, 9)  # the first window is padded before, the last after


def test_export_merged_cameras_farthest_point_sampled(recorded, tmp_path, capsys):
    assert cli(["dataset", "export-dp3", str(recorded), str(tmp_path / "m.zarr"), "--points", "128", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "merged from point_cloud_frontview, point_cloud_robot0_eye_in_hand" in out and "192 -> 128" in out
    assert "dropped: " in out and SIM_STATE_KEY in out
    src = ReplayStore.open(recorded)
    pc = zarr.open(str(tmp_path / "m.zarr"), "r")["data"]["point_cloud"][:]
    merged = np.concatenate([src.read(c) for c in CAMS], axis=1)
    assert pc.shape == (src.n_steps, 128, 3)
    t = src.n_steps // 2
    rows = {tuple(p) for p in merged[t]}
    assert all(tuple(p) in rows for p in pc[t])  # a subset of the merged cloud
    assert len({tuple(p) for p in pc[t]}) > 100  # spread out, not repeats
    # the exported zarr opens as a DP3 dataset
    s = ReplayStore.open(tmp_path / "m.zarr")
    assert s.format == "dp3" and s.attrs["task"] == DP3_TASK and s.attrs["exported_task"] == "lift"


def test_export_refusals(recorded, tmp_path):
    with pytest.raises(DatasetError, match=r"camera 'nope' has no cloud .* available: \['frontview', 'robot0_eye_in_hand'\]"):
        export_dp3(recorded, tmp_path / "a.zarr", camera="nope", progress=False)
    with pytest.raises(DatasetError, match="clouds rendered from depth images have no colour"):
        export_dp3(recorded, tmp_path / "b.zarr", with_rgb=True, progress=False)
    with pytest.raises(DatasetError, match="either --camera NAME or --merge-cameras"):
        export_dp3(recorded, tmp_path / "c.zarr", camera="frontview", merge_cameras=True, progress=False)
    assert not any(p.name.endswith(".exporting") for p in tmp_path.iterdir())
    assert not (tmp_path / "b.zarr").exists()


def test_fps_indices_spread_and_pad():
    pts = np.zeros((1, 5, 3))
    pts[0, :, 0] = [0, 1, 2, 3, 10]
    assert sorted(farthest_point_indices(pts, 3)[0].tolist()) == [0, 3, 4]  # after 0 and 10: 3 (3 from 0), not 2
    assert farthest_point_indices(pts, 7)[0].tolist() == [0, 1, 2, 3, 4, 0, 1]


def test_dp3_zarr_opens_read_only(dp3_zarr, capsys):
    path, eps = dp3_zarr
    before = _digest(path)
    s = ReplayStore.open(path)
    assert s.format == "dp3" and s.attrs["task"] == DP3_TASK and s.attrs["schema_version"] is None
    assert s.keys() == ["action", "agent_pos", "depth", "img", "pc_color", "point_cloud"]
    assert s.episode_ends.tolist() == [20, 46, 64]
    assert s.key_info("point_cloud") == ((16, 3), np.float32) and s.key_info("pc_color") == ((16, 3), np.float32)
    ep = s.get_episode(1)
    np.testing.assert_array_equal(ep["point_cloud"], eps[1]["point_cloud"][..., :3])
    np.testing.assert_array_equal(ep["pc_color"], eps[1]["point_cloud"][..., 3:])
    np.testing.assert_array_equal(ep["agent_pos"], eps[1]["state"])
    np.testing.assert_array_equal(ep["img"], eps[1]["img"])
    with pytest.raises(DatasetError, match="DP3's own layout .* opens read-only"):
        ReplayStore.open(path, mode="a")
    with pytest.raises(DatasetError, match="needs a simulator state"):
        from fgo_studio.data.render import render_dataset

        render_dataset(str(path), progress=False)
    assert cli(["dataset", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "dp3 (read-only; no simulator state)" in out and "pc_color" in out
    assert cli(["dataset", "render", str(path)]) == 2
    assert "needs a simulator state" in capsys.readouterr().err
    assert _digest(path) == before  # nothing written, not even a lock file


def test_dp3_rgb_round_trip(dp3_zarr, tmp_path):
    path, eps = dp3_zarr
    r = export_dp3(path, tmp_path / "again.zarr", with_rgb=True, progress=False)
    assert r["point_cloud"] == [16, 6] and r["dropped"] == []
    root = zarr.open(str(tmp_path / "again.zarr"), "r")
    np.testing.assert_array_equal(root["data"]["point_cloud"][:], np.concatenate([e["point_cloud"] for e in eps]))
    np.testing.assert_array_equal(root["data"]["img"][:], np.concatenate([e["img"] for e in eps]))
    np.testing.assert_array_equal(root["data"]["state"][:], np.concatenate([e["state"] for e in eps]))


@pytest.mark.parametrize("policy", ["dp3", "fgo"])
def test_dp3_zarr_trains(dp3_zarr, tmp_path, policy):
    from trainers.train.loop import train
    from trainers.train.config import TrainConfig

    path, _ = dp3_zarr
    obs = {"obs": "pointcloud"} if policy == "fgo" else {}  # dp3: the default 'auto' picks the clouds
    cfg = TrainConfig(dataset=str(path), out=str(tmp_path / policy), policy=policy, **obs, steps=5,
                      batch_size=4, down_dims=(16, 32), num_inference_steps=2, val_every=5, ckpt_every=5,
                      log_every=1, warmup_steps=1, seed=0, device="cpu", threads=1)
    res = train(cfg, progress=False)
    assert res.status == "finished" and res.step == 5
    run = json.load(open(tmp_path / policy / "config.json"))
    assert run["obs_keys"] == ["agent_pos", "point_cloud"] and run["task"] == DP3_TASK
    assert dict(map(tuple, run["policy"]["obs_shapes"])) == {"agent_pos": [9], "point_cloud": [16, 3]}


def test_dp3_zarr_evaluation_needs_a_simulator(dp3_zarr, tmp_path):
    from trainers.train.loop import train
    from trainers.train.config import TrainConfig

    path, _ = dp3_zarr
    cfg = TrainConfig(dataset=str(path), out=str(tmp_path / "e"), steps=4, batch_size=4, down_dims=(16, 32), eval_every=2,
                      device="cpu", threads=1)
    with pytest.raises(DatasetError, match=r"--eval-every \(evaluation in the simulator\) needs a simulator state"):
        train(cfg, progress=False)
    assert not (tmp_path / "e" / "checkpoints").exists()
    from fgo_studio.data.sim_env import make_dataset_env

    with pytest.raises(DatasetError, match="no 'sim_state'"):
        make_dataset_env(DP3_TASK)
