"""States → observations: rebuild point clouds and proprioception of a dataset from ``sim_state``.

Recording can run at the full control rate without rendering; this pass renders afterwards,
and can re-render a dataset with other cameras or point counts. Every rendered key is written
episode by episode and committed after each episode (``ReplayStore.write_derived_episode``),
so an interrupted render resumes at the first episode a key still lacks.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Literal, Sequence

import numpy as np

from fgo_studio.errors import DatasetError
from fgo_studio.data.schema import NO_SIM_STATE, SIM_STATE_KEY
from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env, observe_states, use_model  # observe_states: also render's (docs/interfaces.md)
from fgo_studio.data.store import ReplayStore

RenderMode = Literal["pointcloud", "lowdim"]


def render_spec(task: str, cameras: Sequence[str] | None = None, n_points: int | None = None, camera_size: int | None = None,
                drop_static: bool | None = None):
    """The task's :class:`~fgo_studio.sim.tasks.TaskSpec` with cameras, point count, image side or
    ``drop_static`` overridden (None keeps the task's)."""
    from fgo_studio.errors import ConfigError
    from fgo_studio.sim.tasks import get_task

    try:
        spec = get_task(task)
    except ConfigError as e:
        raise DatasetError(f"the dataset's task cannot be rendered: {e}") from e
    changes = {}
    if cameras:
        changes["cameras"] = tuple(cameras)
    if n_points:
        changes["n_points"] = int(n_points)
    if camera_size:
        changes["camera_size"] = int(camera_size)
    if drop_static is not None:
        changes["drop_static"] = bool(drop_static)
    try:
        return dataclasses.replace(spec, **changes) if changes else spec
    except ConfigError as e:
        raise DatasetError(f"bad render settings: {e}") from e


def render_attrs(spec, obs_mode: str = "pointcloud") -> dict:
    """The ``render`` attributes a dataset records for clouds rendered with ``spec``."""
    return {"obs_mode": obs_mode, "cameras": list(spec.cameras), "n_points": spec.n_points,
            "camera_size": spec.camera_size, "drop_static": bool(spec.drop_static)}


def dataset_spec(task: str, render: dict | None):
    """The :class:`~fgo_studio.sim.tasks.TaskSpec` that renders observations like a dataset's
    ``render`` attributes say (a run folder's ``config.json`` keeps a copy): the same cameras,
    points, image side and ``drop_static``. A missing ``drop_static`` means False (datasets
    rendered before the option existed); no ``render`` at all gives the task's own spec."""
    if not render:
        return render_spec(task)
    return render_spec(task, render.get("cameras") or None, render.get("n_points") or None,
                       render.get("camera_size") or None, bool(render.get("drop_static", False)))


def render_dataset(
    path: str,
    cameras: Sequence[str] | None = None,
    n_points: int | None = None,
    camera_size: int | None = None,
    obs_mode: RenderMode = "pointcloud",
    force: bool = False,
    progress: bool = True,
    drop_static: bool | None = None,
) -> dict[str, int]:
    """Render the observation keys of every episode of the dataset at ``path`` from ``sim_state``.

    Args:
        path: the dataset (opened for append).
        cameras: camera names (default: the task's); keys are ``point_cloud_<camera>``.
        n_points: P per camera (default: the task's).
        camera_size: depth image side [pixels] (default: the task's).
        obs_mode: ``"pointcloud"`` renders ``agent_pos`` and the clouds; ``"lowdim"`` renders
            ``agent_pos`` and ``object_state``.
        force: render again even where a key is complete with the same shape.
        progress: show a tqdm bar over steps.
        drop_static: leave geoms welded to the world out of the clouds (default: as the dataset's
            ``render`` attributes say, else the task's).
            Clouds recorded with the other ``drop_static`` are rendered again, as with ``force``.

    Returns ``{key: episodes rendered in this call}``.
    """
    from tqdm import tqdm

    from fgo_studio.errors import ConfigError, ObservationError

    probe = ReplayStore.open(path, mode="r")
    if SIM_STATE_KEY not in probe.keys():
        raise DatasetError(NO_SIM_STATE.format(what="'dataset render'", path=repr(path)))
    with ReplayStore.open(path, mode="a") as store:
        before = store.attrs.get("render")
        if drop_static is None and before:
            drop_static = bool(before.get("drop_static", False))
        spec = render_spec(store.attrs["task"], cameras, n_points, camera_size, drop_static)
        if obs_mode == "pointcloud" and before and bool(before.get("drop_static", False)) != spec.drop_static:
            force = True  # same shapes, other clouds: every episode is rendered again
        if store.n_episodes == 0:
            return {}
        try:
            env = make_dataset_env(spec, obs_mode=obs_mode, model_seed=int(store.attrs.get("model_seed", MODEL_SEED)))
        except (ConfigError, ObservationError) as e:
            raise DatasetError(f"cannot build the renderer for task {spec.name!r}: {e}") from e
        try:
            shapes = dict(env.obs_shapes)
            start: dict[str, int] = {}
            for key, shape in shapes.items():
                if force:
                    store.begin_derived_key(key, shape, np.float32, restart=True)
                start[key] = store.begin_derived_key(key, shape, np.float32)
            store.update_attrs(render=render_attrs(spec, obs_mode))
            first = min(start.values())
            lengths = store.episode_lengths
            models = store.attrs.get("episode_models", {})  # imported demos with their own model_file
            own_xml = env.raw.sim.model.get_xml() if models else None
            current = None
            done = {k: 0 for k in shapes}
            bar = tqdm(total=int(lengths[first:].sum()), unit="step", desc="render", disable=not progress)
            for i in range(first, store.n_episodes):
                todo = [k for k in shapes if start[k] <= i]
                if models and models.get(str(i)) != current:
                    rel = models.get(str(i))
                    use_model(env, own_xml if rel is None else open(os.path.join(path, rel)).read())
                    current = rel
                states = store.get_episode(i, [SIM_STATE_KEY])[SIM_STATE_KEY]
                try:
                    obs = observe_states(env, states, on_step=lambda: bar.update(1))
                except ConfigError as e:  # a state of another model
                    raise DatasetError(f"episode {i}: stored states do not fit task {spec.name!r}: {e}") from e
                for k in todo:
                    store.write_derived_episode(k, i, obs[k])
                    done[k] += 1
            bar.close()
        finally:
            env.close()
    return done
