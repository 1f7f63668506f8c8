"""Stack Three (MimicGen's task on robosuite 1.5): the success check on hand-placed cubes, the
scripted expert on seeded episodes, the grasp-axis choice, and ``generate`` with point clouds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fgo_studio.sim.experts.stack_three import clear_grasp_yaw
from fgo_studio.sim.tasks import get_task

os.environ.setdefault("MUJOCO_GL", "egl")
TABLE_Z = 0.8
"""Table top [m] of robosuite's table arena."""


@pytest.fixture(scope="module")
def env():
    from fgo_studio.sim import make_env

    e = make_env("stack_three", obs_mode="lowdim", seed=0)
    yield e
    e.close()


def _place(env, **cubes) -> dict[str, bool]:
    """Put each named cube (``A=(x, y, z)``) at a pose, upright, and return the env's stages."""
    raw = env.raw
    env.reset(seed=0)
    for name, xyz in cubes.items():
        joint = getattr(raw, f"cube{name}").joints[0]
        raw.sim.data.set_joint_qpos(joint, np.r_[xyz, 1.0, 0.0, 0.0, 0.0])
    raw.sim.forward()
    return raw.stages()


def test_task_entry_holds_the_papers_settings():
    spec = get_task("stack_three")
    assert spec.cameras == ("frontview", "robot0_eye_in_hand") and spec.n_points == 512
    assert spec.episode_length == 400 and spec.demos == 50
    assert spec.import_env() == "StackThree"
    import robosuite

    assert "StackThree" in robosuite.ALL_ENVIRONMENTS or "StackThree" in robosuite.environments.base.REGISTERED_ENVS


def test_scene_has_three_cubes_of_the_issue_sizes_and_colours(env):
    from fgo_studio.sim.envs.stack_three import CUBE_HALF, PLACEMENT_RANGE

    from viewers.studio.scene_colors import flat_texture_colors

    model = env.raw.sim.model
    colours = flat_texture_colors(model._model)  # what the studio paints each textured geom
    for name, channel in (("cubeA", 0), ("cubeB", 1), ("cubeC", 2)):  # red, green, blue wood
        gid = model.geom_name2id(f"{name}_g0_vis")
        np.testing.assert_allclose(model.geom_size[gid], [CUBE_HALF[name]] * 3)
        rgb = np.asarray(colours[gid][:3], np.float64)
        assert int(np.argmax(rgb)) == channel and rgb[channel] > 1.3 * np.delete(rgb, channel).max(), (name, rgb)
    assert CUBE_HALF == {"cubeA": 0.02, "cubeB": 0.025, "cubeC": 0.02}
    # placements over several resets stay inside ±0.10 m and the yaw takes many values
    yaws = []
    for s in range(6):
        env.reset(seed=s)
        for c in "ABC":
            bid = getattr(env.raw, f"cube{c}_body_id")
            assert np.all(np.abs(env.raw.sim.data.body_xpos[bid][:2]) <= PLACEMENT_RANGE + 1e-6)
            q = env.raw.sim.data.body_xquat[bid]
            yaws.append(2 * np.arctan2(q[3], q[0]))
    assert np.ptp(np.mod(yaws, 2 * np.pi)) > 3.0
    assert env.obs_shapes["object_state"][0] == 36  # Stack's 23 values plus cube C's pos, quat, C - A and C - eef


def test_success_needs_a_on_b_and_c_on_a(env):
    b = np.array([0.0, 0.0, TABLE_Z + 0.025])
    a = b + [0, 0, 0.025 + 0.02 - 0.001]  # 1 mm into B: in contact
    c = a + [0, 0, 0.02 + 0.02 - 0.001]
    assert _place(env, B=b, A=a, C=c) == {"a_on_b": True, "c_on_a": True}
    assert env.is_success()
    # C beside the stack on the table: A on B holds, C on A does not
    assert _place(env, B=b, A=a, C=[0.1, 0.1, TABLE_Z + 0.02]) == {"a_on_b": True, "c_on_a": False}
    assert not env.is_success()
    # C on A with A on the table (no B under it): touching, but C only 6 cm up (needs 8 cm)
    a_low = np.array([0.1, -0.1, TABLE_Z + 0.02])
    st = _place(env, B=b, A=a_low, C=a_low + [0, 0, 0.039])
    assert st == {"a_on_b": False, "c_on_a": False} and not env.is_success()
    # A held 1 cm above B (lifted, not touching): no
    assert _place(env, B=b, A=a + [0, 0, 0.01], C=[0.1, 0.1, TABLE_Z + 0.02])["a_on_b"] is False
    # the order matters: B on A is not A on B
    assert not _place(env, A=[0, 0, TABLE_Z + 0.02], B=[0, 0, TABLE_Z + 0.04 + 0.025 - 0.001], C=c + [0, 0, 0.01])["a_on_b"]


def test_grasp_axis_keeps_a_finger_off_a_neighbour():
    # cube B 6.6 cm away at 41°: closing along 54° would put a finger on it, so take 144°
    yaw = clear_grasp_yaw(np.radians(54.0), np.zeros(2), [(0.066 * np.array([np.cos(0.72), np.sin(0.72)]), 0.025)])
    assert abs(np.degrees(yaw) - 144.0) < 1e-6
    # no neighbour near: keep the cube's own axis
    assert clear_grasp_yaw(0.3, np.zeros(2), [(np.array([0.3, 0.0]), 0.02)]) == pytest.approx(0.3)


def test_expert_stacks_all_three_clean_and_noisy(env):
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.human_noise import HumanNoise
    from fgo_studio.sim.rollout import record_episode

    expert = make_expert("stack_three")
    ep, ok = record_episode(env, expert, rng=np.random.default_rng(1000), render=False, seed=3)
    assert ok and env.raw.stages() == {"a_on_b": True, "c_on_a": True}
    assert 120 < len(ep["action"]) < 300
    ep, ok = record_episode(env, expert, noise=HumanNoise(), rng=np.random.default_rng(1100), render=False, seed=100)
    assert ok and env.is_success()


def test_generate_writes_a_stack_three_dataset_with_point_clouds(tmp_path):
    out = tmp_path / "st.zarr"
    exe = Path(sys.executable).with_name("fgo-studio")
    r = subprocess.run([str(exe), "generate", "--task", "stack_three", "--episodes", "1", "--seed", "1", "--out", str(out),
                        "--points", "128", "--camera-size", "64", "--no-progress"],
                       capture_output=True, text=True, timeout=600, env={**os.environ, "MUJOCO_GL": "egl"})
    assert r.returncode == 0, r.stderr[-2000:]
    from fgo_studio.data.store import ReplayStore

    store = ReplayStore.open(out)
    assert store.attrs["task"] == "stack_three", json.dumps(store.attrs)[:500]
    ep = store.get_episode(0)
    front = ep["point_cloud_frontview"]
    assert front.shape[1:] == (128, 3) and ep["point_cloud_robot0_eye_in_hand"].shape[1:] == (128, 3)
    assert ep["object_state"].shape[1] == 36 and len(front) == len(ep["action"])
    # the first frame's clouds have points on cube B (5 cm) where the state puts it, and none
    # outside the crop box
    both = np.concatenate([front[0], ep["point_cloud_robot0_eye_in_hand"][0]])
    assert np.min(np.linalg.norm(both - ep["object_state"][0, 7:10], axis=1)) < 0.035
    lo, hi = get_task("stack_three").crop_box
    assert np.all((both >= lo - 1e-6) & (both <= hi + 1e-6))


def test_bench_sim_covers_stack_three(capsys):
    from fgo_studio.sim.bench import main

    assert main(["--task", "stack_three", "--steps", "3", "--episodes", "0", "--json"], prog="fgo-studio bench sim") == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["task"] == "stack_three" and res["n_points"] == 512
    assert res["steps_per_s_no_render"] > 0 and res["steps_per_s_pointcloud"] > 0
    assert all(res["per_camera"][c]["points_in_box"] > 512 for c in ("frontview", "robot0_eye_in_hand"))
