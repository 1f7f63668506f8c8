"""Depth-only off-screen rendering of robosuite cameras with ``mujoco.Renderer``.

Only the depth buffer is rendered and read back (no RGB), only visual geoms are drawn (no
collision geoms, no invisible sites), and reflections, shadows and the skybox are turned off in
this renderer's scene: on a CPU (Mesa EGL / OSMesa) those are what made
robosuite's own camera observations slow (docs/design.md: reflection alone ≈ 50 ms per camera).
The simulator's model is not modified, so viewers still show reflections.
"""

from __future__ import annotations

import atexit
import copy

import numpy as np

from fgo_studio.errors import ObservationError
from fgo_studio.sim.pointcloud import check_depth, crop_to_box, depth_to_world, farthest_point_sample

VISUAL_GEOM_GROUP = 1
"""robosuite's geom group of visual meshes (0 = collision, 2 = eef target markers)."""
HIDDEN_GEOM_GROUP = 5
"""Group the depth renderer's own model copy moves static geoms to (``drop_static``); never drawn."""


def moving_only_model(model):
    """A copy of the ``mujoco.MjModel`` whose visual geoms welded to the world are out of the
    visual group, so a renderer built on it draws only what moves (same sizes: it renders the
    original model's ``MjData``). Returns ``(copy, number of geoms hidden)``."""
    m = copy.deepcopy(model)
    static = (m.body_weldid[m.geom_bodyid] == 0) & (m.geom_group == VISUAL_GEOM_GROUP)
    m.geom_group[static] = HIDDEN_GEOM_GROUP
    return m, int(static.sum())


class DepthCameras:
    """Renders metric depth for named cameras of a robosuite env and turns it into point clouds.

    Args:
        sim: robosuite ``MjSim`` (``env.sim``).
        cameras: camera names in the model.
        sizes: square image side [pixels] per camera (one ``mujoco.Renderer`` per distinct size).
        drop_static: draw only geoms that are not welded to the world (``TaskSpec.drop_static``);
            the renderers then use their own copy of the model, the simulator's stays as it is.
    """

    def __init__(self, sim, cameras: tuple[str, ...], sizes: tuple[int, ...], drop_static: bool = False) -> None:
        import mujoco

        self.sim = sim
        self.cameras = tuple(cameras)
        if len(sizes) != len(self.cameras):
            raise ObservationError(f"need one image size per camera, got {sizes} for {self.cameras}")
        self.sizes = {c: int(s) for c, s in zip(self.cameras, sizes)}
        names = list(sim.model.camera_names)
        for c in self.cameras:
            if c not in names:
                raise ObservationError(f"camera {c!r} not found; available: {names}")
        model = sim.model._model
        self.drop_static = bool(drop_static)
        self.hidden_geoms = 0
        if self.drop_static:
            model, self.hidden_geoms = moving_only_model(model)
        self._renderers = {}
        for size in sorted(set(self.sizes.values())):
            r = mujoco.Renderer(model, size, size)
            r.enable_depth_rendering()
            for f in (mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_SKYBOX):
                r.scene.flags[f] = 0
            self._renderers[size] = r
        # What a depth camera sees: visual geoms only (group 1). robosuite puts collision geoms in
        # group 0 (coarser hulls over the visual meshes) and eef-target markers in group 2; sites
        # are invisible markers (alpha 0) that would still write depth. All of those are hidden.
        self.scene_option = mujoco.MjvOption()
        self.scene_option.geomgroup[:] = 0
        self.scene_option.geomgroup[VISUAL_GEOM_GROUP] = 1
        self.scene_option.sitegroup[:] = 0
        self.far = float(model.vis.map.zfar * model.stat.extent)
        atexit.register(self.close)  # free the GL context before EGL is torn down at exit

    def renderer(self, camera: str):
        """The ``mujoco.Renderer`` (depth mode) used for ``camera``."""
        return self._renderers[self.sizes[camera]]

    def depth(self, camera: str) -> np.ndarray:
        """Metric z-depth ``(size, size)`` float32 [m] of ``camera`` for the current ``sim.data``."""
        r = self.renderer(camera)
        r.update_scene(self.sim.data._data, camera=camera, scene_option=self.scene_option)
        d = np.array(r.render(), dtype=np.float32, copy=True)
        return check_depth(d, self.far, camera)

    def intrinsics(self, camera: str) -> np.ndarray:
        """``(3, 3)`` pinhole intrinsics [pixels] (robosuite's ``get_camera_intrinsic_matrix``)."""
        from robosuite.utils.camera_utils import get_camera_intrinsic_matrix

        return get_camera_intrinsic_matrix(self.sim, camera, self.sizes[camera], self.sizes[camera])

    def extrinsics(self, camera: str) -> np.ndarray:
        """``(4, 4)`` world-from-camera pose, OpenCV axes (robosuite's ``get_camera_extrinsic_matrix``)."""
        from robosuite.utils.camera_utils import get_camera_extrinsic_matrix

        return get_camera_extrinsic_matrix(self.sim, camera)

    def world_points(self, camera: str) -> np.ndarray:
        """All back-projected pixels of ``camera`` in the world frame, ``(size**2, 3)`` [m]."""
        return depth_to_world(self.depth(camera), self.intrinsics(camera), self.extrinsics(camera))

    def point_cloud(self, camera: str, lo: np.ndarray, hi: np.ndarray, n_points: int) -> np.ndarray:
        """World-frame cloud of ``camera``, cropped to ``[lo, hi]`` and FPS-sampled: ``(n_points, 3)`` float32."""
        pts = crop_to_box(self.world_points(camera), lo, hi)
        return farthest_point_sample(pts, n_points, camera)

    def close(self) -> None:
        """Free the GL contexts (safe to call twice, and at interpreter exit)."""
        renderers, self._renderers = self._renderers, {}
        for r in renderers.values():
            try:
                r.close()
            except Exception:  # noqa: BLE001 - at exit EGL may already be torn down; nothing to free then
                pass
