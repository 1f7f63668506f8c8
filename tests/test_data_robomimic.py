"""robosuite and robomimic files: one recorded with robosuite's own DataCollectionWrapper and
gathered by its collect_human_demonstrations code (absolute controller), one written in
robomimic's documented layout with h5py (env_args, action_dict in the base frame, mask/ filter
keys, a model_file with a bigger cube)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re

import h5py
import numpy as np
import pytest

from fgo_studio.data.import_robosuite import import_robosuite
from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore
from fgo_studio.data.windows import dataset_splits
from fgo_studio.sim.actions import axis_angle_from_matrix, make_abs10


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """demo.hdf5 from robosuite's DataCollectionWrapper + gather_demonstrations_as_hdf5: the
    scripted Lift expert driving our absolute, world-frame OSC_POSE controller."""
    from robosuite.scripts.collect_human_demonstrations import gather_demonstrations_as_hdf5
    from robosuite.wrappers import DataCollectionWrapper

    from fgo_studio.data.sim_env import make_dataset_env
    from fgo_studio.sim.env import osc_absolute_controller_config
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.rollout import record_episode

    root = tmp_path_factory.mktemp("collect")
    env = make_dataset_env("lift", obs_mode="lowdim")
    raw = env.raw
    env.raw = DataCollectionWrapper(raw, str(root / "raw"))  # every step goes through robosuite's recorder
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            ep, ok = record_episode(env, make_expert("lift"), seed=1)
            env.raw.close()  # flushes the last states to disk
    finally:
        env.raw = raw
        env.close()
    assert ok
    info = json.dumps({"env_name": "Lift", "robots": ["Panda"], "controller_configs": osc_absolute_controller_config()})
    with contextlib.redirect_stdout(io.StringIO()):
        gather_demonstrations_as_hdf5(str(root / "raw"), str(root), info)
    return root / "demo.hdf5", ep


def test_data_collection_wrapper_file_imports_with_absolute_actions(collected, tmp_path):
    path, ep = collected
    r = import_robosuite(path, tmp_path / "abs.zarr", obs_mode="lowdim", progress=False)
    assert r["n_episodes"] == 1 and r["action_source"] == {"demo_1": "actions (absolute controller)"}
    s = ReplayStore.open(tmp_path / "abs.zarr")
    assert s.attrs["import"]["input_type"] == "absolute" and "action_delta" not in s.keys()
    got = s.get_episode(0)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(got[SIM_STATE_KEY], f["data/demo_1/states"][:])
    # the wrapper saw exactly our absolute actions; imported as absolute, they come back unchanged
    T = len(got["action"])
    assert T == len(ep["action"])
    np.testing.assert_allclose(got["action"], ep["action"], atol=2e-6)
    np.testing.assert_allclose(got["agent_pos"], ep["agent_pos"], atol=1e-5)


def _bigger_cube(xml: str, half: float) -> str:
    return re.sub(r'(<geom name="cube_g0(?:_vis)?" size=")[^"]*"', rf'\g<1>{half} {half} {half}"', xml)


@pytest.fixture(scope="module")
def robomimic_file(tmp_path_factory):
    """robomimic layout: env_args + total, no 'env'; demo attrs num_samples + model_file; delta
    actions plus action_dict abs targets in the robot-base frame; mask/train and mask/valid."""
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    with contextlib.redirect_stdout(io.StringIO()):
        ctrl = load_composite_controller_config(controller="BASIC", robot="Panda")  # delta, base frame
    np.random.seed(0)
    env = suite.make("Lift", robots="Panda", controller_configs=ctrl, has_renderer=False, has_offscreen_renderer=False,
                     use_camera_obs=False, control_freq=20, hard_reset=False)
    sim = env.sim
    bid = sim.model.body_name2id("robot0_base")
    path = tmp_path_factory.mktemp("robomimic") / "low_dim.hdf5"
    rng = np.random.default_rng(0)
    truth = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {
            "robots": ["Panda"], "controller_configs": ctrl, "control_freq": 20, "has_renderer": False}})
        total = 0
        for n in range(3):
            env.reset()
            p0, R0 = np.array(sim.data.body_xpos[bid]), np.array(sim.data.body_xmat[bid]).reshape(3, 3)
            states, actions, world = [], [], []
            for t in range(6):
                states.append(sim.get_state().flatten())
                a = np.concatenate([rng.uniform(-0.5, 0.5, 6), [1.0 if t > 3 else -1.0]])
                actions.append(a)
                # an absolute target in the world frame, stored as robomimic does: base frame
                R_w = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float) @ _rz(0.1 * t + n)
                world.append(make_abs10(np.array([-0.1 + 0.01 * t, 0.02 * n, 1.0]), R_w, a[6]))
                env.step(a)
            g = data.create_group(f"demo_{n}")
            xml = env.sim.model.get_xml()
            g.attrs["model_file"] = _bigger_cube(xml, 0.06) if n == 2 else xml
            g.attrs["num_samples"] = 6
            g.create_dataset("states", data=np.array(states))
            g.create_dataset("actions", data=np.array(actions))
            ad = g.create_group("action_dict")
            w = np.array(world)
            R_ws = np.stack([np.stack([w[t, 3:6], w[t, 6:9], np.cross(w[t, 3:6], w[t, 6:9])], axis=1) for t in range(6)])
            ad.create_dataset("abs_pos", data=(w[:, :3] - p0) @ R0)  # R0^T (p - p0), row-wise
            ad.create_dataset("abs_rot_axis_angle", data=axis_angle_from_matrix(np.einsum("ji,tjk->tik", R0, R_ws)))
            ad.create_dataset("gripper", data=np.array(actions)[:, 6:7])
            total += 6
            truth[n] = (np.array(states), w)
        data.attrs["total"] = total
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array([b"demo_0", b"demo_2"]))
        mask.create_dataset("valid", data=np.array([b"demo_1"]))
    env.close()
    return path, truth


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_robomimic_file_imports(robomimic_file, tmp_path):
    path, truth = robomimic_file
    out = tmp_path / "rm.zarr"
    r = import_robosuite(path, out, obs_mode="lowdim", progress=False)
    assert r["task"] == "lift" and r["n_episodes"] == 3
    assert set(r["action_source"].values()) == {"action_dict (abs_pos, abs_rot, gripper)"}
    s = ReplayStore.open(out)
    assert s.attrs["import"]["layout"] == "robomimic" and s.attrs["import"]["ref_frame"] == "base"
    for n in range(3):
        ep = s.get_episode(n)
        np.testing.assert_array_equal(ep[SIM_STATE_KEY], truth[n][0])
        np.testing.assert_allclose(ep["action"], truth[n][1], atol=1e-5)  # base frame -> world, absolute kept absolute
        assert ep["action_delta"].shape == (6, 7)
    # masks become splits, and the trainer's split follows them
    assert s.attrs["splits"] == {"train": [0, 2], "valid": [1]}
    assert dataset_splits(s, val_ratio=0.5, seed=1) == ([0, 2], [1])
    # the bigger cube of demo_2's model_file is used; the other demos match a model we compile
    notes = r["model_notes"]
    assert notes["demo_2"].startswith("scene rebuilt from model_file")
    assert s.attrs["episode_models"] == {"2": os.path.join("models", "demo_2.xml")}
    assert 'size="0.06 0.06 0.06"' in (out / "models" / "demo_2.xml").read_text()


def test_changed_model_file_object_size_is_honoured_in_point_clouds(robomimic_file, tmp_path):
    """Re-rendered clouds of the demo with a 12 cm cube reach higher above the cube than the others."""
    from fgo_studio.data.render import render_dataset

    path, truth = robomimic_file
    out = tmp_path / "rm.zarr"
    import_robosuite(path, out, obs_mode="none", progress=False)
    render_dataset(str(out), cameras=("frontview",), n_points=256, camera_size=64, progress=False)
    s = ReplayStore.open(out)
    top = []
    for n in range(3):
        cloud = s.get_episode(n)["point_cloud_frontview"][0]
        cube_xy = truth[n][0][0][1 + 9:1 + 11]  # state = [time, qpos (7 arm, 2 gripper, cube free joint), qvel]
        cube_z = truth[n][0][0][1 + 11]
        # around the cube, below the gripper (which starts ~0.2 m above it)
        near = cloud[(np.linalg.norm(cloud[:, :2] - cube_xy, axis=1) < 0.05) & (cloud[:, 2] < cube_z + 0.1)]
        top.append(float(near[:, 2].max()))
    # a 2.1 cm half-size cube tops out ~2 cm above its centre, the 6 cm one ~6 cm
    assert top[2] > max(top[0], top[1]) + 0.02, top
    assert all(t < truth[n][0][0][1 + 11] + 0.03 for n, t in enumerate(top[:2])), top


def test_robomimic_cannot_compile_model_is_reported(robomimic_file, tmp_path):
    path, _ = robomimic_file
    broken = tmp_path / "broken.hdf5"
    with h5py.File(path, "r") as src, h5py.File(broken, "w") as dst:
        src.copy("data", dst)
        src.copy("mask", dst)
        dst["data/demo_0"].attrs["model_file"] = "<mujoco><worldbody><geom type='box' size='1'/></worldbody>"
    r = import_robosuite(broken, tmp_path / "b.zarr", obs_mode="lowdim", progress=False)
    assert r["model_notes"]["demo_0"].startswith("cannot rebuild the scene from model_file")
    assert "FGO Studio's model" in r["model_notes"]["demo_0"]


def test_import_cli_reports_actions_models_and_splits(robomimic_file, tmp_path, capsys):
    from fgo_studio.cli import main

    path, _ = robomimic_file
    assert main(["dataset", "import-robosuite", str(path), str(tmp_path / "c.zarr"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "3 episodes of task 'lift'" in out
    assert "actions: action_dict (abs_pos, abs_rot, gripper) (3 demos)" in out
    assert "model: scene rebuilt from model_file (it differs from FGO Studio's model) (1 demos: demo_2)" in out
    assert "splits: train (2 episodes), valid (1 episodes)" in out
