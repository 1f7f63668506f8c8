"""Evaluation on the simulation tasks: seeded rollouts, success, smoothness and latency.

Episode ``i`` of an evaluation uses seed ``seed + i`` both for the initial object placement and
for the policy's sampling noise, so several checkpoints are evaluated on the SAME seeds and a
fixed seed gives the same rollout.

A rollout keeps a rolling history of ``To = n_obs_steps`` observation frames (the first frame
is repeated until the history is full), asks the controller (``trainers.evaluate.baselines``) for the
next actions (``Ta = n_action_steps`` per chunk for the plain policy and the low-pass baseline,
one per step for temporal ensembling), executes them, and stops at the first success or after
the task's episode length.

Per episode: ``success``, ``length`` (control steps), ``atv`` (action units per step, over the
first 32 executed commands), ``jerk_rms`` (rad/s³, from the joint positions at control steps
0..31, Δt = 1/20 s) and ``latency_ms`` (mean inference time per controller call). Aggregates
are mean ± std over episodes. Results go to a JSON file (written atomically) and, as an
``eval`` event, into the ``events.jsonl`` of each checkpoint's run folder.

An evaluation run with a ``run_dir`` (an eval job's folder) also stores every episode for
playback: ``RUN/rollouts/<checkpoint index:02d>/seed_<seed:05d>.npz`` holding
:data:`ROLLOUT_KEYS`; the episode's entry in the results names that file, relative to ``RUN``
(``"rollout"``). Read one back with :func:`load_rollout`.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro

from fgo_studio.atomic import atomic_path
from fgo_studio.config import is_point_cloud_key
from fgo_studio.errors import ConfigError, ObservationError
from fgo_studio.metrics import APPROACH_STEPS, CONTROL_DT, atv, format_mean_std, jerk_rms, mean_std
from trainers.run_folder import EventLog, read_json, write_json_atomic


ROLLOUT_KEYS = {
    "states": "(T+1, S) float64 MuJoCo states (env.get_state()), before each action and after the last",
    "actions": "(T, Da) float32 executed actions, action units",
    "eef_pos": "(T+1, 3) float32 end-effector (grip_site) world position [m] at each state",
    "joint_pos": "(T+1, 7) float64 robot joint positions [rad] at each state",
    "chunks": "(P, N, Da) float32 the full chunk predicted at each plan (filtered for low-pass baselines)",
    "chunk_steps": "(P,) int64 control step at which each chunk was planned",
    "chunk_offset": "() int64 index in a chunk of the first executed action (n_obs_steps - 1)",
}
"""Arrays of one stored rollout (see the module docstring); chunk ``p`` entry ``j`` is the plan for
control step ``chunk_steps[p] + j - chunk_offset``."""


def save_rollout(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    """Write one rollout's arrays to ``path`` (.npz) atomically (temporary file, fsync, rename)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)  # a file object, so numpy does not append ".npz" to the temporary name


def load_rollout(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a rollout written by an evaluation run; raises :class:`ConfigError` naming a bad file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ConfigError(f"cannot read rollout file {os.fspath(path)!r}: {e}") from e
    missing = sorted(set(ROLLOUT_KEYS) - set(out))
    if missing:
        raise ConfigError(f"rollout file {os.fspath(path)!r} lacks keys {missing}; found {sorted(out)}")
    return out


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate checkpoints on the simulation task with seeded rollouts (same seeds for all)."""

    checkpoints: tyro.conf.Positional[tuple[str, ...]] = ()
    """Checkpoint files (.pt) to evaluate."""
    episodes: int = 50
    seed: int = 0
    """Episode i uses seed + i, for every checkpoint."""
    baseline: str = "none"
    """'none', 'ensemble' (ACT temporal ensembling) or 'lowpass<f>' (post-hoc DCT low-pass, e.g. lowpass4)."""
    out: str = "results.json"
    task: str | None = None
    """Simulation task; default: the task recorded in the checkpoint's run config, else 'lift'."""
    obs: Literal["auto", "lowdim", "pointcloud"] = "auto"
    """auto: point clouds iff the policy uses point_cloud_* keys."""
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    max_steps: int | None = None
    """Cap on control steps per episode (default: the task's episode length)."""
    threads: int | None = None
    """torch CPU threads (None: 'fgo-studio eval' and eval jobs take a fair share of the cores, fgo_studio.cpu;
    run_eval itself leaves torch's setting)."""
    sample_schedule: Literal["linear", "cosine", "constant"] | None = None
    """FGO sampling ablation: override the checkpoint's f_t/ω_t schedule ('constant' fixes ω = sample_weight)."""
    sample_weight: float | None = None
    """FGO sampling ablation: the constant ω of sample_schedule='constant' (default 1 = fine branch only)."""
    sample_f_base: int | None = None
    """FGO sampling ablation: override f_base at sampling; f_base = horizon keeps f_t = N at every step
    (the fine branch over the full band: FGO's network sampled like DP3)."""
    success_hold: int = 1
    """Consecutive control steps the task's success check must hold for an episode to count (and
    end): 1 = the first success (FGO Studio's rule); the paper's protocol uses 11
    (fgo_studio.sim.rollout.PAPER_SUCCESS_HOLD, robosuite's task_completion_hold_count).
    Recorded in the results as ``success_hold``."""
    batch_envs: int = 1
    """Episodes run at once, one simulator each, their chunks sampled in one batched policy call
    (trainers.evaluate.batched); 1 = one episode after the other. Same seeds and metrics either way."""

    def sampling_overrides(self) -> dict[str, Any]:
        """The cut-off settings (FGO's ``FrequencyGuidance`` fields) this evaluation overrides at sampling (``{}`` when none)."""
        d = {"schedule": self.sample_schedule, "constant_weight": self.sample_weight, "f_base": self.sample_f_base}
        return {k: v for k, v in d.items() if v is not None}

    def __post_init__(self) -> None:
        from fgo_studio.config import FrequencyGuidance

        FrequencyGuidance(**self.sampling_overrides())  # its own range checks and messages
        if self.sample_weight is not None and self.sample_schedule != "constant":
            raise ConfigError(f"sample_weight needs sample_schedule='constant', got {self.sample_schedule=}")
        if not self.checkpoints:
            raise ConfigError("give at least one checkpoint to evaluate")
        if self.episodes < 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes=}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps=}")
        if self.batch_envs < 1:
            raise ConfigError(f"batch_envs must be >= 1, got {self.batch_envs=}")
        if self.success_hold < 1:
            raise ConfigError(f"success_hold must be >= 1 consecutive steps, got {self.success_hold=}")
        from trainers.evaluate.baselines import check_baseline

        check_baseline(self.baseline)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "EvalConfig":
        from fgo_studio.config import dataclass_from_dict

        return dataclass_from_dict(EvalConfig, d, "evaluation config fields")


def apply_sampling_overrides(loaded: list, over: dict[str, Any]) -> None:
    """Replace the settings of every loaded policy with ``over`` applied (sampling ablations); each
    must be of a method with ``uses_cutoff`` (FGO)."""
    from fgo_studio.registry import get_method, methods_with

    for ck in loaded:
        if not get_method(ck.config.policy).uses_cutoff:
            with_cutoff = ", ".join(methods_with(uses_cutoff=True))
            raise ConfigError(f"sampling overrides {sorted(over)} apply to methods with a cut-off ({with_cutoff}); "
                              f"{ck.config.policy!r} was given")
        if over.get("f_base", 0) > ck.config.horizon:
            raise ConfigError(f"sample_f_base must be <= the checkpoint's horizon {ck.config.horizon}, got {over['f_base']}")
        pol = ck.policy
        try:
            settings = dataclasses.replace(pol.cfg.settings, **over)
        except TypeError as e:
            raise ConfigError(f"sampling overrides {sorted(over)} do not fit {ck.config.policy!r}'s settings: {e}") from e
        pol.cfg = dataclasses.replace(pol.cfg, settings=settings)


def run_config_of(checkpoint: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint's run folder config (``RUN/config.json``: task, model_seed, ...), or ``{}``."""
    cfg = Path(checkpoint).resolve().parent.parent / "config.json"
    if cfg.exists():
        try:
            d = read_json(cfg)
            return d if isinstance(d, dict) else {}
        except Exception:  # noqa: BLE001 - a broken side file must not stop an evaluation
            return {}
    return {}


def rollout(env: Any, controller: Any, obs_keys: list[str], n_obs_steps: int, seed: int, max_steps: int, device: Any = "cpu",
            record: dict[str, Any] | None = None, success_hold: int = 1) -> dict[str, Any]:
    """One seeded episode; returns its metrics (see the module docstring).

    With ``record`` (an empty dict), the episode's arrays are put into it (see :data:`ROLLOUT_KEYS`).
    The episode succeeds (and ends) once the success check has held ``success_hold`` steps in a row.
    """
    import torch

    from fgo_studio.sim.rollout import SuccessHold

    hold = SuccessHold(success_hold)

    obs = env.reset(seed=seed)
    missing = [k for k in obs_keys if k not in obs]
    if missing:
        raise ObservationError(f"the policy needs observation keys {missing}; the env gives {sorted(obs)}")
    hist = deque([obs] * n_obs_steps, maxlen=n_obs_steps)
    controller.reset()
    gen = torch.Generator(device=device).manual_seed(int(seed))
    actions: list[np.ndarray] = []
    joints = [env.joint_positions()]
    latencies: list[float] = []
    success, t = False, 0
    rec_on = record is not None
    states, eef, chunks, chunk_steps = ([env.get_state()], [env.eef_pose()[0]], [], []) if rec_on else ([], [], [], [])
    while t < max_steps and not success:
        o = {k: torch.from_numpy(np.stack([h[k] for h in hist]).astype(np.float32))[None].to(device) for k in obs_keys}
        t0 = time.perf_counter()
        acts = controller.plan(o, generator=gen)
        latencies.append((time.perf_counter() - t0) * 1e3)
        if rec_on:
            chunk = getattr(controller, "last_chunk", None)
            chunks.append(np.asarray(chunk if chunk is not None else acts, dtype=np.float32))
            chunk_steps.append(t)
        for a in acts:
            obs, info = env.step(a)
            t += 1
            hist.append(obs)
            actions.append(np.asarray(a, dtype=np.float64))
            joints.append(env.joint_positions())
            if rec_on:
                states.append(env.get_state())
                eef.append(env.eef_pose()[0])
            if hold.update(bool(info["success"])):
                success = True
            if success or t >= max_steps:
                break
    if rec_on:
        record.update(states=np.stack(states).astype(np.float64), actions=np.stack(actions).astype(np.float32),
                      eef_pos=np.stack(eef).astype(np.float32), chunks=np.stack(chunks), chunk_steps=np.asarray(chunk_steps, np.int64),
                      joint_pos=np.stack(joints).astype(np.float64))
    return {
        "seed": int(seed),
        "success": bool(success),
        "length": int(t),
        "atv": atv(np.stack(actions), window=APPROACH_STEPS),
        "jerk_rms": jerk_rms(np.stack(joints), dt=CONTROL_DT, window=APPROACH_STEPS),
        "latency_ms": float(np.mean(latencies)),
        "n_plans": len(latencies),
    }


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean ± std over episodes of success (0/1), length, ATV, JerkRMS and latency."""
    return {
        "success_rate": mean_std([float(e["success"]) for e in episodes]),
        "length": mean_std([e["length"] for e in episodes]),
        "atv": mean_std([e["atv"] for e in episodes]),
        "jerk_rms": mean_std([e["jerk_rms"] for e in episodes]),
        "latency_ms": mean_std([e["latency_ms"] for e in episodes]),
    }


def evaluate_policy(policy: Any, env: Any, seeds: list[int], baseline: str = "none", max_steps: int | None = None,
                    progress: Any = None, cancel: Any = None, rollout_dir: str | os.PathLike | None = None,
                    rollout_rel: str = "", success_hold: int = 1) -> list[dict[str, Any]]:
    """Roll out ``policy`` (wrapped by ``baseline``) once per seed; returns per-episode metrics.

    With ``rollout_dir``, each episode's arrays go to ``rollout_dir/seed_<seed:05d>.npz`` and its
    entry gets ``"rollout": rollout_rel + that file name``.
    """
    from trainers.evaluate.baselines import make_controller, policy_config

    cfg = policy_config(policy)
    controller = make_controller(policy, baseline)
    steps = int(max_steps or env.spec.episode_length)
    out = []
    for s in seeds:
        if cancel is not None and cancel.cancelled:
            break
        record: dict[str, Any] | None = {} if rollout_dir is not None else None
        out.append(rollout(env, controller, list(cfg.obs_shape_dict), cfg.n_obs_steps, s, steps, device=policy.device, record=record,
                           success_hold=success_hold))
        if record is not None:
            name = f"seed_{int(s):05d}.npz"
            save_rollout(Path(rollout_dir) / name, {**record, "chunk_offset": np.int64(cfg.n_obs_steps - 1)})
            out[-1]["rollout"] = f"{rollout_rel}{name}"
        if progress is not None:
            progress(out[-1])
    return out


def run_eval(cfg: EvalConfig, cancel: Any = None, run_dir: str | os.PathLike | None = None, progress: bool = True) -> dict[str, Any]:
    """Evaluate every checkpoint of ``cfg`` on the same seeds; write and return the results dict."""
    import torch
    from tqdm.auto import tqdm

    from fgo_studio.checkpoint import load_checkpoint
    from fgo_studio.data.render import dataset_spec
    from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
    from trainers.train.distributed import resolve_device

    device = resolve_device(cfg.device)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    loaded = [load_checkpoint(p, map_location=device) for p in cfg.checkpoints]  # fail early on a bad file
    over = cfg.sampling_overrides()
    if over:
        apply_sampling_overrides(loaded, over)
    uses_pc = [any(is_point_cloud_key(k) for k in ck.config.obs_shape_dict) for ck in loaded]
    obs_mode = cfg.obs if cfg.obs != "auto" else ("pointcloud" if any(uses_pc) else "lowdim")
    run_cfg = run_config_of(cfg.checkpoints[0])
    task = cfg.task or run_cfg.get("task") or "lift"
    if task == "synthetic":
        task = "lift"  # synthetic test data mirrors Lift's observation shapes
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    log = EventLog(Path(run_dir) / "events.jsonl") if run_dir else None
    # the model (e.g. Lift's cube size) is drawn from the dataset's model seed, as in training data
    model_seed = run_cfg.get("model_seed")
    model_seed = MODEL_SEED if model_seed is None else int(model_seed)
    # the clouds as the training data had them (cameras, points, image side, drop_static)
    spec = dataset_spec(task, run_cfg.get("render") if obs_mode == "pointcloud" else None)
    env = make_dataset_env(spec, obs_mode=obs_mode, model_seed=model_seed)
    more = [make_dataset_env(spec, obs_mode=obs_mode, model_seed=model_seed) for _ in range(min(cfg.batch_envs, len(seeds)) - 1)]
    results: dict[str, Any] = {"task": task, "obs_mode": obs_mode, "model_seed": model_seed,
                               **({"drop_static": spec.drop_static} if obs_mode == "pointcloud" else {}), "baseline": cfg.baseline, "seeds": seeds,
                               "sampling_overrides": over, "success_hold": cfg.success_hold,
                               "episodes": cfg.episodes, "device": str(device), "time": time.time(), "checkpoints": []}
    try:
        total = len(loaded) * len(seeds)
        bar = tqdm(total=total, desc="eval", disable=not progress or None, dynamic_ncols=True)
        done = [0]

        for ci, (path, ck) in enumerate(zip(cfg.checkpoints, loaded)):
            rel = f"rollouts/{ci:02d}/"
            rdir = Path(run_dir) / rel if run_dir else None
            def tick(ep: dict[str, Any], path: str = path) -> None:
                done[0] += 1
                bar.update(1)
                if log:
                    log.write("eval", done[0], checkpoint=str(path), progress=done[0] / total, episode=ep)

            with torch.no_grad():  # a context, not set_grad_enabled: must not leak into the caller
                if more:  # several episodes at once, batched policy calls
                    from trainers.evaluate.batched import evaluate_policy_batched

                    eps = evaluate_policy_batched(ck.policy, [env, *more], seeds, cfg.baseline, cfg.max_steps, progress=tick,
                                                  cancel=cancel, rollout_dir=rdir, rollout_rel=rel, success_hold=cfg.success_hold)
                else:
                    eps = evaluate_policy(ck.policy, env, seeds, cfg.baseline, cfg.max_steps, progress=tick, cancel=cancel,
                                          rollout_dir=rdir, rollout_rel=rel, success_hold=cfg.success_hold)
            agg = aggregate(eps)
            entry = {"checkpoint": str(path), "policy": ck.config.policy, "step": ck.extra.get("step"),
                     "uses_ema": ck.uses_ema, "aggregate": agg, "episodes": eps}
            results["checkpoints"].append(entry)
            run_events = Path(path).resolve().parent.parent / "events.jsonl"
            if run_events.exists():
                EventLog(run_events).write("eval", int(ck.extra.get("step") or 0), checkpoint=str(path), baseline=cfg.baseline,
                                           task=task, obs_mode=obs_mode, n_episodes=len(eps), aggregate=agg)
        bar.close()
    finally:
        env.close()
        for e in more:
            e.close()
    write_json_atomic(cfg.out, results)
    return results


def results_rows(results: dict[str, Any], label: str | None = None) -> list[dict[str, str]]:
    """One table row per checkpoint: success rate (%), ATV, JerkRMS, latency (mean ± std)."""
    rows = []
    for c in results["checkpoints"]:
        a = c["aggregate"]
        rows.append({
            "method": label or f"{c['policy']}{'' if results['baseline'] == 'none' else '+' + results['baseline']}",
            "checkpoint": Path(c["checkpoint"]).name,
            "success": format_mean_std(a["success_rate"], 1, scale=100.0),
            "atv": format_mean_std(a["atv"], 4),
            "jerk_rms": format_mean_std(a["jerk_rms"], 2),
            "latency_ms": format_mean_std(a["latency_ms"], 1),
        })
    return rows


def format_table(rows: list[dict[str, str]]) -> str:
    """Markdown table of :func:`results_rows`."""
    head = ["method", "checkpoint", "success (%)", "ATV (units/step)", "JerkRMS (rad/s³)", "latency (ms/call)"]
    keys = ["method", "checkpoint", "success", "atv", "jerk_rms", "latency_ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def print_results_table(results: dict[str, Any]) -> None:
    print(f"task {results['task']}, obs {results['obs_mode']}, {results['episodes']} episodes, seeds "
          f"{results['seeds'][0]}..{results['seeds'][-1]}, baseline {results['baseline']}")
    print(format_table(results_rows(results)))
