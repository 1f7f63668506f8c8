"""The task registry: robosuite tasks (Panda, OSC pose, 20 Hz) and their per-task metadata.

Adding a task is one :class:`TaskSpec` entry in :data:`TASKS` (scene, crop box, cameras, episode
length, success hold, the paper's demonstrations per task) plus one expert file named by its
``expert`` field; nothing else lists tasks (docs/extending.md).

Importing this module does not import robosuite, so ``TASKS`` can be listed cheaply (CLI help,
web forms). The environment itself is built by :func:`fgo_studio.sim.env.make_env`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fgo_studio.errors import ConfigError

DEFAULT_CAMERA_SIZE = 128
"""Image side [pixels] of a camera that ``TaskSpec.camera_sizes`` does not list."""


@dataclass(frozen=True)
class TaskSpec:
    """One simulation task and everything needed to observe and evaluate it."""

    name: str
    """Registry key, e.g. ``"lift"``."""
    env_name: str
    """robosuite environment class name, e.g. ``"Lift"``."""
    env_module: str = ""
    """Module that defines ``env_name`` when it is one of ours (``fgo_studio.sim.envs.*``):
    importing it registers the class with robosuite; empty for robosuite's own tasks."""
    cameras: tuple[str, ...] = ("frontview", "robot0_eye_in_hand")
    """Depth cameras whose point clouds become ``point_cloud_<camera>`` observations."""
    crop_min: tuple[float, float, float] = (-0.3, -0.3, 0.805)
    """Lower corner of the workspace crop box, world frame [m]."""
    crop_max: tuple[float, float, float] = (0.3, 0.3, 1.25)
    """Upper corner of the workspace crop box, world frame [m]."""
    n_points: int = 512
    """P, points per camera after farthest-point sampling."""
    camera_size: int | None = None
    """Square depth image side [pixels] for every camera; None uses ``camera_sizes``."""
    camera_sizes: tuple[tuple[str, int], ...] = (("frontview", 192), ("robot0_eye_in_hand", 96))
    """Per-camera image side [pixels] when ``camera_size`` is None; unlisted cameras get
    ``DEFAULT_CAMERA_SIZE``. The far front view needs 192 px to put more than 512 pixels inside
    Lift's crop box (about 750; 128 px gives about 340); the close eye-in-hand view has plenty at
    96 px (about 2000)."""
    drop_static: bool = False
    """Leave out of the depth cameras every visual geom welded to the world (table, bins, pegs,
    the robot's mount), so the crop and farthest-point sampling spend the ``n_points`` on what
    moves: the arm, the gripper and the objects. On Can the front cloud otherwise puts about 16 of
    its 1024 points on the can and most of the rest on the bins. Recorded in a dataset's
    ``render`` attributes; off by default (the clouds every earlier dataset has)."""
    episode_length: int = 200
    """Maximum control steps of an episode (20 Hz, so 200 steps = 10 s)."""
    control_freq: float = 20.0
    """Control rate [Hz]."""
    success_hold: int = 5
    """Recording stops after success has held for this many consecutive steps."""
    object_keys: tuple[str, ...] = ()
    """robosuite observation keys of the objects' positions (for tests and viewers)."""
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())
    """Extra keyword arguments to ``robosuite.make``."""
    expert: str = ""
    """``"package.module:ClassName"`` of the task's scripted expert (imported on first use by
    :func:`fgo_studio.sim.experts.make_expert`); empty when the task has none."""
    env_factory: str = ""
    """``"package.module:function"`` that builds the env instead of robosuite, called as
    ``function(spec, obs_mode=, seed=, render=)`` and returning an object with
    :class:`fgo_studio.sim.env.SimEnv`'s methods (the Adroit tasks,
    :func:`fgo_studio.sim.envs.adroit.make_adroit_env`); empty for robosuite tasks."""
    action_space: str = "abs_pos3_rot6d_gripper1"
    """The dataset ``action_space`` attribute of the task's actions (the 10-D absolute action of
    docs/interfaces.md for robosuite tasks)."""
    demos: int = 50
    """Demonstrations per task in the paper's protocol (its appendix table of task
    configurations: Lift 20, Can 50, Square 40, Stack 40)."""

    def __post_init__(self) -> None:
        if self.n_points < 1:
            raise ConfigError(f"n_points must be >= 1, got {self.n_points=}")
        if not self.cameras:
            raise ConfigError(f"a task needs at least one camera, got {self.cameras=}")
        if any(lo >= hi for lo, hi in zip(self.crop_min, self.crop_max)):
            raise ConfigError(f"crop box must have crop_min < crop_max per axis, got {self.crop_min=} {self.crop_max=}")
        sizes = [self.camera_size] if self.camera_size is not None else []
        sizes += [s for _, s in self.camera_sizes]
        if any(int(s) < 8 for s in sizes):
            raise ConfigError(f"camera image sizes must be >= 8 px, got {self.camera_size=} {self.camera_sizes=}")
        if self.episode_length < 1:
            raise ConfigError(f"episode_length must be >= 1, got {self.episode_length=}")

    def import_env(self) -> str:
        """Import :attr:`env_module` (if any) so ``robosuite.make`` knows :attr:`env_name`; returns it."""
        if self.env_module:
            import importlib

            try:
                importlib.import_module(self.env_module)
            except ImportError as e:
                raise ConfigError(f"task {self.name!r}: cannot import its environment module {self.env_module} ({e})") from e
        return self.env_name

    @property
    def crop_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo (3,), hi (3,))`` of the workspace crop box, world frame [m]."""
        return np.asarray(self.crop_min, np.float64), np.asarray(self.crop_max, np.float64)

    def size_of(self, camera: str) -> int:
        """Image side [pixels] of ``camera``."""
        if self.camera_size is not None:
            return int(self.camera_size)
        return int(dict(self.camera_sizes).get(camera, DEFAULT_CAMERA_SIZE))

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_freq

    def point_cloud_keys(self) -> tuple[str, ...]:
        """Observation keys of the point clouds, ``point_cloud_<camera>`` per camera."""
        return tuple(f"point_cloud_{c}" for c in self.cameras)


TASKS: dict[str, TaskSpec] = {
    "lift": TaskSpec(
        name="lift",
        env_name="Lift",
        n_points=512,
        episode_length=200,
        object_keys=("cube_pos",),
        expert="fgo_studio.sim.experts.lift:LiftExpert",
        demos=20,
    ),
    "stack": TaskSpec(
        name="stack",
        env_name="Stack",
        n_points=512,
        episode_length=300,
        object_keys=("cubeA_pos", "cubeB_pos"),
        expert="fgo_studio.sim.experts.stack:StackExpert",
        demos=40,
    ),
    "can": TaskSpec(
        name="can",
        env_name="PickPlaceCan",
        crop_min=(-0.2, -0.55, 0.83),
        crop_max=(0.4, 0.6, 1.25),
        n_points=1024,
        episode_length=400,
        object_keys=("Can_pos",),
        expert="fgo_studio.sim.experts.can:CanExpert",
    ),
    "square": TaskSpec(
        name="square",
        env_name="NutAssemblySquare",
        crop_min=(-0.3, -0.3, 0.825),
        crop_max=(0.35, 0.35, 1.25),
        n_points=1024,
        episode_length=400,
        object_keys=("SquareNut_pos",),
        expert="fgo_studio.sim.experts.square:SquareExpert",
        demos=40,
    ),
    # MimicGen's Stack Three on robosuite 1.5 (docs/tasks.md). The authors' configs give Stack
    # and Stack Three the same crop boxes, so this task keeps Stack's world box.
    "stack_three": TaskSpec(
        name="stack_three",
        env_name="StackThree",
        env_module="fgo_studio.sim.envs.stack_three",
        n_points=512,
        episode_length=400,
        object_keys=("cubeA_pos", "cubeB_pos", "cubeC_pos"),
        expert="fgo_studio.sim.experts.stack_three:StackThreeExpert",
        demos=50,
    ),
    # MimicGen's Three Piece Assembly on robosuite 1.5 (docs/tasks.md). The crop holds the
    # pieces' placement range (±0.22 m) plus their half extent; the authors' box was not readable.
    "three_piece_assembly": TaskSpec(
        name="three_piece_assembly",
        env_name="ThreePieceAssembly",
        env_module="fgo_studio.sim.envs.three_piece_assembly",
        crop_min=(-0.32, -0.32, 0.805),
        crop_max=(0.32, 0.32, 1.25),
        n_points=512,
        episode_length=500,
        object_keys=("base_pos", "piece_1_pos", "piece_2_pos"),
        expert="fgo_studio.sim.experts.three_piece_assembly:ThreePieceAssemblyExpert",
        demos=50,
    ),
    # Adroit on gymnasium-robotics 1.4.2 with DP3's cameras, crops, agent_pos and action repeat 2
    # (fgo_studio/sim/envs/adroit_scene.py, docs/tasks.md). The clouds are cropped in DP3's own
    # frame; crop_min/crop_max are that crop as a world box (z > 0.001 / 0.001 / 0.01 m). 50 Hz:
    # 2 x 10 ms per action; the episodes end at mj_envs' horizons, 200 / 200 / 100 simulator steps.
    "adroit_hammer": TaskSpec(
        name="adroit_hammer",
        env_name="AdroitHandHammer-v1",
        env_factory="fgo_studio.sim.envs.adroit:make_adroit_env",
        action_space="adroit_joint_targets_normalized",
        cameras=("top",),
        camera_sizes=(("top", 84),),
        crop_min=(-10.0, -10.0, 0.001),
        crop_max=(10.0, 10.0, 10.1),
        n_points=512,
        episode_length=100,
        control_freq=50.0,
        expert="fgo_studio.sim.experts.adroit_hammer:AdroitHammerExpert",
        demos=10,
    ),
    "adroit_door": TaskSpec(
        name="adroit_door",
        env_name="AdroitHandDoor-v1",
        env_factory="fgo_studio.sim.envs.adroit:make_adroit_env",
        action_space="adroit_joint_targets_normalized",
        cameras=("top",),
        camera_sizes=(("top", 84),),
        crop_min=(-10.0, -10.0, 0.001),
        crop_max=(10.0, 10.0, 10.5),
        n_points=512,
        episode_length=100,
        control_freq=50.0,
        expert="fgo_studio.sim.experts.adroit_door:AdroitDoorExpert",
        demos=10,
    ),
    "adroit_pen": TaskSpec(
        name="adroit_pen",
        env_name="AdroitHandPen-v1",
        env_factory="fgo_studio.sim.envs.adroit:make_adroit_env",
        action_space="adroit_joint_targets_normalized",
        cameras=("vil_camera",),
        camera_sizes=(("vil_camera", 84),),
        crop_min=(-10.0, -10.8, 0.01),
        crop_max=(10.0, 9.2, 10.8),
        n_points=512,
        episode_length=50,
        control_freq=50.0,
        expert="fgo_studio.sim.experts.adroit_pen:AdroitPenExpert",
        demos=10,
    ),
}
DEFAULT_TASK = "lift"


def task_names() -> tuple[str, ...]:
    """Every registered task's name, in registration order."""
    return tuple(TASKS)


def register_task(spec: TaskSpec, *, replace: bool = False) -> TaskSpec:
    """Add ``spec`` to :data:`TASKS`; a taken name raises unless ``replace``."""
    if spec.name in TASKS and not replace and TASKS[spec.name] != spec:
        raise ConfigError(f"task {spec.name!r} is already registered")
    TASKS[spec.name] = spec
    return spec


def registered_tasks() -> Any:
    """``Literal[<every registered task>]`` for tyro (evaluated at each parse, like
    :func:`trainers.train.config.registered_methods`)."""
    from typing import Literal

    return Literal[task_names()]


def get_task(name: str) -> TaskSpec:
    """Look up a task by registry key; raise ``ConfigError`` listing the available keys."""
    try:
        return TASKS[name]
    except KeyError:
        raise ConfigError(f"unknown task {name!r}; available: {sorted(TASKS)}") from None
