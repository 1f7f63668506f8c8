"""Adroit Hammer, Door and Pen on gymnasium-robotics: env, DP3's observations and crop, success,
state round trip, experts, recording (real simulator and renderer throughout)."""

import numpy as np
import pytest

from fgo_studio.errors import ConfigError


@pytest.fixture(scope="module")
def door():
    from fgo_studio.sim import make_env

    env = make_env("adroit_door", obs_mode="pointcloud", seed=0)
    yield env
    env.close()


def test_registry_entries_follow_dp3():
    from fgo_studio.sim.tasks import get_task

    for name, cam, A in (("adroit_hammer", "top", 26), ("adroit_door", "top", 28), ("adroit_pen", "vil_camera", 24)):
        spec = get_task(name)
        assert spec.cameras == (cam,) and spec.n_points == 512 and spec.demos == 10
        assert spec.env_factory == "fgo_studio.sim.envs.adroit:make_adroit_env"
        assert spec.action_space != "abs_pos3_rot6d_gripper1"
    assert [get_task(n).episode_length for n in ("adroit_hammer", "adroit_door", "adroit_pen")] == [100, 100, 50]


def test_door_observations_cameras_and_actions(door):
    from fgo_studio.sim.envs.adroit import ACTION_REPEAT

    assert door.obs_shapes == {"agent_pos": (24,), "point_cloud_top": (512, 3)}
    obs = door.observe()
    q = door.raw.data.qpos
    np.testing.assert_allclose(obs["agent_pos"], q[4:-2].astype(np.float32))  # DP3: qpos[4:-2], the hand
    m = door.sim.model
    cid = m.camera_name2id("top")
    np.testing.assert_allclose(door.raw.data.cam_xpos[cid], [0.0, 0.0, 1.5], atol=1e-9)  # DP3's top camera
    assert door.action_dim == 28 and ACTION_REPEAT == 2
    t0 = door.raw.data.time
    door.step(door.current_action(), observe=False)
    assert door.raw.data.time - t0 == pytest.approx(ACTION_REPEAT * 5 * 0.002)  # 20 ms per action
    with pytest.raises(ConfigError, match=r"shape \(28,\)"):
        door.step(np.zeros(10))


def test_dp3_crop_removes_the_table_and_keeps_the_door(door):
    from fgo_studio.sim.envs.adroit_scene import dp3_crop_mask, dp3_frame

    sim = door.sim
    pts = door.pipeline.cameras.world_points("top")
    p = dp3_frame(pts, sim.model._model, sim.data._data, door.scene)
    # DP3's chain reduces to a rigid motion for Door: (-x, -y, z - 0.5) (camera 0's tilt cancels its transform)
    np.testing.assert_allclose(p, np.c_[-pts[:, 0], -pts[:, 1], pts[:, 2] - 0.5], atol=2e-3)
    keep = dp3_crop_mask(pts, sim.model._model, sim.data._data, door.scene)
    lo, hi = door.spec.crop_box
    assert (keep == np.all((pts > lo) & (pts < hi), axis=1)).mean() > 0.999  # the task's world box is the same crop
    assert (pts[:, 2] < 0.001).sum() > 1000 and keep.sum() > 512  # the table is seen, and cropped away
    cloud = door.observe()["point_cloud_top"]
    assert cloud.min(axis=0)[2] > 0.001
    assert (cloud[:, 1] > 0.2).sum() > 100  # points on the door panel (y = 0.28 m)


def test_success_info_and_state_round_trip(door):
    door.reset(seed=3)
    s3 = door.get_state()
    door.reset(seed=4)
    assert not np.allclose(door.get_state()[-3:], s3[-3:])  # the door's frame position is drawn at reset
    door.set_state(s3)
    np.testing.assert_array_equal(door.get_state(), s3)
    assert not door.is_success()
    s = s3.copy()
    m = door.raw.model
    s[1 + door.raw.door_hinge_addrs] = 1.45  # the door open past gymnasium-robotics' 1.35 rad
    door.set_state(s)
    assert door.is_success()
    _, info = door.step(door.current_action(), observe=False)
    assert info["success"] is True
    with pytest.raises(ConfigError, match="shape"):
        door.set_state(s[:-1])
    assert m.nq == 30


def test_door_expert_turns_the_lever_and_opens_the_door(door):
    from fgo_studio.sim.experts import make_expert

    door.reset(seed=1000)
    ex = make_expert("adroit_door")
    ex.reset(door, np.random.default_rng(0))
    d = door.raw.data
    start = np.linalg.norm(d.site_xpos[door.palm_site] - d.site_xpos[door.raw.handle_site_id])
    latch, phases, success = 0.0, [], False
    for _ in range(door.spec.episode_length):
        _, info = door.step(ex.act(door), observe=False)
        latch = max(latch, float(d.qpos[-1]))
        phases.append(ex.phase_name)
        if info["success"]:
            success = True
            break
    assert start > 0.3 and latch > 1.2  # the hand came to the lever and turned it past the latch
    assert success and "away" in phases and float(d.qpos[door.raw.door_hinge_addrs]) >= 1.35


def test_hammer_expert_lifts_the_hammer_and_drives_the_nail():
    from fgo_studio.sim import make_env
    from fgo_studio.sim.experts import make_expert

    with make_env("adroit_hammer", obs_mode="lowdim", seed=0) as env:
        env.reset(seed=1000)
        ex = make_expert("adroit_hammer")
        ex.reset(env, np.random.default_rng(0))
        r, d = env.raw, env.raw.data
        z0, lifted, success = float(d.xpos[r.obj_body_id][2]), 0.0, False
        for _ in range(env.spec.episode_length):
            _, info = env.step(ex.act(env), observe=False)
            lifted = max(lifted, float(d.xpos[r.obj_body_id][2]) - z0)
            if info["success"]:
                success = True
                break
        assert lifted > 0.1 and ex.phase_name == "push"  # the hammer left the table in the hand
        assert success and np.linalg.norm(d.site_xpos[r.target_obj_site_id] - d.site_xpos[r.goal_site_id]) < 0.01


def test_rollout_without_action_delta_and_recording_by_hand_is_off(door):
    from fgo_studio.data.generate import generate_dataset
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.rollout import record_episode
    from recorders.session import RecordingSession

    ep, _ = record_episode(door, make_expert("adroit_door"), seed=5, render=True, max_steps=3, stop_on_success=False)
    assert ep["action"].shape == (3, 28) and ep["agent_pos"].shape == (3, 24) and "action_delta" not in ep
    assert ep["point_cloud_top"].shape == (3, 512, 3) and ep["sim_state"].shape == (3, 64)
    np.testing.assert_allclose(ep["timestamp"], [0.0, 0.02, 0.04])
    with pytest.raises(ConfigError, match="noise 'none'"):
        generate_dataset("adroit_door", 1, noise="human", out="/nonexistent/x.zarr", progress=False)
    with pytest.raises(ConfigError, match="recording by hand is off"):
        RecordingSession(door, source=None)


@pytest.mark.parametrize("task,slice_,nq,cam,pos", [
    ("adroit_hammer", (2, 7), 33, "top", (0.0, 0.0, 1.1)),
    ("adroit_pen", (0, 6), 30, "vil_camera", (0.0, -0.8, 0.8)),
])
def test_hammer_and_pen_build_with_dp3_cameras(task, slice_, nq, cam, pos):
    from fgo_studio.sim import make_env
    from fgo_studio.sim.experts import make_expert

    with make_env(task, obs_mode="lowdim", seed=0) as env:
        obs = env.observe()
        q = env.raw.data.qpos
        assert len(q) == nq
        np.testing.assert_allclose(obs["agent_pos"], q[slice_[0]:nq - slice_[1]].astype(np.float32))
        np.testing.assert_allclose(env.raw.data.cam_xpos[env.sim.model.camera_name2id(cam)], pos, atol=1e-9)
        ex = make_expert(task)
        ex.reset(env)
        for _ in range(3):
            _, info = env.step(ex.act(env), observe=False)
        assert info["t"] == 3 and isinstance(info["success"], bool)


def test_recorded_episode_stores_and_exports_in_dp3_layout(door, tmp_path):
    """The store and DP3 export take an Adroit episode as they are (24-D state, 28-D action)."""
    import zarr

    from fgo_studio.data.export_dp3 import export_dp3
    from fgo_studio.data.render import render_attrs
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.rollout import record_episode

    ep, _ = record_episode(door, make_expert("adroit_door"), seed=6, render=True, max_steps=4, stop_on_success=False)
    src = tmp_path / "door.zarr"
    with ReplayStore.create(src, {"task": "adroit_door", "control_rate": 50.0, "action_space": door.spec.action_space,
                                  "source": "scripted", "render": render_attrs(door.spec)}) as store:
        store.append_episode(ep)
    with ReplayStore.open(src) as store:
        assert store.n_episodes == 1 and "action_delta" not in store.keys()
        states = np.asarray(store.get_episode(0, ["sim_state"])["sim_state"])
    door.set_state(states[2])  # a stored state rebuilds the observation bit for bit
    np.testing.assert_array_equal(door.observe()["point_cloud_top"], ep["point_cloud_top"][2])
    out = export_dp3(src, tmp_path / "dp3.zarr", progress=False)
    root = zarr.open(str(tmp_path / "dp3.zarr"), mode="r")
    assert root["data/point_cloud"].shape == (4, 512, 3) and root["data/state"].shape == (4, 24)
    assert root["data/action"].shape == (4, 28) and list(root["meta/episode_ends"][:]) == [4]
    assert list(out["state_dim"]) == [24] and list(out["action_dim"]) == [28]


def test_studio_shows_the_hand_scene(tmp_path):
    """The studio's mjviser scene is built on the Adroit model with the objects' group shown, and
    the Simulation tab steps the task's expert (real viser server on 127.0.0.1)."""
    from viewers.panels.simulation import SimulationPanel
    from viewers.studio.app import StudioApp

    app = StudioApp(task="adroit_door", port=0, verbose=False, workspace=tmp_path / "ws", panels=[SimulationPanel])
    try:
        assert app.scene.geom_groups_visible[:3] == [True, True, True]  # door and table are group 0
        assert app.scene.mj_model.ncam == 3  # fixed, vil_camera and DP3's top
        sim = app.panel("Simulation")
        info = app.worker.submit(sim.step).result(timeout=60)
        assert info["t"] == 1 and sim.expert is not None and sim.expert.phase_name == "over"
    finally:
        app.close()
