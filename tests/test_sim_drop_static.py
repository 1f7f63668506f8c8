"""Point clouds without static geometry (``TaskSpec.drop_static``): on Can the points move from the
bins to the can; datasets record the setting, re-render when it changes, and evaluation renders
the clouds as the training data had them."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from fgo_studio.data.render import dataset_spec, render_dataset
from fgo_studio.sim.tasks import get_task

CLOUDS = ("point_cloud_frontview", "point_cloud_robot0_eye_in_hand")


def test_can_clouds_without_static_geoms_put_more_points_on_the_can():
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fgo_studio.data.sim_env import make_dataset_env

    spec = get_task("can")
    full = make_dataset_env(spec, "pointcloud")
    moving = make_dataset_env(dataclasses.replace(spec, drop_static=True), "pointcloud")
    try:
        full.reset(seed=0)
        moving.set_state(full.get_state())
        a, b = full.observe(), moving.observe()
        sim = full.raw.sim
        can = np.array(sim.data.body_xpos[sim.model.body_name2id("Can_main")])
        near = {k: (int((np.linalg.norm(a[k] - can, axis=1) < 0.06).sum()), int((np.linalg.norm(b[k] - can, axis=1) < 0.06).sum()))
                for k in CLOUDS}
        # measured: front 13 → 91, eye-in-hand 109 → 210 of 1024 points
        assert near["point_cloud_frontview"][1] >= 3 * near["point_cloud_frontview"][0] + 20, near
        assert near["point_cloud_robot0_eye_in_hand"][1] >= near["point_cloud_robot0_eye_in_hand"][0] + 50, near
        # the bins' floor (z ≈ 0.83 m) is gone: measured 157 → 21 front points below 0.85 m (what is left is the can's foot)
        assert (b["point_cloud_frontview"][:, 2] < 0.85).sum() < 0.3 * (a["point_cloud_frontview"][:, 2] < 0.85).sum()
        assert b["point_cloud_frontview"].shape == a["point_cloud_frontview"].shape == (spec.n_points, 3)
        # the renderer hid the static geoms in its own copy; the simulator's model (the viewers') still has them
        m = sim.model._model
        static_visual = (m.body_weldid[m.geom_bodyid] == 0) & (m.geom_group == 1)
        assert moving.pipeline.cameras.hidden_geoms == int(static_visual.sum()) > 10
        mm = moving.raw.sim.model._model
        assert int(((mm.body_weldid[mm.geom_bodyid] == 0) & (mm.geom_group == 1)).sum()) == int(static_visual.sum())
    finally:
        full.close()
        moving.close()


def test_dataset_spec_follows_the_render_attributes():
    assert dataset_spec("can", None) == get_task("can")
    s = dataset_spec("can", {"cameras": ["frontview"], "n_points": 64, "camera_size": 48, "drop_static": True})
    assert (s.cameras, s.n_points, s.camera_size, s.drop_static) == (("frontview",), 64, 48, True)
    legacy = dataset_spec("can", {"obs_mode": "pointcloud", "cameras": list(get_task("can").cameras), "n_points": 1024, "camera_size": None})
    assert legacy.drop_static is False and legacy.n_points == 1024  # rendered before the option existed


@pytest.fixture(scope="module")
def moving_lift(tmp_path_factory):
    from fgo_studio.data.generate import generate_dataset

    path = tmp_path_factory.mktemp("drop") / "lift.zarr"
    generate_dataset("lift", 1, noise="none", seed=1, out=path, obs_mode="pointcloud", progress=False, n_points=32,
                     camera_size=48, drop_static=True)
    return path


def test_datasets_record_drop_static_and_render_again_when_it_changes(moving_lift, tmp_path):
    import shutil

    from fgo_studio.data.generate import generate_dataset
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.errors import DatasetError

    path = tmp_path / "copy.zarr"
    shutil.copytree(moving_lift, path)
    assert ReplayStore.open(path).attrs["render"]["drop_static"] is True
    # resume: the recorded setting is kept, nothing is rendered again
    assert render_dataset(str(path), n_points=32, camera_size=48, progress=False) == {"agent_pos": 0, **{k: 0 for k in CLOUDS}}
    # the other setting: same shapes, other clouds, so every episode is rendered again
    assert render_dataset(str(path), n_points=32, camera_size=48, drop_static=False, progress=False) == {"agent_pos": 1, **{k: 1 for k in CLOUDS}}
    assert ReplayStore.open(path).attrs["render"]["drop_static"] is False
    # generate refuses to resume a dataset with the other setting
    with pytest.raises(DatasetError, match="drop_static"):
        generate_dataset("lift", 2, noise="none", seed=1, out=path, obs_mode="pointcloud", progress=False, n_points=32,
                         camera_size=48, drop_static=True)


def test_eval_renders_clouds_as_the_runs_dataset_did(moving_lift, tmp_path):
    """A run trained on 32-point clouds without static geoms is evaluated on such clouds."""
    from fgo_studio.checkpoint import save_checkpoint
    from fgo_studio.config import make_policy_config
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.policies import make_policy
    from trainers.evaluate.runner import EvalConfig, run_eval

    shapes = {"agent_pos": (16,), **{k: (32, 3) for k in CLOUDS}}
    cfg = make_policy_config("dp3", shapes, 10, preset="cpu-small", n_action_steps=8)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, down_dims=(16, 32)),
                              scheduler=dataclasses.replace(cfg.scheduler, num_inference_steps=2))
    torch.manual_seed(0)
    pol = make_policy(cfg)
    pol.set_normalizer_stats({"action": {"min": -np.ones(10), "max": np.ones(10)},
                              **{k: {"min": -np.ones(s[-1]), "max": np.ones(s[-1])} for k, s in shapes.items()}})
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    save_checkpoint(run / "checkpoints" / "latest.pt", pol, extra={"step": 1})
    render = ReplayStore.open(moving_lift).attrs["render"]
    (run / "config.json").write_text(json.dumps({"task": "lift", "model_seed": 0, "render": render}))
    res = run_eval(EvalConfig(checkpoints=(str(run / "checkpoints" / "latest.pt"),), episodes=1, max_steps=2, threads=1,
                              out=str(tmp_path / "results.json")),
                   progress=False)
    assert res["obs_mode"] == "pointcloud" and res["drop_static"] is True
