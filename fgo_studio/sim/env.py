"""``make_env``: a robosuite task behind the small evaluation API of docs/interfaces.md.

The arm runs robosuite's OSC_POSE controller with ``input_type="absolute"`` and
``input_ref_frame="world"``, so the 10-D action's position is in the same frame as
``robot0_eef_pos`` and its rotation is the ``grip_site`` orientation (``robot0_eef_quat_site``).
The env is built once with ``hard_reset=False``; :meth:`SimEnv.reset` reuses it (milliseconds).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os

import numpy as np

from fgo_studio.errors import ConfigError
from fgo_studio.sim.actions import check_abs10, delta7_from_abs10, make_abs10, osc_absolute_from_abs10
from fgo_studio.sim.gl import set_default_backend
from fgo_studio.sim.observations import ObservationPipeline, ObsMode
from fgo_studio.sim.tasks import TaskSpec, get_task


def osc_absolute_controller_config() -> dict:
    """robosuite's BASIC Panda controller config with the arm set to absolute, world-frame OSC_POSE."""
    from robosuite.controllers import load_composite_controller_config

    with contextlib.redirect_stdout(io.StringIO()):
        cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = cfg["body_parts"]["right"]
    arm["input_type"] = "absolute"
    arm["input_ref_frame"] = "world"
    return cfg


VERBOSE_ENV = "FGO_STUDIO_VERBOSE"
"""Set to 1 (the studio's ``--verbose`` does) to let robosuite's start-up warnings through."""


def _below_error(record: logging.LogRecord) -> bool:
    return record.levelno >= logging.ERROR


def _quiet_robosuite() -> None:
    """Drop robosuite's warnings (about 20 lines per environment built: controller parts a Panda
    lacks, optional packages) unless ``FGO_STUDIO_VERBOSE=1``. A filter, not a level: robosuite
    sets its logger's level itself when it is imported. The studio routes them to its log file
    with a filter of its own, installed first."""
    if os.environ.get(VERBOSE_ENV) == "1":
        return
    for name in ("robosuite", "robosuite_logs"):
        logger = logging.getLogger(name)
        logger.setLevel(logging.ERROR)
        if _below_error not in logger.filters:
            logger.addFilter(_below_error)


class SimEnv:
    """A robosuite task with absolute 10-D actions and the project's observations.

    Attributes:
        spec: the :class:`TaskSpec`.
        raw: the underlying robosuite env.
        pipeline: the :class:`ObservationPipeline` (also used by ``dataset render``).
        obs_shapes: per-frame shape of every observation key.
    """

    def __init__(self, spec: TaskSpec, obs_mode: ObsMode = "lowdim", seed: int | None = None, render: bool | None = None) -> None:
        if obs_mode not in ("lowdim", "pointcloud"):
            raise ConfigError(f"obs_mode must be 'lowdim' or 'pointcloud', got {obs_mode!r}")
        set_default_backend()  # before mujoco is imported: it reads MUJOCO_GL once
        _quiet_robosuite()
        import robosuite as suite

        self.spec = spec
        self.obs_mode = obs_mode
        self.raw = suite.make(
            spec.import_env(),
            robots="Panda",
            controller_configs=osc_absolute_controller_config(),
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=False,
            control_freq=int(spec.control_freq),
            horizon=10 * spec.episode_length,  # our own step counter ends episodes; robosuite must not
            ignore_done=True,
            hard_reset=False,
            **dict(spec.env_kwargs),
        )
        self.pipeline = ObservationPipeline(self.raw, spec, obs_mode, render=render)
        self.t = 0
        self.reset(seed)
        self.obs_shapes = self.pipeline.obs_shapes()

    # --- episode -----------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Reset to a new initial state (object placement drawn with ``seed``); returns the observation.

        robosuite's placement samplers draw from NumPy's global generator, so a given ``seed``
        seeds it for the reset and restores its previous state afterwards.
        """
        if seed is not None:
            saved = np.random.get_state()
            np.random.seed(int(seed) % (2**32))
            try:
                self.raw.reset()
            finally:
                np.random.set_state(saved)
        else:
            self.raw.reset()
        self.t = 0
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        """Observation of the current simulator state (keys = :attr:`obs_shapes`)."""
        return self.pipeline.observe()

    def step(self, action: np.ndarray, observe: bool = True) -> tuple[dict[str, np.ndarray], dict]:
        """Execute one 20 Hz control step toward the absolute target ``action`` ``(10,)``.

        Returns ``(obs, info)`` with ``info["success"]`` (bool) and ``info["action_delta"]``, the
        equivalent robosuite delta action ``(7,)`` from the pose before the step. With
        ``observe=False`` ``obs`` is empty (fast recording without rendering).
        """
        a10 = check_abs10(action)
        pos, R = self.pipeline.eef_pose()
        delta = delta7_from_abs10(a10, pos, R)
        self.raw.step(osc_absolute_from_abs10(a10))
        self.t += 1
        obs = self.observe() if observe else {}
        return obs, {"success": self.is_success(), "action_delta": delta, "t": self.t}

    def is_success(self) -> bool:
        """The task's own success check (robosuite's ``_check_success``) for the current state."""
        return bool(self.raw._check_success())

    # --- state ---------------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """Flattened MuJoCo state ``(S,)`` float64 (``[time, qpos, qvel]``)."""
        return np.array(self.raw.sim.get_state().flatten(), dtype=np.float64)

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (``mj_forward`` included); raise on a wrong size."""
        state = np.asarray(state, dtype=np.float64)
        expected = self.get_state().shape
        if state.shape != expected:
            raise ConfigError(f"state for task {self.spec.name!r} must have shape {expected}, got {state.shape}")
        self.raw.sim.set_state_from_flattened(state)
        self.raw.sim.forward()

    def joint_positions(self) -> np.ndarray:
        """Arm joint positions ``(7,)`` float64 [rad]."""
        return self.pipeline.joint_positions()

    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current eef (``grip_site``) position ``(3,)`` [m] and rotation ``(3, 3)``, world frame."""
        return self.pipeline.eef_pose()

    def current_action(self, gripper: float = -1.0) -> np.ndarray:
        """The 10-D absolute action that holds the current eef pose (``(10,)``)."""
        pos, R = self.eef_pose()
        return make_abs10(pos, R, gripper)

    def close(self) -> None:
        self.pipeline.close()
        self.raw.close()

    def __enter__(self) -> "SimEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_env(task: str | TaskSpec = "lift", obs_mode: ObsMode = "lowdim", seed: int | None = 0, render: bool | None = None) -> SimEnv:
    """Build a task env (takes seconds; reuse it with :meth:`SimEnv.reset`).

    Args:
        task: registry key of :data:`fgo_studio.sim.TASKS` or a :class:`TaskSpec`.
        obs_mode: ``"lowdim"`` or ``"pointcloud"`` (see :mod:`fgo_studio.sim.observations`).
        seed: seed of the first reset.
        render: force the depth renderer on/off (default: on for ``"pointcloud"``).
    """
    spec = get_task(task) if isinstance(task, str) else task
    if spec.env_factory:  # a task on another simulator stack (TaskSpec.env_factory)
        import importlib

        module, _, attr = spec.env_factory.partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"task {spec.name!r}: cannot import its environment {spec.env_factory} ({e})") from e
        return factory(spec, obs_mode=obs_mode, seed=seed, render=render)
    return SimEnv(spec, obs_mode=obs_mode, seed=seed, render=render)
