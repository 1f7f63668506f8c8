"""Depth → world points → crop → FPS, and depth validation (pure functions, synthetic data)."""

import numpy as np
import pytest

from fgo_studio.errors import ObservationError
from fgo_studio.sim.pointcloud import check_depth, crop_to_box, depth_to_world, farthest_point_sample


def _camera_looking_down(height=2.0):
    """OpenCV-convention camera at (0, 0, height) looking straight down (-z world)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # x right = world x, y down = world -y, z forward = world -z
    T[:3, 3] = [0, 0, height]
    return T


def test_depth_of_a_flat_floor_back_projects_to_z_zero():
    H = W = 32
    f = 40.0
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]])
    depth = np.full((H, W), 2.0)
    pts = depth_to_world(depth, K, _camera_looking_down(2.0))
    assert pts.shape == (H * W, 3)
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-12)
    # the image spans W/f * depth metres in x
    np.testing.assert_allclose(pts[:, 0].max() - pts[:, 0].min(), (W - 1) / f * 2.0, rtol=1e-9)
    # the pixel right of centre maps to +x, the top row to +y (y down in the image = -y in the world)
    grid = pts.reshape(H, W, 3)
    assert grid[H // 2, W - 1, 0] > 0 and grid[0, W // 2, 1] > 0


def test_crop_keeps_only_points_in_the_box():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(5000, 3))
    lo, hi = np.array([-0.2, -0.3, 0.0]), np.array([0.4, 0.3, 0.5])
    c = crop_to_box(pts, lo, hi)
    assert np.all(c >= lo) and np.all(c <= hi)
    expected = np.all((pts >= lo) & (pts <= hi), axis=1).sum()
    assert len(c) == expected > 0


def test_fps_returns_spread_out_points_deterministically():
    rng = np.random.default_rng(1)
    # a dense cluster plus 4 far corners: FPS must pick the corners among its first points
    cluster = rng.normal(scale=0.01, size=(2000, 3))
    corners = np.array([[1, 1, 1], [-1, -1, 1], [1, -1, -1], [-1, 1, -1]], float)
    pts = np.concatenate([cluster, corners])
    s1 = farthest_point_sample(pts, 16)
    s2 = farthest_point_sample(pts, 16)
    assert s1.shape == (16, 3) and s1.dtype == np.float32
    np.testing.assert_array_equal(s1, s2)
    for c in corners:
        assert np.min(np.linalg.norm(s1 - c, axis=1)) < 1e-6
    # random subsampling would almost never pick all four corners
    rnd = pts[rng.choice(len(pts), 16, replace=False)]
    assert sum(np.min(np.linalg.norm(rnd - c, axis=1)) < 1e-6 for c in corners) < 4


def test_fps_pads_small_clouds_and_rejects_empty_ones():
    pts = np.arange(15, dtype=float).reshape(5, 3)
    out = farthest_point_sample(pts, 12)
    assert out.shape == (12, 3)
    np.testing.assert_array_equal(out[:5], pts)
    np.testing.assert_array_equal(out[5:10], pts)
    with pytest.raises(ObservationError, match="no point inside the crop box"):
        farthest_point_sample(np.zeros((0, 3)), 8, camera="frontview")


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full((4, 4), np.nan), "NaN"),
        (np.r_[[np.inf], np.ones(15)].reshape(4, 4), "NaN/inf"),
        (-np.ones((4, 4)), r"expected within \[0"),
        (np.full((4, 4), 100.0), r"expected within \[0"),
        (np.zeros((4, 4)), "all zero"),
        (np.ones(16), r"\(H, W\)"),
    ],
)
def test_impossible_depth_raises(bad, match):
    with pytest.raises(ObservationError, match=match):
        check_depth(bad, far=10.0, camera="cam")


def test_valid_depth_passes():
    d = np.linspace(0.1, 9.9, 16).reshape(4, 4)
    assert check_depth(d, far=10.0) is d


def test_task_spec_camera_sizes_and_overrides():
    import dataclasses

    from fgo_studio.errors import ConfigError
    from fgo_studio.sim.tasks import DEFAULT_CAMERA_SIZE, TASKS, get_task

    lift = get_task("lift")
    assert lift.n_points == 512 and TASKS["can"].n_points == 1024
    assert lift.size_of("frontview") == 192 and lift.size_of("robot0_eye_in_hand") == 96
    assert lift.size_of("agentview") == DEFAULT_CAMERA_SIZE
    one = dataclasses.replace(lift, camera_size=64, cameras=("agentview",))
    assert one.size_of("agentview") == 64 and one.point_cloud_keys() == ("point_cloud_agentview",)
    with pytest.raises(ConfigError, match="available"):
        get_task("nope")
    with pytest.raises(ConfigError, match="crop_min < crop_max"):
        dataclasses.replace(lift, crop_min=(0, 0, 2.0))
