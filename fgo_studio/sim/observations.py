"""One observation pipeline for recording, dataset rendering and evaluation.

Given a robosuite env, :class:`ObservationPipeline` builds the observation dict for the
*current* simulator state. ``env.sim.set_state_from_flattened(state)`` followed by
:meth:`ObservationPipeline.observe` therefore rebuilds, bit for bit, what was observed live.

Keys (docs/interfaces.md):
    ``agent_pos``    ``(16,)`` float32: eef position (3, world [m]), eef quaternion xyzw (4, the
                     ``grip_site`` frame, robosuite's ``robot0_eef_quat_site``, the same frame as
                     the 10-D action's rotation), gripper qpos (2), joint positions (7, rad).
    ``object_state`` ``(D,)`` float32: robosuite's ``object-state``.
    ``point_cloud_<camera>`` ``(P, 3)`` float32: world-frame points, cropped, FPS-sampled.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from fgo_studio.errors import ConfigError, ObservationError
from fgo_studio.sim.tasks import TaskSpec

ObsMode = Literal["lowdim", "pointcloud"]
AGENT_POS_DIM = 16
_QUAT_REF = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
"""Gripper pointing down (xyzw); quaternions are signed to lie in its hemisphere, far from the
sign flip for the top-down poses of these tasks."""


class ObservationPipeline:
    """Observation builder for one robosuite env.

    Args:
        env: a robosuite ``MujocoEnv`` built with ``use_camera_obs=False``.
        spec: the task's :class:`TaskSpec` (cameras, crop box, point count, image size).
        obs_mode: ``"lowdim"`` (``agent_pos``, ``object_state``) or ``"pointcloud"``
            (``agent_pos`` plus one ``point_cloud_<camera>`` per task camera).
        render: build the depth renderer (needed for point clouds; also lets a lowdim env
            render clouds on demand with :meth:`point_clouds`).
    """

    def __init__(self, env, spec: TaskSpec, obs_mode: ObsMode = "lowdim", render: bool | None = None) -> None:
        if obs_mode not in ("lowdim", "pointcloud"):
            raise ConfigError(f"obs_mode must be 'lowdim' or 'pointcloud', got {obs_mode!r}")
        self.env = env
        self.spec = spec
        self.obs_mode = obs_mode
        self.cameras = None
        if render is None:
            render = obs_mode == "pointcloud"
        if render:
            self.ensure_renderer()
        robot = env.robots[0]
        self._eef_site = robot.eef_site_id["right"]
        self._joint_idx = np.asarray(robot._ref_joint_pos_indexes)
        self._gripper_idx = np.asarray(robot._ref_gripper_joint_pos_indexes["right"])

    def ensure_renderer(self) -> None:
        """Build the depth renderer if this pipeline has none yet (headless EGL, OSMesa fallback)."""
        if self.cameras is None:
            from fgo_studio.sim.depth_camera import DepthCameras
            from fgo_studio.sim.gl import ensure_headless_gl

            ensure_headless_gl()
            self.cameras = DepthCameras(self.env.sim, self.spec.cameras, tuple(self.spec.size_of(c) for c in self.spec.cameras),
                                        drop_static=self.spec.drop_static)

    # --- low-dimensional parts -------------------------------------------------------------
    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current ``grip_site`` pose: position ``(3,)`` [m] and world-from-eef rotation ``(3, 3)``."""
        d = self.env.sim.data
        return np.array(d.site_xpos[self._eef_site]), np.array(d.site_xmat[self._eef_site]).reshape(3, 3)

    def joint_positions(self) -> np.ndarray:
        """Robot arm joint positions ``(7,)`` float64 [rad]."""
        return np.array(self.env.sim.data.qpos[self._joint_idx], dtype=np.float64)

    def agent_pos(self) -> np.ndarray:
        """Proprioception ``(16,)`` float32 (see the module docstring)."""
        from scipy.spatial.transform import Rotation

        pos, R = self.eef_pose()
        quat = Rotation.from_matrix(R).as_quat()  # xyzw
        if quat @ _QUAT_REF < 0:  # fixed hemisphere, so the sign is a function of the state alone
            quat = -quat
        grip = np.array(self.env.sim.data.qpos[self._gripper_idx])
        return np.concatenate([pos, quat, grip, self.joint_positions()]).astype(np.float32)

    def object_state(self) -> np.ndarray:
        """robosuite's ``object-state`` ``(D,)`` float32 for the current state."""
        obs = self.env._get_observations(force_update=True)
        return np.asarray(obs["object-state"], dtype=np.float32)

    def robosuite_obs(self) -> dict[str, np.ndarray]:
        """All of robosuite's (non-camera) observables for the current state."""
        return dict(self.env._get_observations(force_update=True))

    # --- point clouds ---------------------------------------------------------------------
    def point_clouds(self) -> dict[str, np.ndarray]:
        """``{"point_cloud_<camera>": (P, 3) float32}`` for every task camera."""
        self.ensure_renderer()
        lo, hi = self.spec.crop_box
        return {
            f"point_cloud_{c}": self.cameras.point_cloud(c, lo, hi, self.spec.n_points) for c in self.spec.cameras
        }

    # --- the observation ------------------------------------------------------------------
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-frame shape of every key :meth:`observe` returns."""
        shapes: dict[str, tuple[int, ...]] = {"agent_pos": (AGENT_POS_DIM,)}
        if self.obs_mode == "lowdim":
            shapes["object_state"] = tuple(self.object_state().shape)
        else:
            shapes.update({k: (self.spec.n_points, 3) for k in self.spec.point_cloud_keys()})
        return shapes

    def observe(self) -> dict[str, np.ndarray]:
        """The observation of the current simulator state (calls ``mj_forward`` first)."""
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
