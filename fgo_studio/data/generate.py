"""Generate a dataset with a scripted expert, optionally with human-likeness noise; resumable.

Episode ``i`` is tried with reset/expert/noise seeds ``episode_seed(seed, i, attempt)`` for
``attempt = 0, 1, ...``. A failed attempt (the expert did not reach success) is not saved and
the next attempt seed is tried, up to ``MAX_ATTEMPTS``; the attempts are recorded in the
``generation`` attribute. Because the seeds depend only on ``(seed, i, attempt)``, running the
command again on the same path resumes and gives the same data as one uninterrupted run.
"""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np

from fgo_studio.errors import ConfigError, DatasetError, ObservationError
from fgo_studio.data.store import ReplayStore

NoiseKind = Literal["human", "none"]
GenObsMode = Literal["pointcloud", "lowdim", "none"]
MAX_ATTEMPTS = 10
ACTION_SPACE = "abs_pos3_rot6d_gripper1"
"""The 10-D absolute action of docs/interfaces.md."""
LOWDIM_OBS = ("agent_pos", "object_state")


def episode_seed(seed: int, episode: int, attempt: int = 0) -> int:
    """Seed of attempt ``attempt`` of episode ``episode``: a 32-bit draw of ``SeedSequence``."""
    return int(np.random.SeedSequence([int(seed), int(episode), int(attempt)]).generate_state(1)[0])


def _noise(kind: str):
    from fgo_studio.sim.human_noise import HumanNoise, HumanNoiseParams

    if kind == "none":
        return None, {"kind": "none"}
    if kind == "human":
        params = HumanNoiseParams()
        return HumanNoise(params), {"kind": "human", **params.to_dict()}
    raise ConfigError(f"noise must be 'human' or 'none', got {kind!r}")


def generate_dataset(
    task: str,
    episodes: int,
    noise: NoiseKind = "none",
    seed: int = 0,
    out: str | os.PathLike = "data/lift.zarr",
    obs_mode: GenObsMode = "pointcloud",
    progress: bool = True,
    cameras: tuple[str, ...] | None = None,
    n_points: int | None = None,
    camera_size: int | None = None,
    drop_static: bool | None = None,
    expert_spec: str = "",
) -> dict[str, Any]:
    """Record ``episodes`` successful expert episodes into the store at ``out`` (resumes).

    Args:
        task: registry key of ``fgo_studio.sim.TASKS`` with a scripted expert (lift, stack).
        episodes: total episodes the dataset should hold.
        noise: ``"human"`` (``HumanNoise`` at its default level) or ``"none"``.
        seed: base seed; episode ``i`` uses ``episode_seed(seed, i, attempt)``.
        out: dataset folder; created, or resumed when it exists with the same settings.
        obs_mode: ``"pointcloud"`` (default) renders ``point_cloud_<camera>`` while recording and
            keeps the low-dim keys too; ``"lowdim"`` keeps ``agent_pos`` and ``object_state``; ``"none"`` stores only
            ``sim_state``, actions, ``joint_pos`` and ``timestamp`` (render later).
        progress: show a tqdm bar over episodes.
        cameras, n_points, camera_size, drop_static: override the task's point-cloud settings
            (``obs_mode="pointcloud"`` only; recorded in the ``render`` attribute).
        expert_spec: ``""`` for the task's scripted expert, or ``"dapg:PATH.npz"`` for a DAPG
            policy converted by ``fgo-studio experts import-dapg`` (Adroit tasks; the dataset's
            ``source`` stays ``"scripted"``, its ``generation`` attribute records ``expert``
            ``"DapgExpert"`` and this ``expert_spec``).

    Returns ``{"path", "n_episodes", "new_episodes", "failed_attempts"}``.
    """
    from tqdm import tqdm

    from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
    from fgo_studio.sim.experts import make_expert
    from fgo_studio.sim.rollout import record_episode
    from fgo_studio.sim.tasks import get_task

    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes=}")
    if obs_mode not in ("pointcloud", "lowdim", "none"):
        raise ConfigError(f"obs_mode must be 'pointcloud', 'lowdim' or 'none', got {obs_mode!r}")
    from fgo_studio.data.render import render_attrs, render_spec

    get_task(task)  # ConfigError listing the tasks
    spec = render_spec(task, cameras, n_points, camera_size, drop_static)
    if expert_spec:
        from fgo_studio.sim.experts.dapg import parse_expert

        expert = parse_expert(expert_spec, task)
    else:
        expert = make_expert(task)
    if noise != "none" and spec.action_space != ACTION_SPACE:
        raise ConfigError(f"task {task!r} has {spec.action_space!r} actions; its experts take noise 'none' only (human noise acts on the 10-D arm action)")
    noise_model, noise_attrs = _noise(noise)
    settings = {"seed": int(seed), "obs_mode": obs_mode, "expert": type(expert).__name__}
    if expert_spec:
        settings["expert_spec"] = expert_spec
    out = os.fspath(out)
    if os.path.exists(out):
        store = ReplayStore.open(out, mode="a")
        a = store.attrs
        found = {"task": a.get("task"), "noise": a.get("noise", {}).get("kind"),
                 **{k: a.get("generation", {}).get(k) for k in settings}}
        want = {"task": task, "noise": noise, **settings}
        if obs_mode == "pointcloud" and a.get("render"):
            found["drop_static"] = bool(a["render"].get("drop_static", False))
            want["drop_static"] = spec.drop_static
        if found != want:
            store.close()
            raise DatasetError(f"{out!r} was generated with {found}; cannot resume it with {want}; choose another --out")
    else:
        store = ReplayStore.create(out, {
            "task": task, "control_rate": float(spec.control_freq), "action_space": spec.action_space,
            "source": "scripted", "noise": noise_attrs, "model_seed": MODEL_SEED,
            "episode_length": spec.episode_length,
            "generation": {**settings, "episode_seeds": [], "failed_attempts": 0},
            **({"render": render_attrs(spec)} if obs_mode == "pointcloud" else {}),
        })
    with store:
        gen = dict(store.attrs["generation"])
        start = store.n_episodes
        failed_before = int(gen["failed_attempts"])
        if start >= episodes:
            return {"path": out, "n_episodes": start, "new_episodes": 0, "failed_attempts": failed_before}
        env = make_dataset_env(spec, obs_mode="pointcloud" if obs_mode == "pointcloud" else "lowdim", model_seed=int(store.attrs.get("model_seed", MODEL_SEED)))
        try:
            bar = tqdm(total=episodes, initial=start, unit="episode", desc=f"generate {task}", disable=not progress)
            for i in range(start, episodes):
                for attempt in range(MAX_ATTEMPTS):
                    s = episode_seed(seed, i, attempt)
                    try:
                        ep, success = record_episode(env, expert, noise=noise_model, seed=s, render=obs_mode == "pointcloud")
                    except ObservationError:  # an impossible frame: count it as a failed attempt
                        success = False
                    if success:
                        break
                    gen["failed_attempts"] = int(gen["failed_attempts"]) + 1
                else:
                    raise DatasetError(
                        f"the {task!r} expert failed {MAX_ATTEMPTS} attempts in a row on episode {i}; "
                        f"{i} episodes are saved in {out!r}"
                    )
                if obs_mode == "none":
                    for k in LOWDIM_OBS:
                        ep.pop(k, None)
                gen["episode_seeds"] = [*gen["episode_seeds"], s]
                store.append_episode(ep, attrs_update={"generation": gen})
                bar.update(1)
                bar.set_postfix(failed=gen["failed_attempts"])
            bar.close()
        finally:
            env.close()
        return {"path": out, "n_episodes": store.n_episodes, "new_episodes": store.n_episodes - start,
                "failed_attempts": int(gen["failed_attempts"])}
