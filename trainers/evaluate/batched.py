"""Batched evaluation: several episodes at once, one policy call per control tick for all of them.

:func:`evaluate_policy_batched` runs ``len(envs)`` episodes side by side (one simulator per
slot, in this process) and, whenever some of them need a new chunk, samples all those chunks in
one batched :meth:`predict_action` call (batch ``B`` = the slots that plan at that tick). A slot
whose episode ends takes the next seed, so the batch stays full until the seeds run out.

Each episode is the one the unbatched path (:func:`trainers.evaluate.runner.rollout`) plays:
the same seed for the reset and for the sampling noise (its initial noise ``x_T`` is the first
draw of a generator seeded with the episode's seed, drawn per episode and stacked), the same
controller (low-pass, temporal ensembling) per episode, the same metrics and stored rollout.
The equality is exact up to floating-point differences of a batched network call, provided the
sampler draws nothing after ``x_T`` (DDIM with η = 0, every built-in method); a sampler that
draws more noise per step gets it from one shared generator instead.

``latency_ms`` of an episode is the mean wall time of the batched calls it waited for (what a
chunk cost that episode), so it is not comparable with an unbatched run's.

``fgo-studio bench eval`` (:func:`main`) measures episodes per core-minute, batched against
unbatched, on the same checkpoint and seeds.
"""

from __future__ import annotations

import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tyro

from fgo_studio.errors import ObservationError
from fgo_studio.metrics import APPROACH_STEPS, CONTROL_DT, atv, jerk_rms


class ReplayPolicy:
    """Stands in for a policy inside one episode's controller: returns the chunk sampled for it in
    the last batched call (so the controllers of ``trainers.evaluate.baselines`` run unchanged)."""

    def __init__(self, policy: Any) -> None:
        from trainers.evaluate.baselines import policy_config

        self.cfg = policy_config(policy)
        self.device = getattr(policy, "device", "cpu")
        self.next: Any = None

    def predict_action(self, obs: Any, generator: Any = None, **kw: Any) -> Any:
        out, self.next = self.next, None
        if out is None:
            raise RuntimeError("ReplayPolicy called without a batched chunk (the batched evaluator plans for it first)")
        return out


@dataclass
class _Slot:
    """One episode in flight."""

    env: Any
    controller: Any
    replay: ReplayPolicy
    seed: int = -1
    hist: deque = field(default_factory=deque)
    gen: Any = None
    queue: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    joints: list = field(default_factory=list)
    latencies: list = field(default_factory=list)
    t: int = 0
    success: bool = False
    hold: Any = None
    record: dict | None = None
    states: list = field(default_factory=list)
    eef: list = field(default_factory=list)
    chunks: list = field(default_factory=list)
    chunk_steps: list = field(default_factory=list)


def evaluate_policy_batched(policy: Any, envs: list[Any], seeds: list[int], baseline: str = "none", max_steps: int | None = None,
                            progress: Any = None, cancel: Any = None, rollout_dir: str | os.PathLike | None = None,
                            rollout_rel: str = "", success_hold: int = 1) -> list[dict[str, Any]]:
    """:func:`trainers.evaluate.runner.evaluate_policy` over ``len(envs)`` episodes at once.

    Returns the per-episode metrics in the order of ``seeds`` (each as ``rollout`` returns them).
    """
    from trainers.evaluate.baselines import ChunkPrediction, make_controller, policy_config
    from fgo_studio.sim.rollout import SuccessHold
    from trainers.evaluate.runner import save_rollout

    cfg = policy_config(policy)
    keys, to = list(cfg.obs_shape_dict), int(cfg.n_obs_steps)
    steps = int(max_steps or envs[0].spec.episode_length)
    device = getattr(policy, "device", "cpu")
    slots = []
    for env in envs:
        replay = ReplayPolicy(policy)
        slots.append(_Slot(env, make_controller(replay, baseline), replay))
    todo = deque(int(s) for s in seeds)
    results: dict[int, dict[str, Any]] = {}
    order: list[int] = []

    def start(s: _Slot) -> bool:
        if not todo or (cancel is not None and cancel.cancelled):
            s.seed = -1
            return False
        s.seed = todo.popleft()
        order.append(s.seed)
        obs = s.env.reset(seed=s.seed)
        missing = [k for k in keys if k not in obs]
        if missing:
            raise ObservationError(f"the policy needs observation keys {missing}; the env gives {sorted(obs)}")
        s.hist = deque([obs] * to, maxlen=to)
        s.controller.reset()
        s.gen = torch.Generator(device=device).manual_seed(s.seed)
        s.queue, s.actions, s.latencies, s.t, s.success = [], [], [], 0, False
        s.hold = SuccessHold(success_hold)
        s.joints = [s.env.joint_positions()]
        s.record = {} if rollout_dir is not None else None
        if s.record is not None:
            s.states, s.eef, s.chunks, s.chunk_steps = [s.env.get_state()], [s.env.eef_pose()[0]], [], []
        return True

    def finish(s: _Slot) -> None:
        ep = {"seed": s.seed, "success": bool(s.success), "length": int(s.t),
              "atv": atv(np.stack(s.actions), window=APPROACH_STEPS),
              "jerk_rms": jerk_rms(np.stack(s.joints), dt=CONTROL_DT, window=APPROACH_STEPS),
              "latency_ms": float(np.mean(s.latencies)), "n_plans": len(s.latencies)}
        if s.record is not None:
            name = f"seed_{s.seed:05d}.npz"
            save_rollout(Path(rollout_dir) / name, {
                "states": np.stack(s.states).astype(np.float64), "actions": np.stack(s.actions).astype(np.float32),
                "eef_pos": np.stack(s.eef).astype(np.float32), "chunks": np.stack(s.chunks),
                "chunk_steps": np.asarray(s.chunk_steps, np.int64), "joint_pos": np.stack(s.joints).astype(np.float64),
                "chunk_offset": np.int64(to - 1)})
            ep["rollout"] = f"{rollout_rel}{name}"
        results[s.seed] = ep
        if progress is not None:
            progress(ep)

    active = [s for s in slots if start(s)]
    while active:
        plan = [s for s in active if not s.queue]
        if plan:
            obs = {k: torch.from_numpy(np.stack([np.stack([h[k] for h in s.hist]) for s in plan]).astype(np.float32)).to(device)
                   for k in keys}
            x_t = torch.cat([torch.randn((1, cfg.horizon, cfg.action_dim), generator=s.gen, device=device) for s in plan])
            t0 = time.perf_counter()
            out = policy.predict_action(obs, initial_noise=x_t)
            ms = (time.perf_counter() - t0) * 1e3
            for i, s in enumerate(plan):
                s.replay.next = ChunkPrediction(action=out.action[i:i + 1], action_pred=out.action_pred[i:i + 1])
                one = {k: v[i:i + 1] for k, v in obs.items()}
                s.queue = list(s.controller.plan(one, generator=s.gen))
                s.latencies.append(ms)
                if s.record is not None:
                    chunk = getattr(s.controller, "last_chunk", None)
                    s.chunks.append(np.asarray(chunk if chunk is not None else s.queue, dtype=np.float32))
                    s.chunk_steps.append(s.t)
        still = []
        for s in active:
            a = s.queue.pop(0)
            obs, info = s.env.step(a)
            s.t += 1
            s.hist.append(obs)
            s.actions.append(np.asarray(a, dtype=np.float64))
            s.joints.append(s.env.joint_positions())
            if s.record is not None:
                s.states.append(s.env.get_state())
                s.eef.append(s.env.eef_pose()[0])
            s.success = s.hold.update(bool(info["success"]))
            if s.success or s.t >= steps:
                finish(s)
                if not start(s):
                    continue
            still.append(s)
        active = still
    return [results[s] for s in seeds if s in results]


# ----------------------------------------------------------------------------------------------
# fgo-studio bench eval


@dataclass(frozen=True)
class BenchEvalArgs:
    """Episodes per core-minute of the evaluation, batched against unbatched, on one checkpoint and the same seeds."""

    checkpoint: tyro.conf.Positional[str]
    """Checkpoint (.pt) to evaluate."""
    episodes: int = 8
    batches: tuple[int, ...] = (2, 4, 8)
    """Environments per process of the batched runs (each against the unbatched run)."""
    max_steps: int | None = None
    task: str | None = None
    baseline: str = "none"
    threads: int = 1
    out: str | None = None
    """Also write the measurements as JSON here."""


def _timed(fn: Any) -> tuple[Any, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    r = fn()
    return r, time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str], prog: str) -> int:
    from fgo_studio.checkpoint import load_checkpoint
    from fgo_studio.config import is_point_cloud_key
    from fgo_studio.data.render import dataset_spec
    from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
    from trainers.evaluate.runner import evaluate_policy, run_config_of
    from trainers.run_folder import write_json_atomic

    args = tyro.cli(BenchEvalArgs, args=argv, prog=prog, description=BenchEvalArgs.__doc__)
    torch.set_num_threads(args.threads)
    ck = load_checkpoint(args.checkpoint)
    run_cfg = run_config_of(args.checkpoint)
    pc = any(is_point_cloud_key(k) for k in ck.config.obs_shape_dict)
    task = args.task or run_cfg.get("task") or "lift"
    spec = dataset_spec(task, run_cfg.get("render") if pc else None)
    ms = run_cfg.get("model_seed")

    def env() -> Any:
        return make_dataset_env(spec, obs_mode="pointcloud" if pc else "lowdim", model_seed=MODEL_SEED if ms is None else int(ms))

    seeds = list(range(args.episodes))
    rows = []
    with torch.no_grad():
        e1 = env()
        ref, wall, cpu = _timed(lambda: evaluate_policy(ck.policy, e1, seeds, args.baseline, args.max_steps))
        e1.close()
        base = args.episodes / (cpu / 60.0)
        rows.append({"envs": 1, "wall_s": wall, "cpu_s": cpu, "episodes_per_core_min": base, "ratio": 1.0, "same": True})
        for b in args.batches:
            envs = [env() for _ in range(b)]
            got, wall, cpu = _timed(lambda: evaluate_policy_batched(ck.policy, envs, seeds, args.baseline, args.max_steps))
            for e in envs:
                e.close()
            same = all(g["success"] == r["success"] and g["length"] == r["length"] and np.isclose(g["jerk_rms"], r["jerk_rms"], rtol=1e-4)
                       for g, r in zip(got, ref))
            rate = args.episodes / (cpu / 60.0)
            rows.append({"envs": b, "wall_s": wall, "cpu_s": cpu, "episodes_per_core_min": rate, "ratio": rate / base, "same": same})
    print(f"{task}, {'point clouds' if pc else 'low-dim'}, {ck.config.policy}, {args.episodes} episodes, "
          f"{args.threads} torch thread(s), baseline {args.baseline}")
    print("| environments per process | wall (s) | CPU (s) | episodes per core-minute | batched / unbatched | same episodes |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['envs']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['episodes_per_core_min']:.2f} | {r['ratio']:.2f}× | {r['same']} |")
    if args.out:
        write_json_atomic(args.out, {"task": task, "pointcloud": pc, "policy": ck.config.policy, "episodes": args.episodes, "rows": rows})
    return 0 if all(r["same"] for r in rows) else 1
