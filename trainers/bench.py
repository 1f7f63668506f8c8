"""``fgo-studio bench train``: training throughput of every registered method in the same run, and eval speed.

Training is timed on synthetic batches (no dataset I/O): all policies (``--methods``, default
every registered method; the baseline ``registry.DEFAULT_BASELINE`` is always timed) get the
same batches, the same optimiser and the same number of steps, alternating in rounds so that
load from other processes hits them alike. Reports samples/s for each, each method's step-time
ratio against the baseline with the range of its per-round ratios (target ≤ 1.05 for a method
with a cut-off, ``uses_cutoff``: FGO's only training overhead is the DCT low-pass of the target
and the cut-off embedding) and, unless ``--eval-episodes 0``, evaluation episodes per minute on
Lift of ``registry.DEFAULT_METHOD`` (or the last method listed when it is not). ``--methods all``
is the default (every registered method, so a method appears as soon as it is registered);
``--preset all`` times cpu-small, then paper. The step-time ratios are printed beside the paper's
Table 4 training times (GPU-hours of a whole run, :mod:`fgo_studio.bench.paper`): with the same
number of steps for every method, a run's time ratio is its step-time ratio plus data loading and
evaluation, so the two are comparable but not the same quantity.

``--obs pointcloud`` times DP3's published observation (two 512-point clouds, 16-D
proprioception, two observation steps), where the PointNet encoder dominates the step.
A step is what ``trainers.train.loop`` runs: loss, backward, AdamW (fused) and the EMA update
(multi-tensor). ``--reference`` adds DP3 and FGO rows that run the step as published in the same
rounds: the PointNet's published forward (``fgo_studio.networks.dp3_encoder.reference_forward``),
torch's default (per-parameter) AdamW and diffusers' per-parameter EMA loop, with the same weights
and the same values; the before/after (rows ``<method>-ref``). Freed large buffers are kept by ``malloc`` for every row
unless ``--no-keep-memory`` (that setting is per process).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Literal

import tyro

from fgo_studio.bench import paper
from fgo_studio.bench.sampling import ALL, PRESETS, bench_methods, registered_methods
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, get_method, method_label, method_names


@dataclass(frozen=True)
class BenchTrainArgs:
    """Measure training samples/s of every registered method, their step-time ratio against the baseline, and eval episodes/min."""

    preset: Literal["cpu-small", "paper", "all"] = "cpu-small"
    """Network sizes; ``all`` times cpu-small, then paper, in one process (the JSON line holds both under ``by_preset``)."""
    obs: Literal["lowdim", "pointcloud"] = "lowdim"
    """lowdim: agent_pos (16) + object_state (10); pointcloud: agent_pos + two 512-point clouds."""
    methods: tuple[registered_methods(), ...] = field(default_factory=method_names)
    """Methods to time (default, or ``all``: every registered method); the baseline is always timed."""
    points: int = 512
    """Points per cloud with --obs pointcloud."""
    reference: bool = False
    """Also time each method with the published PointNet forward, default AdamW and per-parameter EMA (before/after)."""
    keep_memory: bool = True
    """Let malloc keep freed large buffers (fgo_studio.cpu.keep_freed_memory), as training does."""
    batch_size: int = 64
    steps: int = 60
    """Timed steps per policy (after warm-up)."""
    warmup: int = 3
    rounds: int = 4
    """Steps are split into this many rounds, the methods alternating (order reversed every other round)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    eval_episodes: int = 1
    """Lift episodes of registry.DEFAULT_METHOD to time for episodes/min (0 = skip; needs the simulator)."""
    eval_max_steps: int = 100
    threads: int | None = None
    """torch CPU threads (None = torch's default)."""
    json: bool = False
    """Also print one machine-readable JSON line (the last line of stdout)."""


CLOUD_KEYS = ("point_cloud_frontview", "point_cloud_robot0_eye_in_hand")


def obs_shapes_for(obs: str, points: int = 512) -> dict[str, tuple[int, ...]]:
    """Observation shapes of the benchmark: Lift's low-dim keys, or proprioception plus two clouds."""
    if obs == "pointcloud":
        return {"agent_pos": (16,), **{k: (points, 3) for k in CLOUD_KEYS}}
    return {"agent_pos": (16,), "object_state": (10,)}


def _synthetic_batch(batch_size: int, horizon: int, n_obs: int, seed: int, shapes: dict[str, tuple[int, ...]] | None = None):
    import torch

    shapes = shapes or obs_shapes_for("lowdim")
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, horizon)
    action = torch.sin(6.28 * t[None, :, None] * torch.rand(batch_size, 1, 10, generator=g)) + 0.1 * torch.randn(
        batch_size, horizon, 10, generator=g)
    obs = {k: torch.randn(batch_size, n_obs, *s, generator=g) for k, s in shapes.items()}
    return {"obs": obs, "action": action}


def main(argv: list[str], prog: str) -> int:
    import dataclasses

    args = tyro.cli(BenchTrainArgs, args=argv, prog=prog)
    if args.preset != ALL:
        rec = run(args)
    else:
        by = {}
        for i, p in enumerate(PRESETS):
            if i:
                print()
            by[p] = run(dataclasses.replace(args, preset=p))
        first = by[PRESETS[0]]
        rec = {"bench": "train", "presets": list(PRESETS), "methods": first["methods"], "baseline": first["baseline"],
               "device": first["device"], "by_preset": by,
               "ratio_vs_baseline": {p: r["ratio_vs_baseline"] for p, r in by.items()},
               "paper_table4": first["paper_table4"]}
    if args.json:
        print(json.dumps(rec))
    return 0


def run(args: BenchTrainArgs) -> dict:
    """Time one preset (``args.preset``), print its table and return the JSON record."""
    import numpy as np
    import torch

    from fgo_studio.config import make_policy_config
    from fgo_studio.policies import make_policy
    from trainers.train.distributed import resolve_device

    from fgo_studio.cpu import keep_freed_memory
    from fgo_studio.ema import PolicyEMA
    from fgo_studio.networks import dp3_encoder
    from trainers.train.loop import make_ema, make_optimizer

    dev = resolve_device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    kept = keep_freed_memory() if args.keep_memory else False
    shapes = obs_shapes_for(args.obs, args.points)
    batch = _synthetic_batch(args.batch_size, 16, 2, 0, shapes)
    batch = {"obs": {k: v.to(dev) for k, v in batch["obs"].items()}, "action": batch["action"].to(dev)}
    stats = {"action": {"min": -np.ones(10), "max": np.ones(10)},
             **{k: {"min": -3 * np.ones(s[-1]), "max": 3 * np.ones(s[-1])} for k, s in shapes.items()}}
    methods = bench_methods(args.methods)
    base = DEFAULT_BASELINE
    names = list(methods) + ([f"{m}-ref" for m in methods] if args.reference else [])
    setups = {}
    for name in names:
        torch.manual_seed(0)
        pol = make_policy(make_policy_config(name.removesuffix("-ref"), shapes, 10, preset=args.preset))
        pol.set_normalizer_stats(stats)
        pol.to(dev).train()
        if name.endswith("-ref"):  # the step as published: torch's default AdamW, per-parameter EMA loop
            opt = torch.optim.AdamW(pol.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
            ema = PolicyEMA(pol, pol.cfg.ema, foreach=False)
        else:  # the step as trainers.train.loop runs it
            opt = make_optimizer(pol.parameters(), 1e-4, (0.95, 0.999), 1e-6)
            ema = make_ema(pol, pol.cfg.ema)
        setups[name] = (pol, opt, ema, torch.Generator(device=dev).manual_seed(0))
    fast_forward = dp3_encoder.PointNetXYZ.forward

    def step(name: str) -> None:
        pol, opt, ema, g = setups[name]
        dp3_encoder.PointNetXYZ.forward = dp3_encoder.reference_forward if name.endswith("-ref") else fast_forward
        try:
            loss = pol.compute_loss(batch, generator=g)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            ema.step(pol)
        finally:
            dp3_encoder.PointNetXYZ.forward = fast_forward

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    for name in setups:
        for _ in range(args.warmup):
            step(name)
    times = {k: 0.0 for k in names}
    round_times: dict[str, list[float]] = {k: [] for k in names}
    per_round = max(1, args.steps // args.rounds)
    n = per_round * args.rounds
    for r in range(args.rounds):
        order = names if r % 2 == 0 else names[::-1]
        for name in order:
            sync()
            t0 = time.perf_counter()
            for _ in range(per_round):
                step(name)
            sync()
            dt = time.perf_counter() - t0
            times[name] += dt
            round_times[name].append(dt)
    step_ms = {k: 1e3 * v / n for k, v in times.items()}
    sps = {k: args.batch_size * n / v for k, v in times.items()}
    ratio_vs_baseline = {m: step_ms[m] / step_ms[base] for m in methods}
    round_range = {m: [min(a / b for a, b in zip(round_times[m], round_times[base])),
                       max(a / b for a, b in zip(round_times[m], round_times[base]))] for m in methods if m != base}
    speedup = {k: step_ms[f"{k}-ref"] / step_ms[k] for k in methods if f"{k}-ref" in step_ms}
    eval_method = DEFAULT_METHOD if DEFAULT_METHOD in methods else methods[-1]

    eps_per_min = None
    if args.eval_episodes > 0:
        from fgo_studio.sim import make_env
        from trainers.evaluate.runner import evaluate_policy

        pol = setups[eval_method][0].eval()
        env = make_env("lift", obs_mode=args.obs, seed=0)
        try:
            t0 = time.perf_counter()
            evaluate_policy(pol, env, list(range(args.eval_episodes)), max_steps=args.eval_max_steps)
            eps_per_min = 60.0 * args.eval_episodes / (time.perf_counter() - t0)
        finally:
            env.close()

    obs_desc = (f"two {args.points}-point clouds + agent_pos" if args.obs == "pointcloud" else "lowdim") + ", 2 obs steps"
    print(f"bench train: preset {args.preset}, obs {obs_desc}, batch {args.batch_size}, {n} timed steps each, "
          f"device {dev}, torch threads {torch.get_num_threads()}, malloc keeps freed buffers: {kept}")
    width = max(8, *(len(k) for k in names))
    print(f"{'policy':<{width}} {'step (ms)':>10} {'samples/s':>10}")
    for k in names:
        print(f"{k:<{width}} {step_ms[k]:>10.1f} {sps[k]:>10.1f}")
    bl = method_label(base)
    for m in methods:
        if m != base:
            lo, hi = round_range[m]
            target = " (target <= 1.05)" if get_method(m).uses_cutoff else ""
            print(f"{method_label(m)}/{bl} step-time ratio: {ratio_vs_baseline[m]:.3f}{target}; "
                  f"per round {lo:.3f}–{hi:.3f} over {args.rounds} rounds of {per_round} steps")
    for k, v in speedup.items():
        print(f"{method_label(k)} speed-up over the published step ({k}-ref): {v:.2f}x")
    if eps_per_min is not None:
        print(f"evaluation ({method_label(eval_method)}, Lift {args.obs}, {args.eval_max_steps} steps max): "
              f"{eps_per_min:.2f} episodes/min")
    print(paper.beside_table(ratio_vs_baseline, "train_gpu_h", "training step (paper: training time)"))
    rec = {
        "bench": "train", "preset": args.preset, "obs": args.obs, "batch_size": args.batch_size, "steps": n, "device": str(dev),
        "threads": torch.get_num_threads(), "keep_memory": kept, "methods": list(methods), "baseline": base,
        "rounds": args.rounds, "step_ms": step_ms, "samples_per_s": sps,
        "ratio_vs_baseline": ratio_vs_baseline, "ratio_round_range": round_range,
        "speedup_over_reference": speedup,
    }
    # The flat keys of earlier versions (dp3_step_ms, fgo_samples_per_s, fgo_dp3_step_ratio, ...).
    for m in methods:
        rec[f"{m}_step_ms"] = step_ms[m]
    for m in methods:
        rec[f"{m}_samples_per_s"] = sps[m]
    for m in methods:
        if m != base:
            rec[f"{m}_{base}_step_ratio"] = step_ms[m] / step_ms[base]
    rec.update({"eval_method": eval_method if eps_per_min is not None else None, "eval_episodes_per_min": eps_per_min,
                "eval_max_steps": args.eval_max_steps if eps_per_min is not None else None,
                "paper_table4": {"source": paper.SOURCE, "train_gpu_h": paper.paper_entries(methods, "train_gpu_h")}})
    return rec
