"""``StackThree``: MimicGen's three-cube stacking task, rebuilt on robosuite 1.5's ``Stack``.

Facts from MimicGen's ``StackThree`` (NVlabs/mimicgen 72bd767c, read only; its code is under the
NVIDIA Source Code License and nothing here is copied): cube A 0.02 m half-size (red), cube B
0.025 m (green), cube C 0.02 m (blue), placed by a uniform sampler in x, y ∈ ±0.10 m around the
table centre with a random yaw in [0, 2π). Success: A rests on B (A released, its centre more
than 4 cm above the table top, touching B) and C rests on A (C released, more than 8 cm above
the table, touching A). robosuite 1.5 changes MimicGen's 1.4 code needs (``SingleArmEnv`` →
``ManipulationEnv``, ``gripper`` a dict) are absorbed by subclassing 1.5's own ``Stack``, whose
references, observables and grasp check this class reuses.
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.environments.manipulation.stack import Stack
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import UniformRandomSampler
from robosuite.utils.transform_utils import convert_quat

CUBE_HALF = {"cubeA": 0.02, "cubeB": 0.025, "cubeC": 0.02}
"""Half side [m] of each cube."""
CUBE_RGBA = {"cubeA": (1, 0, 0, 1), "cubeB": (0, 1, 0, 1), "cubeC": (0, 0, 1, 1)}
CUBE_TEXTURE = {"cubeA": "WoodRed", "cubeB": "WoodGreen", "cubeC": "WoodBlue"}
PLACEMENT_RANGE = 0.10
"""Cubes are placed with x, y ∈ ±this [m] about the table centre."""
A_LIFT = 0.04
"""Cube A's centre must be this far [m] above the table top for "A on B"."""
C_LIFT = 0.08
"""Cube C's centre must be this far [m] above the table top for "C on A"."""


class StackThree(Stack):
    """Stack cube A on cube B, then cube C on cube A (Panda, table arena, robosuite 1.5).

    Takes ``Stack``'s keyword arguments. Adds ``cubeC`` (``self.cubeC``, body id
    ``self.cubeC_body_id``) and the observables ``cubeC_pos``, ``cubeC_quat`` (xyzw),
    ``cubeA_to_cubeC`` and ``gripper_to_cubeC`` to ``Stack``'s object state.
    """

    def _load_model(self) -> None:
        ManipulationEnv._load_model(self)  # robots only: Stack's own model has two cubes
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        cubes = []
        for name, half in CUBE_HALF.items():
            tex = CUBE_TEXTURE[name]
            material = CustomMaterial(texture=tex, tex_name=f"{name}_tex", mat_name=f"{name}_mat", tex_attrib={"type": "cube"},
                                      mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"})
            cube = BoxObject(name=name, size_min=[half] * 3, size_max=[half] * 3, rgba=list(CUBE_RGBA[name]), material=material)
            setattr(self, name, cube)
            cubes.append(cube)
        if self.placement_initializer is not None:
            self.placement_initializer.reset()
            self.placement_initializer.add_objects(cubes)
        else:
            self.placement_initializer = UniformRandomSampler(
                name="ObjectSampler", mujoco_objects=cubes, x_range=[-PLACEMENT_RANGE, PLACEMENT_RANGE],
                y_range=[-PLACEMENT_RANGE, PLACEMENT_RANGE], rotation=None,  # None: yaw uniform in [0, 2π)
                ensure_object_boundary_in_range=False, ensure_valid_placement=True, reference_pos=self.table_offset, z_offset=0.01,
            )
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=cubes)

    def _setup_references(self) -> None:
        super()._setup_references()
        self.cubeC_body_id = self.sim.model.body_name2id(self.cubeC.root_body)

    def _setup_observables(self):
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        modality = "object"

        @sensor(modality=modality)
        def cubeC_pos(obs_cache):
            return np.array(self.sim.data.body_xpos[self.cubeC_body_id])

        @sensor(modality=modality)
        def cubeC_quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[self.cubeC_body_id]), to="xyzw")

        @sensor(modality=modality)
        def cubeA_to_cubeC(obs_cache):
            if "cubeA_pos" in obs_cache and "cubeC_pos" in obs_cache:
                return obs_cache["cubeC_pos"] - obs_cache["cubeA_pos"]
            return np.zeros(3)

        sensors = [cubeC_pos, cubeC_quat, cubeA_to_cubeC]
        arm_pf = self._get_arm_prefixes(self.robots[0], include_robot_name=False)
        full_pf = self._get_arm_prefixes(self.robots[0])
        sensors += [self._get_obj_eef_sensor(f, "cubeC_pos", f"{a}gripper_to_cubeC", modality) for a, f in zip(arm_pf, full_pf)]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def stages(self) -> dict[str, bool]:
        """``{"a_on_b": bool, "c_on_a": bool}`` for the current state (see the module docstring)."""
        table_z = self.table_offset[2]
        gripper = self.robots[0].gripper
        a_z = self.sim.data.body_xpos[self.cubeA_body_id][2]
        c_z = self.sim.data.body_xpos[self.cubeC_body_id][2]
        a_on_b = (a_z > table_z + A_LIFT and not self._check_grasp(gripper=gripper, object_geoms=self.cubeA)
                  and self.check_contact(self.cubeA, self.cubeB))
        c_on_a = (c_z > table_z + C_LIFT and not self._check_grasp(gripper=gripper, object_geoms=self.cubeC)
                  and self.check_contact(self.cubeC, self.cubeA))
        return {"a_on_b": bool(a_on_b), "c_on_a": bool(c_on_a)}

    def staged_rewards(self):
        """Sparse stages as ``(r_reach, r_lift, r_stack)``: 0/1 for A on B, 0/1 for C on A (both
        needed for ``_check_success``; robosuite's dense Stack reward is not reproduced)."""
        st = self.stages()
        return 0.0, float(st["a_on_b"]), float(st["a_on_b"] and st["c_on_a"])

    def reward(self, action=None) -> float:
        r = 1.0 if self._check_success() else 0.0
        return r * self.reward_scale if self.reward_scale is not None else r

    def _check_success(self) -> bool:
        st = self.stages()
        return st["a_on_b"] and st["c_on_a"]

    def visualize(self, vis_settings) -> None:
        ManipulationEnv.visualize(self, vis_settings=vis_settings)
