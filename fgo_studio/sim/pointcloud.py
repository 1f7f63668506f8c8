"""Depth image → world-frame point cloud → workspace crop → farthest-point sampling.

No per-frame rescaling: points keep absolute world coordinates in metres (docs/method.md lists the
camera-frame, unit-sphere-rescaled clouds of the reference code as a fault).
"""

from __future__ import annotations

import numpy as np

from fgo_studio.errors import ObservationError


def check_depth(depth: np.ndarray, far: float, camera: str = "?") -> np.ndarray:
    """Validate a metric depth image ``(H, W)`` [m]; raise ``ObservationError`` if it is impossible.

    Impossible means: not 2-D, any NaN/inf, any negative value, any value beyond the far clipping
    plane ``far`` [m] (plus 1 %), or a frame with no pixel in front of the camera (all zero, the
    symptom of a corrupt GL frame).
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ObservationError(f"depth image of camera {camera!r} must be (H, W), got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        n = int(np.size(d) - np.isfinite(d).sum())
        raise ObservationError(f"depth image of camera {camera!r} has {n} NaN/inf pixels; expected finite metres")
    lo, hi = float(d.min()), float(d.max())
    if lo < 0.0 or hi > far * 1.01:
        raise ObservationError(
            f"depth image of camera {camera!r} has values in [{lo:.4g}, {hi:.4g}] m; expected within [0, {far:.4g}] m"
        )
    if hi <= 0.0:
        raise ObservationError(f"depth image of camera {camera!r} is all zero; expected a rendered frame (corrupt GL frame?)")
    return d


def depth_to_world(depth: np.ndarray, K: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """Back-project a metric depth image into the world frame.

    Args:
        depth: ``(H, W)`` z-depth along the optical axis [m]; row 0 is the top of the image.
        K: ``(3, 3)`` pinhole intrinsics [pixels].
        T_wc: ``(4, 4)`` world-from-camera pose in the OpenCV convention (x right, y down,
            z forward), as returned by robosuite's ``get_camera_extrinsic_matrix``.
    Returns:
        ``(H*W, 3)`` float64 world points [m].
    """
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W]
    z = depth.reshape(-1).astype(np.float64)
    x = (u.reshape(-1) + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v.reshape(-1) + 0.5 - K[1, 2]) * z / K[1, 1]
    p_c = np.stack([x, y, z], axis=-1)
    return p_c @ T_wc[:3, :3].T + T_wc[:3, 3]


def crop_to_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Keep the points ``(M, 3)`` with ``lo <= p <= hi`` on every axis."""
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    return points[keep]


def farthest_point_sample(points: np.ndarray, n: int, camera: str = "?") -> np.ndarray:
    """Farthest-point sampling to exactly ``n`` points with open3d, ``(M, 3) -> (n, 3)`` float32.

    Deterministic (open3d starts from the first point). When ``M < n`` every point is kept and
    the cloud is padded by repeating points in order, so shapes stay fixed. ``M == 0`` raises
    ``ObservationError`` (nothing of the workspace is visible).
    """
    import open3d as o3d

    m = len(points)
    if m == 0:
        raise ObservationError(f"camera {camera!r} sees no point inside the crop box; expected at least one")
    if m <= n:
        idx = np.arange(n) % m
        return np.asarray(points, np.float32)[idx]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    out = np.asarray(pcd.farthest_point_down_sample(n).points, dtype=np.float32)
    if out.shape != (n, 3):  # open3d returns exactly n for m > n; guard against API changes
        raise ObservationError(f"farthest-point sampling returned shape {out.shape}, expected ({n}, 3)")
    return out
