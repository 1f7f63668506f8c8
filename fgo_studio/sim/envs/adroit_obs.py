"""Observations of an Adroit task: DP3's ``agent_pos`` and its cropped, farthest-point-sampled cloud.

Keys (per frame):
    ``agent_pos``    ``(24,)`` float32: the hand's joint positions [rad] (DP3's ``agent_pos``,
                     :attr:`~fgo_studio.sim.envs.adroit_scene.AdroitScene.hand`).
    ``object_state`` ``(D,)`` float32: gymnasium-robotics' own observation vector (D = 46 / 39 / 45
                     for Hammer / Door / Pen), the low-dimensional mode's state.
    ``point_cloud_<camera>`` ``(P, 3)`` float32: world-frame points [m] of DP3's camera, kept by
                     DP3's crop (applied in DP3's frame, :func:`~fgo_studio.sim.envs.adroit_scene.dp3_crop_mask`)
                     and farthest-point sampled to P = 512 with the project's sampler.

Clouds stay in the world frame like every other task's (DP3's frame is a rigid motion of it;
``dp3_frame`` maps them). The depth camera draws geom groups 0–2, MuJoCo's default and what
DP3's mujoco-py renderer drew (the Adroit models put the objects and table in group 0, the hand's
visual meshes in 1 and its collision capsules in 4); sites are not drawn.
"""

from __future__ import annotations

import numpy as np

from fgo_studio.errors import ConfigError, ObservationError
from fgo_studio.sim.envs.adroit_scene import AdroitScene, dp3_crop_mask
from fgo_studio.sim.pointcloud import farthest_point_sample

HAND_DOF = 24
"""Joints of the Adroit hand (2 wrist + 22 finger), DP3's ``agent_pos`` size."""


class AdroitPipeline:
    """Observation builder for one :class:`~fgo_studio.sim.envs.adroit.AdroitEnv` (same interface as
    :class:`fgo_studio.sim.observations.ObservationPipeline`)."""

    def __init__(self, env, spec, scene: AdroitScene, obs_mode: str = "lowdim", render: bool | None = None) -> None:
        if obs_mode not in ("lowdim", "pointcloud"):
            raise ConfigError(f"obs_mode must be 'lowdim' or 'pointcloud', got {obs_mode!r}")
        self.env = env
        self.spec = spec
        self.scene = scene
        self.obs_mode = obs_mode
        self.cameras = None
        nq = env.sim.model.nq
        self._hand = np.arange(scene.hand[0], nq - scene.hand[1])
        if render if render is not None else obs_mode == "pointcloud":
            self.ensure_renderer()

    def ensure_renderer(self) -> None:
        """Build the depth renderer (headless EGL, OSMesa fallback) if there is none yet."""
        if self.cameras is None:
            from fgo_studio.sim.depth_camera import DepthCameras
            from fgo_studio.sim.gl import ensure_headless_gl

            ensure_headless_gl()
            cams = DepthCameras(self.env.sim, self.spec.cameras, tuple(self.spec.size_of(c) for c in self.spec.cameras),
                                drop_static=self.spec.drop_static)
            cams.scene_option.geomgroup[:3] = 1  # MuJoCo's default groups, as DP3 rendered
            self.cameras = cams

    # --- low-dimensional parts ---------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        """The hand's joint positions ``(24,)`` float64 [rad]."""
        return np.array(self.env.sim.data.qpos[self._hand], dtype=np.float64)

    def agent_pos(self) -> np.ndarray:
        """DP3's ``agent_pos`` ``(24,)`` float32."""
        return self.joint_positions().astype(np.float32)

    def object_state(self) -> np.ndarray:
        """gymnasium-robotics' observation ``(D,)`` float32 of the current state."""
        return np.asarray(self.env.raw._get_obs(), dtype=np.float32)

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The palm site ``S_grasp``: position ``(3,)`` [m] and rotation ``(3, 3)``, world frame."""
        d = self.env.sim.data
        i = self.env.palm_site
        return np.array(d.site_xpos[i]), np.array(d.site_xmat[i]).reshape(3, 3)

    # --- point clouds ------------------------------------------------------------------------
    def point_clouds(self) -> dict[str, np.ndarray]:
        """``{"point_cloud_<camera>": (P, 3) float32}``, world frame, DP3's crop."""
        self.ensure_renderer()
        sim = self.env.sim
        out = {}
        for c in self.spec.cameras:
            pts = self.cameras.world_points(c)
            keep = dp3_crop_mask(pts, sim.model._model, sim.data._data, self.scene)
            out[f"point_cloud_{c}"] = farthest_point_sample(pts[keep], self.spec.n_points, c)
        return out

    # --- the observation ---------------------------------------------------------------------
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        shapes: dict[str, tuple[int, ...]] = {"agent_pos": (HAND_DOF,)}
        if self.obs_mode == "lowdim":
            shapes["object_state"] = tuple(self.object_state().shape)
        else:
            shapes.update({k: (self.spec.n_points, 3) for k in self.spec.point_cloud_keys()})
        return shapes

    def observe(self) -> dict[str, np.ndarray]:
        """The observation of the current simulator state (``mj_forward`` first)."""
        self.env.sim.forward()
        obs = {"agent_pos": self.agent_pos()}
        if self.obs_mode == "lowdim":
            obs["object_state"] = self.object_state()
        else:
            obs.update(self.point_clouds())
        for k, v in obs.items():
            if not np.all(np.isfinite(v)):
                raise ObservationError(f"observation {k!r} holds NaN/inf; expected finite values")
        return obs

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()
            self.cameras = None
