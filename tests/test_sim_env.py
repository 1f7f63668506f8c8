"""The real robosuite Lift env: world-frame point clouds, absolute actions, state rebuild, experts."""

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError, ObservationError
from fgo_studio.sim import TASKS, make_env
from fgo_studio.sim.experts import make_expert
from fgo_studio.sim.human_noise import HumanNoise, HumanNoiseParams
from fgo_studio.sim.rollout import record_episode

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="module")
def pc_env():
    env = make_env("lift", obs_mode="pointcloud", seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def low_env():
    env = make_env("lift", obs_mode="lowdim", seed=0)
    yield env
    env.close()


def _cube(env):
    obs = env.pipeline.robosuite_obs()
    R = Rotation.from_quat(obs["cube_quat"]).as_matrix()
    return obs["cube_pos"], R


def test_point_clouds_are_world_frame_cropped_and_see_the_cube(pc_env):
    env = pc_env
    obs = env.reset(seed=1)
    spec = env.spec
    assert set(obs) == set(env.obs_shapes) == {"agent_pos", *spec.point_cloud_keys()}
    lo, hi = spec.crop_box
    c, R = _cube(env)
    for key in spec.point_cloud_keys():
        pc = obs[key]
        assert pc.shape == (spec.n_points, 3) and pc.dtype == np.float32
        assert np.all(pc >= lo - 1e-6) and np.all(pc <= hi + 1e-6)
        # points on the cube's surface: inside its 2 cm half-size box, expressed in the cube frame
        local = (pc - c) @ R
        on_cube = np.all(np.abs(local) < 0.02 + 0.004, axis=1)
        assert on_cube.sum() >= 5, key
        assert np.min(np.linalg.norm(pc - c, axis=1)) < 0.025  # some point within ~2 cm of cube_pos
    # both cameras agree on where the cube's top face is (world frame, no per-frame rescaling)
    tops = []
    for key in spec.point_cloud_keys():
        local = (obs[key] - c) @ R
        on = np.all(np.abs(local) < 0.024, axis=1)
        tops.append(obs[key][on][:, 2].max())
    np.testing.assert_allclose(tops, c[2] + 0.02, atol=0.006)


def test_lowdim_obs_and_proprioception_match_robosuite(low_env):
    env = low_env
    obs = env.reset(seed=2)
    assert set(obs) == {"agent_pos", "object_state"}
    assert env.obs_shapes == {"agent_pos": (16,), "object_state": (10,)}
    rs = env.pipeline.robosuite_obs()
    np.testing.assert_allclose(obs["agent_pos"][:3], rs["robot0_eef_pos"], atol=1e-6)
    q = rs["robot0_eef_quat_site"]
    q = q if q @ obs["agent_pos"][3:7] >= 0 else -q
    np.testing.assert_allclose(obs["agent_pos"][3:7], q, atol=1e-5)
    np.testing.assert_allclose(obs["agent_pos"][7:9], rs["robot0_gripper_qpos"], atol=1e-6)
    np.testing.assert_allclose(obs["agent_pos"][9:], rs["robot0_joint_pos"], atol=1e-6)
    np.testing.assert_allclose(obs["object_state"], rs["object-state"], atol=1e-6)
    np.testing.assert_allclose(env.joint_positions(), rs["robot0_joint_pos"])


def test_absolute_action_targets_robot0_eef_pos_in_world_frame(low_env):
    env = low_env
    env.reset(seed=3)
    start = env.current_action()
    for _ in range(10):
        env.step(start, observe=False)
    np.testing.assert_allclose(env.eef_pose()[0], start[:3], atol=2e-3)  # holding the pose holds it
    target = start.copy()
    target[:3] += [0.06, -0.04, 0.05]
    for _ in range(30):
        obs, info = env.step(target)
    np.testing.assert_allclose(obs["agent_pos"][:3], target[:3], atol=5e-3)
    np.testing.assert_allclose(env.pipeline.robosuite_obs()["robot0_eef_pos"], target[:3], atol=5e-3)
    # rotation: turn 30 degrees about world z; the eef (grip_site) frame follows
    R_goal = Rotation.from_euler("z", 30, degrees=True).as_matrix() @ env.eef_pose()[1]
    rot_target = np.r_[target[:3], R_goal[:, 0], R_goal[:, 1], -1.0]
    for _ in range(40):
        env.step(rot_target, observe=False)
    err = Rotation.from_matrix(env.eef_pose()[1] @ R_goal.T).magnitude()
    assert np.degrees(err) < 2.0
    assert info["action_delta"].shape == (7,)


def test_reset_is_seeded(low_env):
    a = low_env.reset(seed=5)["object_state"]
    b = low_env.reset(seed=6)["object_state"]
    c = low_env.reset(seed=5)["object_state"]
    np.testing.assert_array_equal(a, c)
    assert not np.allclose(a[:3], b[:3])


def test_record_then_rebuild_from_state_reproduces_live_observations(pc_env):
    env = pc_env
    noise = HumanNoise(HumanNoiseParams())
    ep, _ = record_episode(env, make_expert("lift"), noise=noise, rng=np.random.default_rng(0), render=True, seed=7, max_steps=12)
    T = len(ep["action"])
    assert T == 12
    for k, v in ep.items():
        assert len(v) == T, k
    assert ep["action"].shape == (T, 10) and ep["action_delta"].shape == (T, 7)
    assert ep["sim_state"].dtype == np.float64 and ep["sim_state"].shape[1] == env.get_state().shape[0]
    np.testing.assert_allclose(np.diff(ep["timestamp"]), 0.05)
    env.reset(seed=99)  # somewhere else entirely
    for t in (0, 5, 11):
        env.set_state(ep["sim_state"][t])
        obs = env.observe()
        for key in env.spec.point_cloud_keys():
            np.testing.assert_array_equal(obs[key], ep[key][t])
        np.testing.assert_array_equal(obs["agent_pos"], ep["agent_pos"][t])
        np.testing.assert_allclose(env.pipeline.object_state(), ep["object_state"][t], atol=0)


def test_nan_depth_raises_and_nothing_is_returned(pc_env, monkeypatch):
    env = pc_env
    renderer = env.pipeline.cameras.renderer("frontview")
    real_render = renderer.render

    def render_with_a_nan_pixel():
        d = np.array(real_render(), copy=True)
        d[3, 4] = np.nan
        return d

    monkeypatch.setattr(renderer, "render", render_with_a_nan_pixel)
    with pytest.raises(ObservationError, match="NaN"):
        env.observe()
    with pytest.raises(ObservationError, match="NaN"):
        record_episode(env, make_expert("lift"), render=True, seed=0, max_steps=3)


def test_bad_input_errors(low_env):
    with pytest.raises(ConfigError, match="available"):
        make_env("cartwheel")
    with pytest.raises(ConfigError, match="shape"):
        low_env.set_state(np.zeros(3))
    with pytest.raises(ConfigError, match=r"shape \(10,\)"):
        low_env.step(np.zeros(7))


def _success_rate(env, task, n, noise, seed0=0):
    expert = make_expert(task)
    wins = 0
    for s in range(n):
        nz = HumanNoise(HumanNoiseParams()) if noise else None
        _, ok = record_episode(env, expert, noise=nz, rng=np.random.default_rng(1000 + s), render=False, seed=seed0 + s)
        wins += ok
    return wins / n


def test_lift_expert_succeeds_clean_and_noisy(low_env):
    assert _success_rate(low_env, "lift", 2, noise=False) == 1.0
    assert _success_rate(low_env, "lift", 2, noise=True, seed0=10) == 1.0


def test_noisy_actions_have_more_high_frequency_energy(low_env):
    from scipy.fft import dct

    def hf(ep):
        pos = ep["action"][:, :3]
        return np.mean([np.sum(dct(pos[s : s + 16], axis=0, norm="ortho")[8:] ** 2) for s in range(0, len(pos) - 16, 4)])

    clean, _ = record_episode(low_env, make_expert("lift"), render=False, seed=20)
    noisy, _ = record_episode(low_env, make_expert("lift"), noise=HumanNoise(), rng=np.random.default_rng(0), render=False, seed=20)
    assert hf(noisy) > 5 * hf(clean)


CLEAN_SUCCESS = {"square": 0.90, "stack_three": 0.90, "adroit_door": 0.80, "adroit_hammer": 0.80}
"""Clean success targets below the default 95 % (Square: the nut must pass a peg with 7 mm
clearance; Stack Three: two pick-and-places in one episode, issue #24's target; Adroit Door and Hammer: issue #24's 80 %)."""


EPISODES = {"three_piece_assembly": 10}
"""Episodes per check where 20 would not fit CI's slow suite: a Three Piece Assembly episode is
300–400 control steps of a heavier scene (docs/tasks.md has the 20-episode figures: 20/20 clean,
19/20 noisy)."""


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_success_rates(task):
    from fgo_studio.sim.experts import expert_tasks

    if task not in expert_tasks():
        pytest.skip(f"no scripted expert for {task}")
    if task == "adroit_pen":
        pytest.skip("adroit_pen: the scripted Pen expert reaches 0/20 (its goals need finger gaiting; docs/tasks.md); "
                    "demonstrations come from `generate --expert dapg:FILE.npz`")
    env = make_env(task, obs_mode="lowdim", seed=0)
    try:
        n = EPISODES.get(task, 20)
        assert _success_rate(env, task, n, noise=False) >= CLEAN_SUCCESS.get(task, 0.95)
        if TASKS[task].env_factory:
            return  # the human-likeness noise is refused for the hand's joint targets (docs/tasks.md)
        assert _success_rate(env, task, n, noise=True, seed0=100) >= 0.80
    finally:
        env.close()


def test_osmesa_backend_gives_the_same_world_frame_cloud(pc_env, tmp_path):
    """The OSMesa fallback (a real subprocess with MUJOCO_GL=osmesa) sees the same geometry as EGL."""
    import subprocess
    import sys

    out = tmp_path / "pc.npy"
    code = (
        "import numpy as np\n"
        "from fgo_studio.sim import make_env\n"
        "from fgo_studio.sim.gl import ensure_headless_gl\n"
        "env = make_env('lift', obs_mode='pointcloud', seed=0)\n"
        "assert ensure_headless_gl() == 'osmesa'\n"
        "np.save(r'%s', env.reset(seed=4)['point_cloud_frontview'])\n" % out
    )
    env_vars = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    r = subprocess.run([sys.executable, "-c", code], env=env_vars, capture_output=True, text=True, timeout=180)
    if r.returncode != 0 and "glGetError" in r.stderr:
        pytest.skip("libosmesa6 is not installed")
    assert r.returncode == 0, r.stderr[-2000:]
    theirs = np.load(out)
    mine = pc_env.reset(seed=4)["point_cloud_frontview"]
    d = np.linalg.norm(mine[:, None, :] - theirs[None, :, :], axis=-1)
    chamfer = 0.5 * (d.min(1).mean() + d.min(0).mean())
    assert chamfer < 0.005


def test_depth_shows_visual_geoms_only_and_matches_robosuites_depth(pc_env):
    """Our depth equals robosuite's own render (get_real_depth_map) where only visual geoms are
    drawn, and invisible sites / collision hulls never reach the point cloud."""
    import mujoco
    from robosuite.utils.binding_utils import MjRenderContextOffscreen
    from robosuite.utils.camera_utils import get_real_depth_map

    env = pc_env
    env.reset(seed=1)
    sim = env.raw.sim
    cams = env.pipeline.cameras
    ours = cams.depth("frontview")
    size = env.spec.size_of("frontview")
    if sim._render_context_offscreen is None:
        sim.add_render_context(MjRenderContextOffscreen(sim, device_id=-1))
    ctx = sim._render_context_offscreen
    ctx.vopt.geomgroup[:] = 0
    ctx.vopt.geomgroup[1] = 1
    ctx.vopt.sitegroup[:] = 0
    _, dep = sim.render(camera_name="frontview", width=size, height=size, depth=True)
    theirs = get_real_depth_map(sim, dep)[::-1]  # robosuite's images are upside down
    np.testing.assert_allclose(np.median(np.abs(theirs - ours)), 0.0, atol=0.003)
    # inside the workspace box both depth maps give the same world points (a few edge pixels and
    # the float32 z-buffer precision of robosuite's path differ)
    from fgo_studio.sim.pointcloud import crop_to_box, depth_to_world

    K, T = cams.intrinsics("frontview"), cams.extrinsics("frontview")
    lo, hi = env.spec.crop_box
    a = crop_to_box(depth_to_world(ours, K, T), lo, hi)
    b = crop_to_box(depth_to_world(theirs, K, T), lo, hi)
    assert abs(len(a) - len(b)) < 0.05 * len(a)
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    assert 0.5 * (d.min(1).mean() + d.min(0).mean()) < 0.003
    # hiding the markers matters: with sites and collision geoms drawn, pixels change
    r = cams.renderer("frontview")
    r.update_scene(sim.data._data, camera="frontview", scene_option=mujoco.MjvOption())
    assert (np.abs(np.array(r.render()) - ours) > 1e-4).sum() > 50
