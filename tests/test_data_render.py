"""States → observations: re-rendering a dataset reproduces what was recorded live."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fgo_studio.data.generate import generate_dataset
from fgo_studio.data.render import render_dataset
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError

CLOUDS = ("point_cloud_frontview", "point_cloud_robot0_eye_in_hand")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One Lift episode recorded live with point clouds (the task's cameras, 96 points, 64 px)."""
    path = tmp_path_factory.mktemp("render") / "live.zarr"
    generate_dataset("lift", 1, noise="human", seed=3, out=path, obs_mode="pointcloud", progress=False,
                     n_points=96, camera_size=64)
    return path


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Largest nearest-neighbour distance between two clouds (P, 3), both ways [m]."""
    return float(max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max()))


def test_render_reproduces_recorded_observations_and_resumes(recorded, tmp_path):
    path = tmp_path / "copy.zarr"
    shutil.copytree(recorded, path)
    live = ReplayStore.open(recorded).get_episode(0)
    assert live[CLOUDS[0]].shape[1:] == (96, 3)
    done = render_dataset(str(path), n_points=96, camera_size=64, force=True, progress=False)
    assert done == {"agent_pos": 1, **{k: 1 for k in CLOUDS}}
    store = ReplayStore.open(path)
    again = store.get_episode(0)
    np.testing.assert_array_equal(again["agent_pos"], live["agent_pos"])
    for k in CLOUDS:
        worst = max(_chamfer(again[k][t], live[k][t]) for t in range(0, len(again[k]), 5))
        assert worst < 1e-3, f"{k}: re-rendered cloud is {worst:.4f} m away from the recorded one"
        assert np.ptp(again[k][0], axis=0).min() > 0.01  # a real cloud, not a constant
    assert store.attrs["render"]["n_points"] == 96
    # A recorder appends an episode without observations: render only fills the new one.
    with ReplayStore.open(path, mode="a") as w:
        w.append_episode({k: v for k, v in live.items() if k not in ("agent_pos", *CLOUDS)})
        assert set(w.partial_keys()) == {"agent_pos", *CLOUDS}
    assert render_dataset(str(path), n_points=96, camera_size=64, progress=False) == {"agent_pos": 1, **{k: 1 for k in CLOUDS}}
    store.refresh()
    np.testing.assert_array_equal(store.get_episode(1)["agent_pos"], live["agent_pos"])
    np.testing.assert_allclose(store.get_episode(1)[CLOUDS[1]], again[CLOUDS[1]], atol=1e-6)
    assert render_dataset(str(path), n_points=96, camera_size=64, progress=False) == {"agent_pos": 0, **{k: 0 for k in CLOUDS}}


def test_render_other_point_count_and_lowdim(recorded, tmp_path):
    path = tmp_path / "copy.zarr"
    shutil.copytree(recorded, path)
    render_dataset(str(path), cameras=["frontview"], n_points=32, camera_size=64, progress=False)
    s = ReplayStore.open(path)
    assert s.key_info("point_cloud_frontview")[0] == (32, 3)
    assert s.key_info("point_cloud_robot0_eye_in_hand")[0] == (96, 3)  # untouched
    render_dataset(str(path), obs_mode="lowdim", force=True, progress=False)
    s.refresh()
    live = ReplayStore.open(recorded).get_episode(0)
    np.testing.assert_allclose(s.get_episode(0)["object_state"], live["object_state"], atol=1e-6)
    with pytest.raises(DatasetError, match="camera"):
        render_dataset(str(path), cameras=["no_such_camera"], progress=False)
