"""Write a dataset in DP3's own key names (``fgo-studio dataset export-dp3``).

DP3's dataset classes (``MetaworldDataset``, ``AdroitDataset``, ``DexArtDataset``) read a zarr
through ``ReplayBuffer.copy_from_path(path, keys=["state", "action", "point_cloud"])`` and feed
``state`` to the policy as ``agent_pos``. Our store keeps the MuJoCo state apart
(``sim_state``) and names clouds per camera, so the export writes::

    data/point_cloud   (T, N, 3) float32, or (T, N, 6) with --with-rgb (xyz + colour)
    data/state         (T, D) float32   proprioception (our agent_pos), never the simulator state
    data/action        (T, Da) float32
    data/img, data/depth                as they are, when the source has them (a DP3 source)
    meta/episode_ends  (n_episodes,) int64

with DP3's compressor (Blosc zstd, level 3, byte shuffle) and chunks of 100 steps, as its demo
generators save them. Everything else (``sim_state``, ``object_state``, other cameras, ...) is
dropped and reported. The export is built in a temporary sibling folder and renamed into place.
"""

from __future__ import annotations

import os
import shutil
import uuid
from typing import Any

import numpy as np

from fgo_studio.config import is_point_cloud_key
from fgo_studio.errors import DatasetError
from fgo_studio.data.store import DP3_COLOR_KEY, ReplayStore

CHUNK_STEPS = 100
"""Steps per chunk, as DP3's demo generators write."""
PASS_THROUGH = ("img", "depth")
"""DP3 keys copied unchanged when the source holds them."""


def dp3_compressor():
    """The compressor of DP3's demo generators: ``zarr.Blosc(cname="zstd", clevel=3, shuffle=1)``."""
    import zarr

    return zarr.Blosc(cname="zstd", clevel=3, shuffle=1)


def farthest_point_indices(points: np.ndarray, n: int) -> np.ndarray:
    """Farthest-point sampling of a batch: ``(B, P, 3) -> (B, n)`` int64 indices.

    open3d's ``farthest_point_down_sample`` (the renderer's sampler; starts at point 0), with
    each point's index carried through as its "colour" so colour channels can follow the points.
    ``n >= P`` keeps every point and pads by repeating them in order (as the renderer does).
    """
    import open3d as o3d

    B, P, _ = points.shape
    if n >= P:
        return np.broadcast_to(np.arange(n) % P, (B, n)).astype(np.int64)
    tag = np.zeros((P, 3))
    tag[:, 0] = np.arange(P)  # exact in float64
    out = np.empty((B, n), np.int64)
    for b in range(B):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points[b], np.float64)))
        pcd.colors = o3d.utility.Vector3dVector(tag)
        idx = np.asarray(pcd.farthest_point_down_sample(n).colors)[:, 0]
        if idx.shape != (n,):  # open3d returns exactly n for P > n; guard against API changes
            raise DatasetError(f"farthest-point sampling returned {idx.shape[0]} points, expected {n}")
        out[b] = np.rint(idx).astype(np.int64)
    return out


def _color_key(cloud_key: str) -> str:
    """Where a cloud's colour channels live: ``point_cloud`` → ``pc_color``, ``point_cloud_x`` → ``pc_color_x``."""
    return DP3_COLOR_KEY + cloud_key[len("point_cloud"):]


def choose_clouds(store: ReplayStore, camera: str | None, merge_cameras: bool) -> tuple[list[str], str]:
    """The cloud keys to export and a sentence saying what was chosen."""
    clouds = sorted(k for k in store.keys() if is_point_cloud_key(k))
    if not clouds:
        raise DatasetError(
            f"{store.path!r} has no point clouds (keys: {store.keys()}); render them first with "
            f"'fgo-studio dataset render {store.path}'"
        )
    if camera and merge_cameras:
        raise DatasetError("give either --camera NAME or --merge-cameras, not both")
    if camera:
        key = camera if camera in clouds else f"point_cloud_{camera}"
        if key not in clouds:
            names = [c[len("point_cloud_"):] if c != "point_cloud" else c for c in clouds]
            raise DatasetError(f"camera {camera!r} has no cloud in {store.path!r}; available: {names}")
        return [key], f"point_cloud from {key}" + (f" (dropped: {', '.join(c for c in clouds if c != key)})" if len(clouds) > 1 else "")
    if len(clouds) == 1:
        return clouds, f"point_cloud from {clouds[0]}"
    return clouds, f"point_cloud merged from {', '.join(clouds)}"


def export_dp3(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    camera: str | None = None,
    merge_cameras: bool = False,
    n_points: int = 0,
    with_rgb: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Export the dataset at ``src`` to a new DP3-layout zarr at ``dst``.

    Args:
        src: any dataset the store opens (ours, schema 1 or 2, or a DP3 zarr).
        dst: folder to create (must not exist).
        camera: export only ``point_cloud_<camera>``.
        merge_cameras: concatenate every camera's cloud (the default when there are several).
        n_points: points per frame N after farthest-point sampling (0 = keep all).
        with_rgb: write (T, N, 6) xyz + colour; needs the colour channels in the source
            (a DP3 source's ``pc_color``); clouds rendered from depth have none.

    Returns ``{"path", "n_episodes", "n_steps", "point_cloud": shape, "state_dim", "action_dim",
    "clouds", "dropped", "note"}``.
    """
    import zarr
    from tqdm import tqdm

    src, dst = os.fspath(src), os.fspath(dst)
    if os.path.exists(dst):
        raise DatasetError(f"cannot export to {dst!r}: the path already exists; choose a new folder")
    if n_points < 0:
        raise DatasetError(f"--points must be >= 0, got {n_points}")
    store = ReplayStore.open(src, mode="r")
    if store.n_episodes == 0:
        raise DatasetError(f"{src!r} has no episodes to export")
    clouds, note = choose_clouds(store, camera, merge_cameras)
    if "agent_pos" not in store.keys():
        raise DatasetError(
            f"{src!r} has no 'agent_pos' (proprioception), which DP3 reads as 'state'; render it with "
            f"'fgo-studio dataset render {src}'"
        )
    colors = [_color_key(c) for c in clouds]
    if with_rgb:
        missing = [c for c in colors if c not in store.keys()]
        if missing:
            raise DatasetError(
                f"--with-rgb needs the clouds' colour channels {missing}, which {src!r} does not hold "
                "(clouds rendered from depth images have no colour); export without --with-rgb"
            )
    shapes = {c: store.key_info(c)[0] for c in clouds}
    p_total = sum(s[0] for s in shapes.values())
    N = int(n_points) or p_total
    c_rgb = sum(store.key_info(c)[0][1] for c in colors) // len(colors) if with_rgb else 0
    if with_rgb and any(store.key_info(c)[0][1] != c_rgb for c in colors):
        raise DatasetError(f"the clouds' colour channels differ in width: {[store.key_info(c)[0] for c in colors]}")
    state_dim = store.key_info("agent_pos")[0]
    action_dim = store.key_info("action")[0]
    passed = [k for k in PASS_THROUGH if k in store.keys()]
    used = set(clouds) | {"agent_pos", "action", *passed} | (set(colors) if with_rgb else set())
    dropped = [k for k in store.keys() if k not in used]
    if N != p_total:
        note += f", farthest-point sampled {p_total} -> {N} points"
    T_all = store.n_steps
    parent = os.path.dirname(os.path.abspath(dst))
    os.makedirs(parent, exist_ok=True)
    tmp = os.path.join(parent, f".{os.path.basename(dst)}.{uuid.uuid4().hex}.exporting")
    try:
        root = zarr.open_group(zarr.DirectoryStore(tmp), mode="w")
        data, meta = root.create_group("data"), root.create_group("meta")
        cpr = dp3_compressor()

        def make(name: str, step_shape: tuple[int, ...], dtype) -> Any:
            return data.zeros(name, shape=(T_all, *step_shape), chunks=(CHUNK_STEPS, *step_shape), dtype=dtype, compressor=cpr)

        out_pc = make("point_cloud", (N, 3 + c_rgb), np.float32)
        out_state = make("state", tuple(state_dim), np.float32)
        out_action = make("action", tuple(action_dim), np.float32)
        out_pass = {k: make(k, store.key_info(k)[0], store.key_info(k)[1]) for k in passed}
        bar = tqdm(total=T_all, unit="step", desc="export-dp3", disable=not progress)
        for i in range(store.n_episodes):
            sl = store.episode_slice(i)
            xyz = np.concatenate([store.read(c, sl.start, sl.stop) for c in clouds], axis=1)
            parts = [xyz]
            if with_rgb:
                parts.append(np.concatenate([store.read(c, sl.start, sl.stop) for c in colors], axis=1).astype(np.float32))
            pc = np.concatenate(parts, axis=2)
            if N != p_total:
                idx = farthest_point_indices(xyz, N)
                pc = np.take_along_axis(pc, idx[:, :, None], axis=1)
            out_pc[sl] = pc
            out_state[sl] = store.read("agent_pos", sl.start, sl.stop)
            out_action[sl] = store.read("action", sl.start, sl.stop)
            for k, arr in out_pass.items():
                arr[sl] = store.read(k, sl.start, sl.stop)
            bar.update(sl.stop - sl.start)
        bar.close()
        meta.create_dataset("episode_ends", data=store.episode_ends, dtype="int64", compressor=cpr)
        a = store.attrs
        root.attrs.put({"fgo_studio_export": {
            "source": os.path.abspath(src), "task": a.get("task"), "control_rate": a.get("control_rate"),
            "action_space": a.get("action_space"), "clouds": clouds, "points": N, "rgb": bool(with_rgb), "dropped": dropped,
        }})
        os.rename(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"path": dst, "n_episodes": store.n_episodes, "n_steps": T_all, "point_cloud": [N, 3 + c_rgb],
            "state_dim": list(state_dim), "action_dim": list(action_dim), "clouds": clouds, "dropped": dropped, "note": note}
