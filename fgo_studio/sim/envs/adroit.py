"""Adroit Hammer, Door and Pen (gymnasium-robotics 1.4.2, MuJoCo 3) behind the project's env API.

API (stable; other modules import it)::

    make_adroit_env(task, obs_mode="lowdim", seed=0, render=None) -> AdroitEnv

``task`` is ``"adroit_hammer"``, ``"adroit_door"``, ``"adroit_pen"`` or their
:class:`~fgo_studio.sim.tasks.TaskSpec`. :class:`AdroitEnv` has the methods of
:class:`fgo_studio.sim.env.SimEnv` (``reset(seed) -> obs``, ``step(action, observe=True) ->
(obs, info)``, ``observe``, ``is_success``, ``get_state`` / ``set_state``, ``joint_positions``,
``current_action``, ``close``, attributes ``spec``, ``raw``, ``pipeline``, ``obs_shapes``) with:

- ``action``: ``(A,)`` in [−1, 1] (A = 26 / 28 / 24), gymnasium-robotics' normalised joint
  position targets (``act_mean + a · act_rng``), repeated for ``ACTION_REPEAT`` = 2 simulator
  steps of 10 ms (DP3's action repeat), so one step is 20 ms (50 Hz). Values outside [−1, 1]
  are clipped by the env; a wrong size or NaN raises ``ConfigError``.
- ``info``: ``{"success": bool, "t": int}``; ``success`` is gymnasium-robotics'
  ``info["success"]`` after the step's last simulator step. No ``action_delta``.
- observations: :mod:`fgo_studio.sim.envs.adroit_obs` (``agent_pos (24,)``, ``object_state``
  or ``point_cloud_<camera> (512, 3)``).
- ``get_state()``: ``(S,)`` float64 ``[time, qpos, qvel, model part]``: the reset's model
  parameters that are not in ``qpos`` (Hammer's board position (3), Door's frame position (3),
  Pen's goal orientation quaternion (4)), so a stored state rebuilds the scene.
- ``raw``: the gymnasium-robotics env (unwrapped, no time limit: ``spec.episode_length`` counts
  steps); ``raw.sim``: a :class:`~fgo_studio.sim.envs.adroit_scene.SimView`.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import warnings

import numpy as np

from fgo_studio.errors import ConfigError
from fgo_studio.sim.envs.adroit_obs import AdroitPipeline
from fgo_studio.sim.envs.adroit_scene import SCENES, AdroitScene, SimView, dp3_model

ACTION_REPEAT = 2
"""Simulator steps (of 5 × 2 ms) per action: DP3's ``num_repeats``."""
ACTION_SPACE = "adroit_joint_targets_normalized"
"""The dataset ``action_space`` of these tasks (normalised joint-position targets)."""
_MODEL_PART = {"adroit_hammer": ("body_pos", "nail_board", 3), "adroit_door": ("body_pos", "frame", 3),
               "adroit_pen": ("body_quat", "target", 4)}
"""Per task: the model array, body and size the reset draws (gymnasium-robotics' ``reset_model``)."""
_CLASSES: dict[str, type] = {}


def _env_class(task: str, scene: AdroitScene) -> type:
    """The gymnasium-robotics class subclassed to load DP3's cameras and expose ``sim``."""
    if task not in _CLASSES:
        module, _, name = scene.env_class.partition(":")
        try:
            with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
                warnings.simplefilter("ignore")  # gymnasium-robotics' notice about its Dense v1 rewards
                base = getattr(importlib.import_module(module), name)
        except ImportError as e:
            raise ConfigError(f"task {task!r} needs gymnasium-robotics==1.4.2 ({e}); pip install gymnasium-robotics==1.4.2") from e

        def _initialize_simulation(self):
            import mujoco

            model = dp3_model(self.fullpath, scene)
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
            return model, mujoco.MjData(model)

        _CLASSES[task] = type(f"DP3{name}", (base,), {"_initialize_simulation": _initialize_simulation})
    return _CLASSES[task]


class AdroitEnv:
    """An Adroit task with DP3's cameras, action repeat and observations (see the module docstring)."""

    visual_geom_groups = (0, 1, 2)
    """Geom groups a viewer draws: MuJoCo's default (objects and table in 0, the hand's meshes in
    1; the hand's collision capsules are in 4)."""
    studio_view = ((0.9, -0.9, 0.8), (0.0, 0.05, 0.15))
    """``(camera position, look-at)`` [m] of the studio's initial view: the table top is at z = 0."""

    def __init__(self, spec, obs_mode: str = "lowdim", seed: int | None = None, render: bool | None = None) -> None:
        if spec.name not in SCENES:
            raise ConfigError(f"not an Adroit task: {spec.name!r}; expected one of {sorted(SCENES)}")
        if obs_mode not in ("lowdim", "pointcloud"):
            raise ConfigError(f"obs_mode must be 'lowdim' or 'pointcloud', got {obs_mode!r}")
        from fgo_studio.sim.env import _quiet_robosuite  # the depth renderer reads robosuite's camera helpers
        from fgo_studio.sim.gl import set_default_backend

        set_default_backend()
        _quiet_robosuite()
        self.spec = spec
        self.scene = SCENES[spec.name]
        self.obs_mode = obs_mode
        self.raw = _env_class(spec.name, self.scene)(reward_type="dense")
        self.sim = SimView(self.raw.model, self.raw.data)
        self.raw.sim = self.sim
        m = self.sim.model
        self.palm_site = m.site_name2id("S_grasp")
        array, body, size = _MODEL_PART[spec.name]
        self._part = (array, m.body_name2id(body), size)
        self.action_dim = int(m.nu)
        self._act_mean = np.asarray(self.raw.act_mean, np.float64)
        self._act_rng = np.asarray(self.raw.act_rng, np.float64)
        self._act_qpos = np.asarray(m.jnt_qposadr[m.actuator_trnid[:, 0]])
        # Position servos force = gain·ctrl + bias·q rest at q = −gain/bias · ctrl: 1 for the hand,
        # 2.5 for the arm (gain 500, bias −200, as in mj_envs), so ctrl = (−bias/gain) · q.
        self._ctrl_per_q = -np.asarray(m.actuator_biasprm[:, 1], np.float64) / np.asarray(m.actuator_gainprm[:, 0], np.float64)
        self._gain = np.asarray(m.actuator_gainprm[:, 0], np.float64)
        self._act_dof = np.asarray(m.jnt_dofadr[m.actuator_trnid[:, 0]])
        self.pipeline = AdroitPipeline(self, spec, self.scene, obs_mode, render=render)
        self.t = 0
        self._seeded = False
        self.reset(seed)
        self.obs_shapes = self.pipeline.obs_shapes()

    # --- episode -----------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset (the scene's random part drawn from ``seed``; None continues the env's generator)."""
        if seed is not None or not self._seeded:
            self.raw.reset(seed=None if seed is None else int(seed) % (2**32))
            self._seeded = True
        else:
            self.raw.reset()
        self.t = 0
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        return self.pipeline.observe()

    def check_action(self, action) -> np.ndarray:
        """``(A,)`` float64, finite, or ``ConfigError``."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.action_dim,):
            raise ConfigError(f"task {self.spec.name!r} takes actions of shape ({self.action_dim},) in [-1, 1], got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"action for task {self.spec.name!r} holds NaN/inf; expected finite values in [-1, 1]")
        return a

    def step(self, action, observe: bool = True) -> tuple[dict[str, np.ndarray], dict]:
        """Hold the joint targets ``action`` ``(A,)`` for :data:`ACTION_REPEAT` simulator steps."""
        a = self.check_action(action)
        success = False
        for _ in range(ACTION_REPEAT):
            _, _, _, _, info = self.raw.step(a)
            success = bool(info["success"])
        self.t += 1
        obs = self.observe() if observe else {}
        return obs, {"success": success, "t": self.t}

    def is_success(self) -> bool:
        """gymnasium-robotics' success check for the current state (``info["success"]``)."""
        r = self.raw
        d = r.data
        if self.spec.name == "adroit_door":
            return bool(d.qpos[r.door_hinge_addrs] >= 1.35)
        if self.spec.name == "adroit_hammer":
            return bool(np.linalg.norm(d.site_xpos[r.target_obj_site_id] - d.site_xpos[r.goal_site_id]) < 0.01)
        obj_orien = (d.site_xpos[r.obj_t_site_id] - d.site_xpos[r.obj_b_site_id]) / r.pen_length
        goal_orien = (d.site_xpos[r.tar_t_site_id] - d.site_xpos[r.tar_b_site_id]) / r.tar_length
        dist = np.linalg.norm(d.xpos[r.obj_body_id] - d.site_xpos[r.eps_ball_site_id])
        return bool(dist < 0.075 and float(obj_orien @ goal_orien) > 0.95)

    # --- state -------------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """``[time, qpos, qvel, model part]`` ``(S,)`` float64 (see the module docstring)."""
        d, m = self.raw.data, self.raw.model
        array, body, _ = self._part
        return np.concatenate([[d.time], d.qpos, d.qvel, getattr(m, array)[body]]).astype(np.float64)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a :meth:`get_state` vector (``mj_forward`` included); raise on a wrong size."""
        state = np.asarray(state, dtype=np.float64)
        m, d = self.raw.model, self.raw.data
        array, body, size = self._part
        expected = 1 + m.nq + m.nv + size
        if state.shape != (expected,):
            raise ConfigError(f"state for task {self.spec.name!r} must have shape ({expected},), got {state.shape}")
        d.time = state[0]
        d.qpos[:] = state[1:1 + m.nq]
        d.qvel[:] = state[1 + m.nq:1 + m.nq + m.nv]
        getattr(m, array)[body] = state[1 + m.nq + m.nv:]
        self.sim.forward()

    def joint_positions(self) -> np.ndarray:
        """The hand's joint positions ``(24,)`` float64 [rad]."""
        return self.pipeline.joint_positions()

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The palm site's position ``(3,)`` [m] and rotation ``(3, 3)``."""
        return self.pipeline.eef_pose()

    def action_of_qpos(self, qpos: np.ndarray, compensate: bool = True) -> np.ndarray:
        """The action ``(A,)`` whose servos rest at the actuated joints of ``qpos`` ``(nq,)``, clipped to [−1, 1].

        With ``compensate`` the servos also carry the current bias force (gravity, ``qfrc_bias``),
        so the arm does not sag below its target."""
        ctrl = np.asarray(qpos, np.float64)[self._act_qpos] * self._ctrl_per_q
        if compensate:
            ctrl = ctrl + np.asarray(self.raw.data.qfrc_bias[self._act_dof]) / self._gain
        return np.clip((ctrl - self._act_mean) / self._act_rng, -1.0, 1.0)

    def current_action(self, gripper: float = 0.0) -> np.ndarray:
        """The action that holds the current joint positions ``(A,)`` (``gripper`` is ignored)."""
        return self.action_of_qpos(self.raw.data.qpos)

    def close(self) -> None:
        self.pipeline.close()
        self.raw.close()

    def __enter__(self) -> "AdroitEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_adroit_env(task="adroit_door", obs_mode: str = "lowdim", seed: int | None = 0, render: bool | None = None) -> AdroitEnv:
    """Build an Adroit task env (about a second; reuse it with :meth:`AdroitEnv.reset`)."""
    from fgo_studio.sim.tasks import get_task

    spec = get_task(task) if isinstance(task, str) else task
    return AdroitEnv(spec, obs_mode=obs_mode, seed=seed, render=render)
