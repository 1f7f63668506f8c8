"""Import robosuite ``demo.hdf5`` files (``collect_human_demonstrations``) into a ReplayStore.

Layout read::

    data                attrs: env (robosuite class name), env_info (JSON string)
    data/demo_N         attrs: model_file (MJCF string); may also carry env / env_info
    data/demo_N/states  (T, S) float64 flattened MuJoCo states
    data/demo_N/actions (T, 7) robosuite OSC_POSE actions (delta by default)

Each stored state is set in the task's env (same robosuite class) and replayed into the store:
``sim_state`` as recorded, ``action`` converted to the 10-D absolute target of docs/interfaces.md
(``action_delta`` keeps the original delta action), ``joint_pos``, ``timestamp`` and the
observations of the chosen mode. The demo's ``model_file`` is not loaded: the states are set in
the project's own model of the task, so parameters drawn at model construction (Lift's cube
size) may differ slightly from the recording's.
"""

from __future__ import annotations

import json
import os
import re
from typing import Any, Literal

import numpy as np

from fgo_studio.errors import ConfigError, DatasetError
from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore


def _demo_names(data) -> list[str]:
    names = [k for k in data.keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(names, key=lambda k: int(k.split("_")[1]))


def _controller_input_type(env_info: str | None) -> str:
    """``"delta"`` or ``"absolute"`` from robosuite's ``env_info`` JSON (default: delta)."""
    if not env_info:
        return "delta"
    try:
        info = json.loads(env_info)
    except (TypeError, json.JSONDecodeError) as e:
        raise DatasetError(f"attribute 'env_info' is not JSON: {e}") from e
    cfg = info.get("controller_configs", {})
    arm = cfg.get("body_parts", {}).get("right", cfg)
    return str(arm.get("input_type", "delta"))


def _task_for_env(env_name: str) -> str:
    from fgo_studio.sim.tasks import TASKS

    for name, spec in TASKS.items():
        if spec.env_name == env_name:
            return name
    raise DatasetError(
        f"robosuite env {env_name!r} has no FGO Studio task; available envs: {sorted(s.env_name for s in TASKS.values())}"
    )


def import_robosuite(
    demo_path: str | os.PathLike,
    out: str | os.PathLike,
    obs_mode: Literal["lowdim", "pointcloud", "none"] = "lowdim",
    progress: bool = True,
) -> dict[str, Any]:
    """Replay every demo of ``demo_path`` into a new (or partly imported) store at ``out``.

    Resumes: demos already in ``out`` (attribute ``import.demos``) are skipped. Returns
    ``{"path", "n_episodes", "new_episodes", "task"}``.
    """
    import h5py
    from tqdm import tqdm

    from fgo_studio.data.render import observe_states
    from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
    from fgo_studio.sim.actions import abs10_from_delta7, make_abs10, matrix_from_axis_angle
    from fgo_studio.sim.tasks import get_task

    demo_path, out = os.fspath(demo_path), os.fspath(out)
    if not os.path.isfile(demo_path):
        raise DatasetError(f"no robosuite demo file at {demo_path!r}")
    try:
        f = h5py.File(demo_path, "r")
    except OSError as e:
        raise DatasetError(f"{demo_path!r} is not an HDF5 file: {e}") from e
    with f:
        if "data" not in f:
            raise DatasetError(f"{demo_path!r} has no 'data' group; expected robosuite's demo.hdf5 layout")
        data = f["data"]
        names = _demo_names(data)
        if not names:
            raise DatasetError(f"{demo_path!r} holds no 'data/demo_N' groups")
        first = data[names[0]]
        env_name = data.attrs.get("env", first.attrs.get("env"))
        if env_name is None:
            raise DatasetError(f"{demo_path!r} has no 'env' attribute on 'data' or '{names[0]}'")
        env_info = data.attrs.get("env_info", first.attrs.get("env_info"))
        input_type = _controller_input_type(env_info)
        task = _task_for_env(str(env_name))
        spec = get_task(task)
        if os.path.exists(out):
            store = ReplayStore.open(out, mode="a")
            if store.attrs.get("import", {}).get("file") != os.path.abspath(demo_path):
                store.close()
                raise DatasetError(f"{out!r} exists and was not imported from {demo_path!r}; choose another output path")
        else:
            store = ReplayStore.create(out, {
                "task": task, "control_rate": float(spec.control_freq), "action_space": "abs_pos3_rot6d_gripper1",
                "source": "teleop", "noise": {"kind": "unknown"}, "model_seed": MODEL_SEED,
                "import": {"file": os.path.abspath(demo_path), "env": str(env_name), "input_type": input_type, "demos": []},
            })
        with store:
            meta = dict(store.attrs["import"])
            todo = names[len(meta["demos"]):]
            if not todo:
                return {"path": out, "n_episodes": store.n_episodes, "new_episodes": 0, "task": task}
            env = make_dataset_env(spec, obs_mode="pointcloud" if obs_mode == "pointcloud" else "lowdim",
                                   model_seed=int(store.attrs.get("model_seed", MODEL_SEED)))
            try:
                total = sum(int(data[n]["states"].shape[0]) for n in todo if "states" in data[n])
                bar = tqdm(total=total, unit="step", desc="import", disable=not progress)
                for name in todo:
                    g = data[name]
                    for k in ("states", "actions"):
                        if k not in g:
                            raise DatasetError(f"'{name}' has no '{k}' dataset")
                    states = np.asarray(g["states"], dtype=np.float64)
                    actions = np.asarray(g["actions"], dtype=np.float64)
                    if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions) or len(states) == 0:
                        raise DatasetError(f"'{name}' needs states (T, S) and actions (T, A) with the same T >= 1, got {states.shape} and {actions.shape}")
                    if actions.shape[1] != 7:
                        raise DatasetError(f"'{name}' actions must be single-arm OSC_POSE (T, 7), got {actions.shape}")
                    S = env.get_state().shape[0]
                    if states.shape[1] != S:
                        raise DatasetError(f"'{name}' states have {states.shape[1]} entries; task {task!r} expects {S}")
                    poses: list[tuple[np.ndarray, np.ndarray]] = []

                    def _pose() -> None:
                        poses.append(env.eef_pose())
                        bar.update(1)

                    obs = observe_states(env, states, on_step=_pose)
                    if input_type == "absolute":
                        a10 = [make_abs10(a[:3], matrix_from_axis_angle(a[3:6]), a[6]) for a in actions]
                    else:
                        a10 = [abs10_from_delta7(a, p, R) for a, (p, R) in zip(actions, poses)]
                    ep = {SIM_STATE_KEY: states, "action": np.asarray(a10, np.float32), "joint_pos": obs.pop("joint_pos"),
                          "timestamp": np.arange(len(states)) * spec.dt}
                    if input_type != "absolute":
                        ep["action_delta"] = actions.astype(np.float32)
                    if obs_mode != "none":
                        ep.update(obs)
                    meta["demos"] = [*meta["demos"], name]
                    store.append_episode(ep, attrs_update={"import": meta})
                bar.close()
            finally:
                env.close()
            return {"path": out, "n_episodes": store.n_episodes, "new_episodes": len(todo), "task": task}
