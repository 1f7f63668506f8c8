"""The Adroit scenes of gymnasium-robotics 1.4.2 as DP3 saw them, and a robosuite-like view of them.

Facts (read, not copied) from YanjieZe/3D-Diffusion-Policy at 47385d9d:

- cameras (``third_party/rrl-dependencies/mj_envs/.../DAPG_{hammer,door,pen}.xml``): Hammer and
  Door have a ``top`` camera at ``0 0 1.1`` / ``0 0 1.5`` with ``euler="0 0 3.14"`` (looking down,
  turned about z); Pen's ``vil_camera`` is at ``0 -0.8 0.8`` with quaternion
  ``0.92388 0.382683 0 0``. gymnasium-robotics' models have no ``top`` camera and put Pen's
  ``vil_camera`` at ``0 -1.2 1.2``, so :func:`dp3_model` adds / moves them when the model loads.
- proprioception (``env/adroit/rrl_local/rrl_multicam.py``): ``agent_pos`` is the hand's 24 joint
  positions, ``qpos[2:-7]`` (Hammer), ``qpos[4:-2]`` (Door), ``qpos[:-6]`` (Pen): the wrist and
  finger joints without the arm's base joints and the objects.
- action repeat 2 (``env/adroit/adroit.py`` ``AdroitEnv(num_repeats=2)``) over the v0 horizons
  200 / 200 / 100 simulator steps of mj_envs (the episode ends at 100 / 100 / 50 policy steps).

:class:`SimView` gives a ``mujoco.MjModel`` / ``MjData`` pair the small part of robosuite's
``MjSim`` interface the project's renderer, viewers and rollouts use (``model._model``,
``data._data``, ``camera_names``, ``camera_name2id``, ``forward``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AdroitScene:
    """What differs between the three Adroit tasks."""

    env_id: str
    """gymnasium-robotics id, e.g. ``"AdroitHandDoor-v1"``."""
    env_class: str
    """``module:Class`` of the gymnasium-robotics env."""
    camera: str
    """DP3's camera of the task (``top`` or ``vil_camera``)."""
    camera_pos: tuple[float, float, float]
    """Its position [m], world frame (DP3's mj_envs XML)."""
    camera_quat: tuple[float, float, float, float]
    """Its orientation, MuJoCo wxyz quaternion (DP3's mj_envs XML)."""
    hand: tuple[int, int]
    """``qpos[hand[0] : nq - hand[1]]`` are the hand's 24 joints (DP3's ``agent_pos``)."""
    dp3_transform: tuple[tuple[float, ...], ...] | None
    """DP3's ``transform`` (3, 3) applied after its camera-to-"world" step, or None."""
    dp3_offset: tuple[float, float, float]
    """DP3's ``offset`` [m] added after the transform."""
    dp3_min: tuple[float, float, float]
    """DP3's ``min_bound`` in its own frame [m] (strict ``>``)."""
    dp3_max: tuple[float, float, float] = (10.0, 10.0, 10.0)
    """DP3's ``max_bound`` in its own frame [m] (strict ``<``)."""


_C45, _S45 = float(np.cos(np.radians(45))), float(np.sin(np.radians(45)))
ADROIT_PC_TRANSFORM = ((1.0, 0.0, 0.0), (0.0, _C45, _S45), (0.0, -_S45, _C45))
"""DP3's ``ADROIT_PC_TRANSFORM`` (``gym_util/mjpc_wrapper.py``): a rotation of −45° about x."""
_TOP_QUAT = (float(np.cos(3.14 / 2)), 0.0, 0.0, float(np.sin(3.14 / 2)))
"""``euler="0 0 3.14"`` as a wxyz quaternion."""
_VIL_QUAT = (0.92388, 0.382683, 0.0, 0.0)

SCENES: dict[str, AdroitScene] = {
    "adroit_hammer": AdroitScene(
        "AdroitHandHammer-v1", "gymnasium_robotics.envs.adroit_hand.adroit_hammer:AdroitHandHammerEnv",
        "top", (0.0, 0.0, 1.1), _TOP_QUAT, (2, 7), ADROIT_PC_TRANSFORM, (0.0, 0.0, 1.0), (-10.0, -10.0, -0.099)),
    "adroit_door": AdroitScene(
        "AdroitHandDoor-v1", "gymnasium_robotics.envs.adroit_hand.adroit_door:AdroitHandDoorEnv",
        "top", (0.0, 0.0, 1.5), _TOP_QUAT, (4, 2), ADROIT_PC_TRANSFORM, (0.0, 0.0, 1.0), (-10.0, -10.0, -0.499)),
    "adroit_pen": AdroitScene(
        "AdroitHandPen-v1", "gymnasium_robotics.envs.adroit_hand.adroit_pen:AdroitHandPenEnv",
        "vil_camera", (0.0, -0.8, 0.8), _VIL_QUAT, (0, 6), None, (0.0, 0.0, 0.0), (-10.0, -10.0, -0.79)),
}
"""One entry per registered Adroit task (the registry key of :data:`fgo_studio.sim.tasks.TASKS`)."""


def dp3_model(xml_path: str, scene: AdroitScene):
    """Compile the gymnasium-robotics MJCF at ``xml_path`` with DP3's camera of ``scene`` (added
    when missing, moved when present) -> ``mujoco.MjModel``."""
    import mujoco

    spec = mujoco.MjSpec.from_file(xml_path)
    cam = next((c for c in spec.cameras if c.name == scene.camera), None)
    if cam is None:
        cam = spec.worldbody.add_camera(name=scene.camera)
    cam.pos = list(scene.camera_pos)
    cam.quat = list(scene.camera_quat)
    return spec.compile()


def dp3_frame(points: np.ndarray, model, data, scene: AdroitScene) -> np.ndarray:
    """World points ``(M, 3)`` [m] -> DP3's cloud frame ``(M, 3)``, as its code computes it.

    DP3's ``PointCloudGenerator`` builds the camera cloud with open3d (OpenCV axes), turns it with
    ``cam_mat0[cam_i] @ diag(1, -1, -1)`` and adds ``body_pos[cam_bodyid[cam_i]]``, where ``cam_i``
    is the index into its camera *list* (0), not the camera's id: so the model's camera 0
    (``fixed``, world body) gives the rotation and no translation. Then ``transform`` and
    ``offset``. The result is a rigid motion of the world frame.
    """
    import mujoco

    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, scene.camera)
    pos, R_wc = np.array(data.cam_xpos[cid]), np.array(data.cam_xmat[cid]).reshape(3, 3)  # MuJoCo camera: x right, y up, -z forward
    flip = np.diag([1.0, -1.0, -1.0])
    p_cv = (np.asarray(points, np.float64) - pos) @ R_wc @ flip  # OpenCV camera frame
    R0 = np.array(model.cam_mat0[0]).reshape(3, 3)
    out = p_cv @ (R0 @ flip).T
    if scene.dp3_transform is not None:
        out = out @ np.asarray(scene.dp3_transform).T
    return out + np.asarray(scene.dp3_offset)


def dp3_crop_mask(points: np.ndarray, model, data, scene: AdroitScene) -> np.ndarray:
    """``(M,)`` bool: the points DP3's crop keeps (``min_bound < p < max_bound`` in its frame)."""
    p = dp3_frame(points, model, data, scene)
    return np.all(p > np.asarray(scene.dp3_min), axis=1) & np.all(p < np.asarray(scene.dp3_max), axis=1)


class _Wrapped:
    """Attribute access to a mujoco struct plus robosuite's name helpers."""

    def __init__(self, raw, model=None) -> None:
        self._raw = raw
        self._m = model if model is not None else raw

    def __getattr__(self, name):
        return getattr(self._raw, name)


class ModelView(_Wrapped):
    """``mujoco.MjModel`` with robosuite's ``MjModel`` helpers used here."""

    @property
    def _model(self):
        return self._raw

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self._raw.camera(i).name for i in range(self._raw.ncam))

    def _id(self, kind, name: str) -> int:
        import mujoco

        i = mujoco.mj_name2id(self._raw, kind, name)
        if i < 0:
            raise ValueError(f"no {kind.name[6:].lower()} named {name!r}")
        return int(i)

    def camera_name2id(self, name: str) -> int:
        import mujoco

        return self._id(mujoco.mjtObj.mjOBJ_CAMERA, name)

    def body_name2id(self, name: str) -> int:
        import mujoco

        return self._id(mujoco.mjtObj.mjOBJ_BODY, name)

    def site_name2id(self, name: str) -> int:
        import mujoco

        return self._id(mujoco.mjtObj.mjOBJ_SITE, name)

    def get_xml(self) -> str:
        """The model's MJCF (``mujoco.mj_saveLastXML`` needs the last-loaded model; not kept here)."""
        raise NotImplementedError("the Adroit tasks do not store their MJCF in datasets")


class DataView(_Wrapped):
    """``mujoco.MjData`` with robosuite's ``_data`` accessor."""

    @property
    def _data(self):
        return self._raw


class SimView:
    """The part of robosuite's ``MjSim`` the project uses, over a gymnasium env's model and data."""

    def __init__(self, model, data) -> None:
        self.model = ModelView(model)
        self.data = DataView(data)

    def forward(self) -> None:
        import mujoco

        mujoco.mj_forward(self.model._model, self.data._data)
