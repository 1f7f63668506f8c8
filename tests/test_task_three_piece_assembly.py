"""Three Piece Assembly (MimicGen's task on robosuite 1.5): the pieces' geometry and placement,
the success check on hand-placed pieces, the scripted expert on a seeded episode, ``bench sim``
and ``generate`` with point clouds."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fgo_studio.sim.tasks import get_task

os.environ.setdefault("MUJOCO_GL", "egl")
TABLE_Z = 0.8
"""Table top [m] of robosuite's table arena."""
YAW90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
"""wxyz quaternion of a 90° turn about z (the pieces' start yaw)."""


@pytest.fixture(scope="module")
def env():
    from fgo_studio.sim import make_env

    e = make_env("three_piece_assembly", obs_mode="lowdim", seed=0)
    yield e
    e.close()


def _place(env, **pieces) -> dict[str, bool]:
    """Put each named piece (``piece_1=(x, y, z)`` or ``(x, y, z, quat_wxyz)``) at a pose and
    return the env's stages (no physics step: the check reads the poses as placed)."""
    raw = env.raw
    env.reset(seed=0)
    for name, pose in pieces.items():
        pose = np.asarray(pose, np.float64)
        q = pose[3:] if len(pose) == 7 else (np.array([1.0, 0, 0, 0]) if name == "base" else YAW90)
        raw.sim.data.set_joint_qpos(getattr(raw, name).joints[0], np.r_[pose[:3], q])
    raw.sim.forward()
    return raw.stages()


def test_task_entry_holds_the_papers_settings():
    spec = get_task("three_piece_assembly")
    assert spec.cameras == ("frontview", "robot0_eye_in_hand") and spec.n_points == 512
    assert spec.episode_length == 500 and spec.demos == 50
    assert spec.import_env() == "ThreePieceAssembly"
    lo, hi = spec.crop_box
    assert np.all(lo[:2] <= -0.22 - 0.085) and np.all(hi[:2] >= 0.22 + 0.085)  # a piece's half diagonal beyond the range


def test_pieces_are_the_box_patterns_of_the_issue(env):
    from fgo_studio.sim.envs.three_piece_assembly import PLACEMENT_RANGE, UNIT, half_extent

    from viewers.studio.scene_colors import flat_texture_colors

    raw = env.raw
    model = raw.sim.model
    boxes = {n: [g for g in getattr(raw, n).contact_geoms] for n in ("base", "piece_1", "piece_2")}
    assert {n: len(g) for n, g in boxes.items()} == {"base": 16, "piece_1": 15, "piece_2": 22}  # ring, plate + ridge, legs + plate + knob
    for name, geoms in boxes.items():
        for g in geoms:
            np.testing.assert_allclose(model.geom_size[model.geom_name2id(g)], [UNIT[name]] * 3)
    assert UNIT == {"base": 0.019, "piece_1": 0.017, "piece_2": 0.02}
    # piece 1's plate (0.102 m) fits the base's hole (0.114 m); piece 2's legs straddle the ridge
    assert 2 * half_extent("piece_1")[0] < 3 * 2 * UNIT["base"] and 2 * UNIT["piece_2"] > 2 * UNIT["piece_1"]
    masses = {n: model.body_mass[raw.obj_body_id[n]] for n in ("base", "piece_1", "piece_2")}
    np.testing.assert_allclose(masses["base"], 16 * (2 * 0.019) ** 3 * 1e4, rtol=1e-6)  # density 1e4
    np.testing.assert_allclose(masses["piece_1"], 15 * (2 * 0.017) ** 3 * 100, rtol=1e-6)
    # the studio paints the three pieces in three different colours (dark, red, blue wood)
    colours = flat_texture_colors(model._model)
    rgb = {n: np.asarray(colours[model.geom_name2id(f"{boxes[n][0]}_vis")][:3]) for n in boxes}
    assert rgb["piece_1"][0] > 1.3 * rgb["piece_1"][1:].max() and rgb["piece_2"][2] > 1.3 * rgb["piece_2"][:2].max()
    assert rgb["base"].max() < 0.5 * rgb["piece_1"].max() + 0.2
    for s in range(6):  # base at the centre; pieces inside ±0.22 m at yaw 90°
        env.reset(seed=s)
        d = raw.sim.data
        np.testing.assert_allclose(d.body_xpos[raw.obj_body_id["base"]][:2], 0.0, atol=1e-6)
        for n in ("piece_1", "piece_2"):
            assert np.all(np.abs(d.body_xpos[raw.obj_body_id[n]][:2]) <= PLACEMENT_RANGE + 1e-6)
            np.testing.assert_allclose(np.abs(d.body_xquat[raw.obj_body_id[n]]), np.abs(YAW90), atol=1e-6)
    assert env.obs_shapes["object_state"][0] == 27  # three poses (7 each) and two gripper-to-piece vectors


def test_success_needs_piece_1_in_the_base_and_piece_2_on_it(env):
    base = [0.0, 0.0, TABLE_Z + 0.019]
    p1 = [0.0, 0.0, TABLE_Z + 0.051]  # plate on the table inside the ring
    p2 = [0.0, 0.0, TABLE_Z + 0.038 + 0.08]  # legs on the ring, round the ridge
    assert _place(env, base=base, piece_1=p1, piece_2=p2) == {"piece_1": True, "piece_2": True}
    assert env.is_success()
    # piece 2 still on the table: piece 1 is in, piece 2 is not
    assert _place(env, base=base, piece_1=p1, piece_2=[0.2, 0.2, TABLE_Z + 0.08]) == {"piece_1": True, "piece_2": False}
    assert not env.is_success()
    # piece 2 over piece 1 but sitting on the ridge (3 cm off across it): too high
    assert _place(env, base=base, piece_1=p1, piece_2=[0.0, 0.0, TABLE_Z + 0.102 + 0.08])["piece_2"] is False
    # piece 1 2.5 cm off the base's centre (outside 0.02 m), piece 2 on piece 1: piece 1 fails
    off = [0.025, 0.0, TABLE_Z + 0.051]
    st = _place(env, base=base, piece_1=off, piece_2=[0.025, 0.0, TABLE_Z + 0.118])
    assert st == {"piece_1": False, "piece_2": True} and not env.is_success()
    # piece 2 at the right height but 2.5 cm from piece 1 in xy
    assert _place(env, base=base, piece_1=p1, piece_2=[0.0, 0.025, TABLE_Z + 0.118])["piece_2"] is False
    # 1.5 cm too high still counts (the threshold is 2 cm), 2.5 cm does not
    assert _place(env, base=base, piece_1=p1, piece_2=[0.0, 0.0, TABLE_Z + 0.019 + 0.08 + 0.015])["piece_2"] is True
    assert _place(env, base=base, piece_1=p1, piece_2=[0.0, 0.0, TABLE_Z + 0.019 + 0.08 + 0.025])["piece_2"] is False


def test_expert_assembles_both_pieces(env):
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.rollout import record_episode

    expert = make_expert("three_piece_assembly")
    ep, ok = record_episode(env, expert, rng=np.random.default_rng(1000), render=False, seed=0)
    assert ok and env.raw.stages() == {"piece_1": True, "piece_2": True}
    assert 250 < len(ep["action"]) < 500
    # both pieces were let go where they belong: the last state is a resting assembly
    d, ids = env.raw.sim.data, env.raw.obj_body_id
    assert np.linalg.norm(d.body_xpos[ids["piece_1"]][:2] - d.body_xpos[ids["base"]][:2]) < 0.008  # inside the hole's play


def test_bench_sim_covers_three_piece_assembly(capsys):
    from fgo_studio.sim.bench import main

    assert main(["--task", "three_piece_assembly", "--steps", "3", "--episodes", "0", "--json"], prog="fgo-studio bench sim") == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["task"] == "three_piece_assembly" and res["n_points"] == 512
    assert res["steps_per_s_no_render"] > 0 and res["steps_per_s_pointcloud"] > 0
    assert all(res["per_camera"][c]["points_in_box"] > 512 for c in ("frontview", "robot0_eye_in_hand"))


@pytest.mark.slow  # one expert episode (about 400 steps) with both clouds rendered: about a minute on a loaded core
def test_generate_writes_a_dataset_with_point_clouds_on_the_pieces(tmp_path):
    out = tmp_path / "tpa.zarr"
    exe = Path(sys.executable).with_name("fgo-studio")
    r = subprocess.run([str(exe), "generate", "--task", "three_piece_assembly", "--episodes", "1", "--seed", "1", "--out", str(out),
                        "--points", "128", "--camera-size", "64", "--no-progress"],
                       capture_output=True, text=True, timeout=600, env={**os.environ, "MUJOCO_GL": "egl"})
    assert r.returncode == 0, r.stderr[-2000:]
    from fgo_studio.data.store import ReplayStore

    store = ReplayStore.open(out)
    assert store.attrs["task"] == "three_piece_assembly", json.dumps(store.attrs)[:500]
    ep = store.get_episode(0)
    front, hand = ep["point_cloud_frontview"], ep["point_cloud_robot0_eye_in_hand"]
    assert front.shape[1:] == (128, 3) and hand.shape[1:] == (128, 3) and len(front) == len(ep["action"])
    assert ep["object_state"].shape[1] == 27
    both = np.concatenate([front[0], hand[0]])
    lo, hi = get_task("three_piece_assembly").crop_box
    assert np.all((both >= lo - 1e-6) & (both <= hi + 1e-6))
    # the first frame's front cloud has points on the base's ring (0.19 m square at the centre)
    ring = np.abs(front[0][:, :2]).max(axis=1)
    assert np.sum((ring > 0.05) & (ring < 0.1) & (front[0][:, 2] > TABLE_Z + 0.02)) > 5
