"""Import robosuite ``demo.hdf5`` files and robomimic hdf5 files into a ReplayStore.

Layouts read::

    data                attrs: env + env_info (robosuite's collect_human_demonstrations), or
                               env_args (JSON: env_name, env_kwargs with controller_configs) + total (robomimic)
    data/demo_N         attrs: model_file (MJCF string), num_samples (robomimic); may carry env / env_info
    data/demo_N/states  (T, S) float64 flattened MuJoCo states
    data/demo_N/actions (T, 7) OSC_POSE actions: delta, or absolute when the controller is absolute
    data/demo_N/actions_abs, data/demo_N/action_dict/{abs_pos, abs_rot_axis_angle | abs_rot_6d, gripper}  (optional)
    mask/<filter key>   demo names (robomimic's train / valid splits)

Each stored state is set in the task's env (same robosuite class, rebuilt from the demo's
``model_file`` when that differs from ours) and replayed into the store: ``sim_state`` as
recorded, ``action`` as the 10-D absolute target of docs/interfaces.md (``action_delta`` keeps a
delta action), ``joint_pos``, ``timestamp`` and the observations of the chosen mode.
"""

from __future__ import annotations

import copy
import json
import os
import re
from typing import Any, Literal

import numpy as np

from fgo_studio.atomic import atomic_write_text
from fgo_studio.errors import DatasetError
from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env, observe_states, use_model
from fgo_studio.data.store import ReplayStore


def _demo_names(data) -> list[str]:
    names = [k for k in data.keys() if re.fullmatch(r"demo_\d+", k)]
    return sorted(names, key=lambda k: int(k.split("_")[1]))


def _json_attr(value: Any, name: str) -> dict:
    if value is None:
        return {}
    if isinstance(value, bytes):
        value = value.decode()
    try:
        out = json.loads(value) if isinstance(value, str) else dict(value)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"attribute {name!r} is not JSON: {e}") from e
    if not isinstance(out, dict):
        raise DatasetError(f"attribute {name!r} must be a JSON object, got {type(out).__name__}")
    return out


def env_metadata(data, first) -> dict[str, Any]:
    """Env name and controller settings of a robosuite ``demo.hdf5`` or a robomimic file.

    robosuite writes ``data.attrs["env"]`` and ``env_info`` (JSON with ``controller_configs``);
    robomimic writes ``data.attrs["env_args"]`` (JSON ``{"env_name", "type", "env_kwargs"}``, the
    controller in ``env_kwargs["controller_configs"]``) and ``total``. Both robosuite 1.5's
    composite configs (``body_parts.right.input_type``, ``input_ref_frame``, default ``"base"``)
    and 1.4's flat ones (``control_delta``, world frame) are read.

    Returns ``{"env_name", "input_type", "ref_frame", "controller", "env_kwargs", "layout"}``.
    """
    env_args = _json_attr(data.attrs.get("env_args"), "env_args")
    env_info = _json_attr(data.attrs.get("env_info", first.attrs.get("env_info")), "env_info")
    env_name = data.attrs.get("env", first.attrs.get("env")) or env_args.get("env_name") or env_info.get("env_name")
    if isinstance(env_name, bytes):
        env_name = env_name.decode()
    env_kwargs = env_args.get("env_kwargs", {}) if isinstance(env_args.get("env_kwargs", {}), dict) else {}
    cfg = env_kwargs.get("controller_configs") or env_info.get("controller_configs") or {}
    arm = cfg.get("body_parts", {}).get("right", cfg) if isinstance(cfg, dict) else {}
    if "input_type" in arm:
        input_type = str(arm["input_type"])
    elif "control_delta" in arm:
        input_type = "delta" if arm["control_delta"] else "absolute"
    else:
        input_type = "delta"
    if input_type not in ("delta", "absolute"):
        raise DatasetError(f"controller input_type must be 'delta' or 'absolute', got {input_type!r}")
    ref_frame = str(arm.get("input_ref_frame", "base" if "body_parts" in cfg else "world"))
    return {"env_name": None if env_name is None else str(env_name), "input_type": input_type, "ref_frame": ref_frame,
            "controller": str(arm.get("type", "OSC_POSE")) if arm else "OSC_POSE", "env_kwargs": env_kwargs,
            "layout": "robomimic" if env_args else "robosuite"}


def read_masks(f, names: list[str]) -> dict[str, list[int]]:
    """robomimic's filter keys (``mask/<key>``: demo names) as episode indices in import order."""
    if "mask" not in f:
        return {}
    index = {n: i for i, n in enumerate(names)}
    out = {}
    for key in f["mask"]:
        demos = [d.decode() if isinstance(d, bytes) else str(d) for d in np.asarray(f["mask"][key]).tolist()]
        out[str(key)] = sorted(index[d] for d in demos if d in index)
    return out


def absolute_actions(g, meta: dict[str, Any]) -> tuple[np.ndarray | None, str]:
    """``(T, 7)`` absolute OSC actions (position, axis-angle, gripper) in the controller's frame, and where they came from.

    Absolute when the controller is (``actions`` as they are), else ``actions_abs`` or
    ``action_dict/abs_pos`` + ``abs_rot_axis_angle`` | ``abs_rot_6d`` + ``gripper`` when the file
    holds them; ``None`` when only delta actions exist.
    """
    from fgo_studio.sim.actions import axis_angle_from_matrix, matrix_from_rot6d

    if meta["input_type"] == "absolute":
        return np.asarray(g["actions"], np.float64), "actions (absolute controller)"
    if "actions_abs" in g:
        return np.asarray(g["actions_abs"], np.float64), "actions_abs"
    ad = g.get("action_dict")
    if ad is not None and "abs_pos" in ad and "gripper" in ad and ("abs_rot_axis_angle" in ad or "abs_rot_6d" in ad):
        pos = np.asarray(ad["abs_pos"], np.float64)
        if "abs_rot_axis_angle" in ad:
            rot = np.asarray(ad["abs_rot_axis_angle"], np.float64)
        else:
            # robomimic's 6-D rotation is pytorch3d's: the first two *rows* of the matrix
            R = np.swapaxes(matrix_from_rot6d(np.asarray(ad["abs_rot_6d"], np.float64)), -1, -2)
            rot = axis_angle_from_matrix(R)
        grip = np.asarray(ad["gripper"], np.float64).reshape(len(pos), -1)[:, :1]
        return np.concatenate([pos, rot, grip], axis=1), "action_dict (abs_pos, abs_rot, gripper)"
    return None, "actions (delta, converted to absolute)"


def _task_for_env(env_name: str) -> str:
    from fgo_studio.sim.tasks import TASKS

    for name, spec in TASKS.items():
        if spec.env_name == env_name:
            return name
    raise DatasetError(
        f"robosuite env {env_name!r} has no FGO Studio task; available envs: {sorted(s.env_name for s in TASKS.values())}"
    )


def _local_assets(xml: str) -> str:
    """Point mesh/texture paths of another machine's robosuite install at this one's assets."""
    from robosuite.models import assets_root

    return re.sub(r'file="[^"]*?/robosuite/models/assets/', f'file="{assets_root}/', xml)


def _same_model(a, b) -> bool:
    """Whether two ``MjModel``s have the same bodies and geoms (types, sizes, placements): what states
    and clouds depend on. Masses are not compared: an MJCF written by ``get_xml`` and compiled again
    may infer mesh inertias differently."""
    if (a.nq, a.nv, a.ngeom, a.nbody) != (b.nq, b.nv, b.ngeom, b.nbody):
        return False
    return bool(np.array_equal(a.geom_type, b.geom_type) and np.allclose(a.geom_size, b.geom_size, rtol=0, atol=1e-6)
                and np.allclose(a.geom_pos, b.geom_pos, rtol=0, atol=1e-6))


def demo_model(own, xml: str | bytes | None) -> tuple[str | None, str]:
    """Decide whether a demo's ``model_file`` must replace our model of the task.

    Returns ``(xml or None, note)``: the (asset-path-fixed) XML when it compiles and differs from
    our ``MjModel`` ``own``, ``None`` when it is the same model, missing, or cannot be compiled (``note``
    says which, so the import can report it).
    """
    import mujoco

    if xml is None:
        return None, "no model_file; states replayed in FGO Studio's model"
    if isinstance(xml, bytes):
        xml = xml.decode()
    fixed = _local_assets(str(xml))
    try:
        theirs = mujoco.MjModel.from_xml_string(fixed)
    except Exception as e:  # noqa: BLE001 - mujoco raises ValueError with the parser message
        return None, f"cannot rebuild the scene from model_file ({type(e).__name__}: {str(e).splitlines()[0][:200]}); states replayed in FGO Studio's model"
    if _same_model(theirs, own):
        return None, "model_file matches FGO Studio's model"
    return fixed, "scene rebuilt from model_file (it differs from FGO Studio's model)"


def base_pose(env) -> tuple[np.ndarray, np.ndarray]:
    """World pose of robot0's base (position (3,), rotation (3, 3)): the frame of input_ref_frame='base'."""
    robot = env.raw.robots[0]
    sim = env.raw.sim
    bid = sim.model.body_name2id(robot.robot_model.root_body)
    return np.array(sim.data.body_xpos[bid]), np.array(sim.data.body_xmat[bid]).reshape(3, 3)


def import_robosuite(
    demo_path: str | os.PathLike,
    out: str | os.PathLike,
    obs_mode: Literal["lowdim", "pointcloud", "none"] = "lowdim",
    progress: bool = True,
) -> dict[str, Any]:
    """Replay every demo of ``demo_path`` (robosuite ``demo.hdf5`` or robomimic layout) into a store at ``out``.

    - The env comes from ``data.attrs["env"]`` or robomimic's ``env_args["env_name"]``; the
      controller (``input_type``, ``input_ref_frame``) from ``env_info`` or ``env_args["env_kwargs"]``.
    - ``action`` is the 10-D absolute target: absolute actions (an absolute controller,
      ``actions_abs`` or ``action_dict``) are taken as they are (base frame → world when the
      controller's frame is the robot base); delta actions are converted with the eef pose and
      kept as ``action_delta``.
    - ``mask/<key>`` filter keys become the ``splits`` attribute (episode indices; the trainer
      uses ``train`` / ``valid``).
    - A demo whose ``model_file`` differs from our model of the task (Lift's cube size, ...) is
      observed in its own model, saved as ``PATH/models/<demo>.xml`` and listed in
      ``episode_models`` so ``dataset render`` uses it too. One that cannot be compiled is
      replayed in our model and reported in ``import.model_notes``.

    Resumes: demos already in ``out`` (attribute ``import.demos``) are skipped. Returns
    ``{"path", "n_episodes", "new_episodes", "task", "action_source", "splits", "model_notes"}``.
    """
    import h5py
    from tqdm import tqdm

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
            raise DatasetError(f"{demo_path!r} has no 'data' group; expected robosuite's demo.hdf5 or robomimic's layout")
        data = f["data"]
        names = _demo_names(data)
        if not names:
            raise DatasetError(f"{demo_path!r} holds no 'data/demo_N' groups")
        first = data[names[0]]
        meta_env = env_metadata(data, first)
        if meta_env["env_name"] is None:
            raise DatasetError(f"{demo_path!r} has no 'env' attribute on 'data' or '{names[0]}' and no 'env_args' with 'env_name'")
        if meta_env["controller"] not in ("OSC_POSE",):
            raise DatasetError(f"{demo_path!r} uses controller {meta_env['controller']!r}; only single-arm OSC_POSE demos import")
        if meta_env["ref_frame"] not in ("world", "base"):
            raise DatasetError(f"controller input_ref_frame must be 'world' or 'base', got {meta_env['ref_frame']!r}")
        env_name, input_type = meta_env["env_name"], meta_env["input_type"]
        task = _task_for_env(env_name)
        spec = get_task(task)
        splits = read_masks(f, names)
        if os.path.exists(out):
            store = ReplayStore.open(out, mode="a")
            if store.attrs.get("import", {}).get("file") != os.path.abspath(demo_path):
                store.close()
                raise DatasetError(f"{out!r} exists and was not imported from {demo_path!r}; choose another output path")
        else:
            store = ReplayStore.create(out, {
                "task": task, "control_rate": float(spec.control_freq), "action_space": "abs_pos3_rot6d_gripper1",
                "source": "teleop", "noise": {"kind": "unknown"}, "model_seed": MODEL_SEED,
                "import": {"file": os.path.abspath(demo_path), "env": env_name, "input_type": input_type,
                           "ref_frame": meta_env["ref_frame"], "layout": meta_env["layout"], "demos": [],
                           "action_source": {}, "model_notes": {}},
            })
        with store:
            meta = dict(store.attrs["import"])
            meta.setdefault("action_source", {})
            meta.setdefault("model_notes", {})
            todo = names[len(meta["demos"]):]
            result = {"path": out, "task": task, "splits": splits}
            if not todo:
                if splits and store.attrs.get("splits") != splits:
                    store.update_attrs(splits=splits)
                return {**result, "n_episodes": store.n_episodes, "new_episodes": 0,
                        "action_source": meta["action_source"], "model_notes": meta["model_notes"]}
            env = make_dataset_env(spec, obs_mode="pointcloud" if obs_mode == "pointcloud" else "lowdim",
                                   model_seed=int(store.attrs.get("model_seed", MODEL_SEED)))
            own_xml = env.raw.sim.model.get_xml()
            own_model = copy.deepcopy(env.raw.sim.model._model)  # compared against, whichever model is loaded
            current = None  # None = our own model is loaded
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
                    xml, note = demo_model(own_model, g.attrs.get("model_file"))
                    if xml != current:
                        use_model(env, own_xml if xml is None else xml)
                        current = xml
                    S = env.get_state().shape[0]
                    if states.shape[1] != S:
                        raise DatasetError(f"'{name}' states have {states.shape[1]} entries; task {task!r} expects {S}")
                    abs7, source = absolute_actions(g, meta_env)
                    if abs7 is not None and abs7.shape != (len(states), 7):
                        raise DatasetError(f"'{name}' absolute actions ({source}) must be (T, 7) = {(len(states), 7)}, got {abs7.shape}")
                    poses: list[tuple[np.ndarray, np.ndarray]] = []
                    base: list[tuple[np.ndarray, np.ndarray]] = []

                    def _pose() -> None:
                        poses.append(env.eef_pose())
                        if not base:
                            base.append(base_pose(env))
                        bar.update(1)

                    obs = observe_states(env, states, on_step=_pose)
                    if abs7 is not None:
                        if meta_env["ref_frame"] == "base":  # world = base pose ∘ target
                            p0, R0 = base[0]
                            a10 = [make_abs10(p0 + R0 @ a[:3], R0 @ matrix_from_axis_angle(a[3:6]), a[6]) for a in abs7]
                        else:
                            a10 = [make_abs10(a[:3], matrix_from_axis_angle(a[3:6]), a[6]) for a in abs7]
                    else:
                        a10 = [abs10_from_delta7(a, p, R) for a, (p, R) in zip(actions, poses)]
                    ep = {SIM_STATE_KEY: states, "action": np.asarray(a10, np.float32), "joint_pos": obs.pop("joint_pos"),
                          "timestamp": np.arange(len(states)) * spec.dt}
                    if input_type != "absolute":
                        ep["action_delta"] = actions.astype(np.float32)
                    if obs_mode != "none":
                        ep.update(obs)
                    i = store.n_episodes
                    extra: dict[str, Any] = {}
                    if xml is not None:
                        rel = os.path.join("models", f"{name}.xml")
                        atomic_write_text(os.path.join(out, rel), xml)
                        extra["episode_models"] = {**store.attrs.get("episode_models", {}), str(i): rel}
                    meta["demos"] = [*meta["demos"], name]
                    meta["action_source"] = {**meta["action_source"], name: source}
                    meta["model_notes"] = {**meta["model_notes"], name: note}
                    if splits:
                        extra["splits"] = splits
                    store.append_episode(ep, attrs_update={"import": meta, **extra})
                bar.close()
            finally:
                env.close()
            return {**result, "n_episodes": store.n_episodes, "new_episodes": len(todo),
                    "action_source": meta["action_source"], "model_notes": meta["model_notes"]}
