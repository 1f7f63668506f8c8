"""``ThreePieceAssembly``: MimicGen's three-piece assembly task, rebuilt on robosuite 1.5.

Facts from MimicGen's ``ThreePieceAssembly`` and ``BoxPatternObject`` (NVlabs/mimicgen 72bd767c,
read only; its code is under the NVIDIA Source Code License and nothing here is copied):

- Every piece is a pattern of equal boxes, indexed ``[z, x, y]``; a box is present where the
  pattern is non-zero. ``unit`` is each box's *half* side, so cell ``(k, i, j)`` is centred at
  ``2 * unit * (i, j, k)`` from the first cell, and the body frame is the bounding box's centre.
- The base (unit 0.019 m): one layer of 5 × 5 with the 3 × 3 centre left empty, a square ring
  0.19 m wide with a 0.114 m hole; density 1e4 ("heavier, so the task is easier"), placed at the
  table centre with no yaw.
- Piece 1 (unit 0.017 m): a full 3 × 3 plate (0.102 m square, fits the base's hole) with the
  middle row standing two more layers up, a ridge 0.034 m wide and 0.068 m tall.
- Piece 2 (unit 0.02 m): two layers of two parallel rows (legs 0.04 m apart, which straddle
  piece 1's 0.034 m ridge), a full 3 × 3 plate on top and one box on its centre (the knob).
- Pieces 1 and 2 (density 100) are placed uniformly in x, y ∈ ±0.22 m about the table centre
  with the yaw fixed at 90° (π/2 rad), without overlapping the base or each other.
- Success: piece 1 within 0.02 m of the base in xy and not grasped; piece 2 within 0.02 m of
  piece 1 in xy, its centre within 0.02 m of ``base_z + 4 * 0.02`` in height, not grasped.

robosuite 1.5 changes (``SingleArmEnv`` → ``ManipulationEnv``, ``mount_types`` → ``base_types``,
``gripper`` a dict) are absorbed by subclassing 1.5's own ``Lift`` for its constructor and
placement reset; the model, references, observables and success check are this module's.
Colours: MimicGen paints all three pieces red wood; here the base is dark wood, piece 1 red and
piece 2 blue, so the studio and the camera images tell them apart.
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.lift import Lift
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import CompositeObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial, add_to_dict
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler
from robosuite.utils.transform_utils import convert_quat

BASE_PATTERN = np.array([[[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]])
"""Base ``[z, x, y]``: a 5 × 5 ring one layer high."""
PIECE_1_PATTERN = np.array([
    [[1, 1, 1], [1, 1, 1], [1, 1, 1]],
    [[0, 0, 0], [1, 1, 1], [0, 0, 0]],
    [[0, 0, 0], [1, 1, 1], [0, 0, 0]],
])
"""Piece 1 ``[z, x, y]``: a 3 × 3 plate with a ridge along y (the middle x row) two layers high."""
PIECE_2_PATTERN = np.array([
    [[1, 1, 1], [0, 0, 0], [1, 1, 1]],
    [[1, 1, 1], [0, 0, 0], [1, 1, 1]],
    [[1, 1, 1], [1, 1, 1], [1, 1, 1]],
    [[0, 0, 0], [0, 1, 0], [0, 0, 0]],
])
"""Piece 2 ``[z, x, y]``: two legs along y, a 3 × 3 plate on them, a knob on the plate's centre."""

PIECES = ("base", "piece_1", "piece_2")
UNIT = {"base": 0.019, "piece_1": 0.017, "piece_2": 0.02}
"""Half side [m] of one box of each piece's pattern."""
PATTERN = {"base": BASE_PATTERN, "piece_1": PIECE_1_PATTERN, "piece_2": PIECE_2_PATTERN}
DENSITY = {"base": 1e4, "piece_1": 100.0, "piece_2": 100.0}
"""[kg/m³]; the heavy base stays put when a piece bumps it."""
TEXTURE = {"base": "WoodDark", "piece_1": "WoodRed", "piece_2": "WoodBlue"}
PLACEMENT_RANGE = 0.22
"""Pieces 1 and 2 are placed with x, y ∈ ±this [m] about the table centre."""
PIECE_YAW = np.pi / 2
"""Fixed yaw [rad] of pieces 1 and 2 at the start."""
XY_THRESH = 0.02
"""Largest xy distance [m] of piece 1 from the base, and of piece 2 from piece 1, for success."""
Z_THRESH = 0.02
"""Largest |piece 2 height − (base height + 4 · piece 2's unit)| [m] for success."""


def half_extent(name: str) -> np.ndarray:
    """Bounding-box half size ``(3,)`` [m] of piece ``name`` (x, y, z in its own frame)."""
    nz, nx, ny = PATTERN[name].shape
    return UNIT[name] * np.array([nx, ny, nz], np.float64)


class BoxPatternObject(CompositeObject):
    """A free body made of equal boxes (one box geom per non-zero cell of ``pattern``).

    Args:
        name: object name.
        unit: half side [m] of every box.
        pattern: ``(nz, nx, ny)`` array; a cell ``> 0`` holds a box.
        material: robosuite ``CustomMaterial`` for every box.
        density: [kg/m³].
    """

    def __init__(self, name: str, unit: float, pattern: np.ndarray, material: CustomMaterial, density: float) -> None:
        self._name = name
        self.pattern = np.asarray(pattern)
        self.unit = float(unit)
        self.material = material
        self._important_sites = {}
        nz, nx, ny = self.pattern.shape
        args: dict = {}
        for k, i, j in zip(*np.nonzero(self.pattern > 0)):
            add_to_dict(dic=args, geom_types="box", geom_locations=(2 * unit * i, 2 * unit * j, 2 * unit * k), geom_quats=(1, 0, 0, 0),
                        geom_sizes=(unit, unit, unit), geom_names=f"{k}_{i}_{j}", geom_rgbas=None,
                        geom_materials=material.name, geom_frictions=None)
        args.update(name=name, total_size=[unit * nx, unit * ny, unit * nz], locations_relative_to_center=False,
                    obj_types="all", density=density)
        super().__init__(**args)
        self.append_material(material)


class ThreePieceAssembly(Lift):
    """Put piece 1 into the base's hole, then piece 2 over piece 1's ridge (Panda, table arena).

    Takes ``Lift``'s keyword arguments. Objects ``self.base``, ``self.piece_1``, ``self.piece_2``;
    body ids in ``self.obj_body_id``; object observables ``<piece>_pos``, ``<piece>_quat`` (xyzw)
    for the three pieces and ``gripper_to_piece_1``, ``gripper_to_piece_2`` (27-D object state).
    """

    def _load_model(self) -> None:
        ManipulationEnv._load_model(self)  # robots only: Lift's own model has a cube
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        objects = []
        for name in PIECES:
            material = CustomMaterial(texture=TEXTURE[name], tex_name=f"{name}_tex", mat_name=f"{name}_mat", tex_attrib={"type": "cube"},
                                      mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"})
            obj = BoxPatternObject(name, UNIT[name], PATTERN[name], material, DENSITY[name])
            setattr(self, name, obj)
            objects.append(obj)
        self.placement_initializer = SequentialCompositeSampler(name="ObjectSampler")
        for name, obj in zip(PIECES, objects):
            r = 0.0 if name == "base" else PLACEMENT_RANGE
            self.placement_initializer.append_sampler(UniformRandomSampler(
                name=f"{name}_sampler", mujoco_objects=obj, x_range=[-r, r], y_range=[-r, r],
                rotation=0.0 if name == "base" else PIECE_YAW, rotation_axis="z", ensure_object_boundary_in_range=False,
                ensure_valid_placement=True, reference_pos=self.table_offset, z_offset=0.001,
            ))
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=objects)

    def _setup_references(self) -> None:
        ManipulationEnv._setup_references(self)
        self.obj_body_id = {n: self.sim.model.body_name2id(getattr(self, n).root_body) for n in PIECES}

    def _setup_observables(self):
        observables = ManipulationEnv._setup_observables(self)
        if not self.use_object_obs:
            return observables
        modality = "object"
        sensors = []
        for name in PIECES:
            sensors += self._piece_sensors(name, modality)
        arm_pf = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_pf = self._get_arm_prefixes(self.robots[0])
        for piece in ("piece_1", "piece_2"):
            sensors += [self._get_obj_eef_sensor(f, f"{piece}_pos", f"{a}gripper_to_{piece}", modality) for a, f in zip(arm_pf, full_pf)]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _piece_sensors(self, name: str, modality: str) -> list:
        bid = self.obj_body_id[name]

        @sensor(modality=modality)
        def pos(obs_cache):
            return np.array(self.sim.data.body_xpos[bid])

        @sensor(modality=modality)
        def quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[bid]), to="xyzw")

        pos.__name__, quat.__name__ = f"{name}_pos", f"{name}_quat"
        return [pos, quat]

    def _held(self, name: str) -> bool:
        return bool(self._check_grasp(gripper=self.robots[0].gripper, object_geoms=getattr(self, name).contact_geoms))

    def stages(self) -> dict[str, bool]:
        """``{"piece_1": bool, "piece_2": bool}``: each piece assembled (see the module docstring)."""
        p = {n: np.array(self.sim.data.body_xpos[self.obj_body_id[n]]) for n in PIECES}
        one = np.linalg.norm(p["piece_1"][:2] - p["base"][:2]) < XY_THRESH and not self._held("piece_1")
        z_goal = p["base"][2] + 4 * UNIT["piece_2"]
        two = (np.linalg.norm(p["piece_2"][:2] - p["piece_1"][:2]) < XY_THRESH and abs(p["piece_2"][2] - z_goal) < Z_THRESH
               and not self._held("piece_2"))
        return {"piece_1": bool(one), "piece_2": bool(two)}

    def staged_rewards(self):
        """Sparse stages ``(piece 1 assembled, both assembled)`` as 0/1 floats."""
        st = self.stages()
        return float(st["piece_1"]), float(st["piece_1"] and st["piece_2"])

    def reward(self, action=None) -> float:
        r = 1.0 if self._check_success() else 0.0
        return r * self.reward_scale if self.reward_scale is not None else r

    def _check_success(self) -> bool:
        st = self.stages()
        return st["piece_1"] and st["piece_2"]

    def visualize(self, vis_settings) -> None:
        ManipulationEnv.visualize(self, vis_settings=vis_settings)
