"""Build simulator envs for datasets with a reproducible model.

robosuite draws some model parameters when the env is constructed (Lift's cube size, for
example) from NumPy's global generator, and those are not part of the flattened MuJoCo state.
Rendering a dataset's states in another process therefore needs the same model: every env the
data layer builds is constructed with the global generator seeded with ``MODEL_SEED`` (stored
in the dataset as the ``model_seed`` attribute), then the generator is restored.

It also holds what both rendering (:mod:`~fgo_studio.data.render`) and importing
(:mod:`~fgo_studio.data.import_robosuite`) do with such an env: observe a sequence of stored
states (:func:`observe_states`) and load a demo's own MJCF model (:func:`use_model`).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

MODEL_SEED = 0
"""Seed of NumPy's global generator while robosuite builds the model."""


def make_dataset_env(spec, obs_mode: str = "lowdim", model_seed: int = MODEL_SEED, render: bool | None = None):
    """:func:`fgo_studio.sim.env.make_env` with the model drawn from ``model_seed``.

    Args:
        spec: a :class:`~fgo_studio.sim.tasks.TaskSpec` or task name.
        obs_mode: ``"lowdim"`` or ``"pointcloud"``.
        model_seed: seed of the model's random parameters (the dataset's ``model_seed``).
        render: force the depth renderer on/off.
    """
    from fgo_studio.data.schema import DP3_TASK, NO_SIM_STATE
    from fgo_studio.errors import DatasetError
    from fgo_studio.sim.env import make_env

    if spec == DP3_TASK:
        raise DatasetError(NO_SIM_STATE.format(what="a simulator env", path=f"task {DP3_TASK!r} (a DP3 dataset)"))
    saved = np.random.get_state()
    np.random.seed(int(model_seed) % (2**32))
    try:
        return make_env(spec, obs_mode=obs_mode, seed=None, render=render)
    finally:
        np.random.set_state(saved)


def observe_states(env, states: np.ndarray, on_step: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
    """Observations of every state: ``states (T, S) float64`` → ``{key: (T, *shape)}``.

    ``env`` is a :class:`fgo_studio.sim.env.SimEnv`; its pipeline decides the keys. Also returns
    ``joint_pos (T, 7) float64``.
    """
    frames: dict[str, list[np.ndarray]] = {}
    for s in states:
        env.set_state(s)
        obs = env.observe()
        obs["joint_pos"] = env.joint_positions()
        for k, v in obs.items():
            frames.setdefault(k, []).append(v)
        if on_step is not None:
            on_step()
    return {k: np.stack(v) for k, v in frames.items()}


def use_model(env, xml: str) -> None:
    """Load an MJCF ``xml`` into ``env`` (robosuite's ``reset_from_xml_string``) and rebuild its renderer."""
    had_cameras = env.pipeline.cameras is not None
    env.pipeline.close()
    env.raw.reset_from_xml_string(xml)
    env.raw.sim.forward()
    if had_cameras:
        env.pipeline.ensure_renderer()
