"""``fgo-studio bench train``: training throughput of DP3 and FGO in the same run, and eval speed.

Training is timed on synthetic batches (no dataset I/O): both policies get the same batches,
the same optimiser and the same number of steps, alternating in rounds so that load from other
processes hits both alike. Reports samples/s for each, the FGO/DP3 step-time ratio (target
≤ 1.05: FGO's only training overhead is the DCT low-pass of the target and the cut-off
embedding) and, unless ``--eval-episodes 0``, evaluation episodes per minute on Lift.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Literal

import tyro


@dataclass(frozen=True)
class BenchTrainArgs:
    """Measure training samples/s of DP3 and FGO, their step-time ratio, and eval episodes/min."""

    preset: Literal["cpu-small", "paper"] = "cpu-small"
    batch_size: int = 64
    steps: int = 60
    """Timed steps per policy (after warm-up)."""
    warmup: int = 3
    rounds: int = 4
    """Steps are split into this many alternating DP3/FGO rounds."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    eval_episodes: int = 1
    """Lift episodes to time for episodes/min (0 = skip; needs the simulator)."""
    eval_max_steps: int = 100
    threads: int | None = None
    """torch CPU threads (None = torch's default)."""
    json: bool = False
    """Also print one machine-readable JSON line (the last line of stdout)."""


def _synthetic_batch(batch_size: int, horizon: int, n_obs: int, seed: int):
    import torch

    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, horizon)
    action = torch.sin(6.28 * t[None, :, None] * torch.rand(batch_size, 1, 10, generator=g)) + 0.1 * torch.randn(
        batch_size, horizon, 10, generator=g)
    obs = {"agent_pos": torch.randn(batch_size, n_obs, 16, generator=g), "object_state": torch.randn(batch_size, n_obs, 10, generator=g)}
    return {"obs": obs, "action": action}


def main(argv: list[str], prog: str) -> int:
    args = tyro.cli(BenchTrainArgs, args=argv, prog=prog)
    import numpy as np
    import torch

    from fgo_studio.config import make_policy_config
    from fgo_studio.policies import make_policy
    from trainers.distributed import resolve_device

    dev = resolve_device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    shapes = {"agent_pos": (16,), "object_state": (10,)}
    batch = _synthetic_batch(args.batch_size, 16, 2, 0)
    batch = {"obs": {k: v.to(dev) for k, v in batch["obs"].items()}, "action": batch["action"].to(dev)}
    stats = {"action": {"min": -np.ones(10), "max": np.ones(10)},
             **{k: {"min": -3 * np.ones(s[0]), "max": 3 * np.ones(s[0])} for k, s in shapes.items()}}
    setups = {}
    for name in ("dp3", "fgo"):
        torch.manual_seed(0)
        pol = make_policy(make_policy_config(name, shapes, 10, preset=args.preset))
        pol.set_normalizer_stats(stats)
        pol.to(dev).train()
        opt = torch.optim.AdamW(pol.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
        setups[name] = (pol, opt, torch.Generator(device=dev).manual_seed(0))

    def step(name: str) -> None:
        pol, opt, g = setups[name]
        loss = pol.compute_loss(batch, generator=g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    for name in setups:
        for _ in range(args.warmup):
            step(name)
    times = {"dp3": 0.0, "fgo": 0.0}
    per_round = max(1, args.steps // args.rounds)
    n = per_round * args.rounds
    for r in range(args.rounds):
        order = ("dp3", "fgo") if r % 2 == 0 else ("fgo", "dp3")
        for name in order:
            sync()
            t0 = time.perf_counter()
            for _ in range(per_round):
                step(name)
            sync()
            times[name] += time.perf_counter() - t0
    step_ms = {k: 1e3 * v / n for k, v in times.items()}
    sps = {k: args.batch_size * n / v for k, v in times.items()}
    ratio = step_ms["fgo"] / step_ms["dp3"]

    eps_per_min = None
    if args.eval_episodes > 0:
        from fgo_studio.sim import make_env
        from trainers.evaluate import evaluate_policy

        pol = setups["fgo"][0].eval()
        env = make_env("lift", obs_mode="lowdim", seed=0)
        try:
            t0 = time.perf_counter()
            evaluate_policy(pol, env, list(range(args.eval_episodes)), max_steps=args.eval_max_steps)
            eps_per_min = 60.0 * args.eval_episodes / (time.perf_counter() - t0)
        finally:
            env.close()

    print(f"bench train: preset {args.preset}, batch {args.batch_size}, {n} timed steps each, device {dev}, "
          f"torch threads {torch.get_num_threads()}")
    print(f"{'policy':<8} {'step (ms)':>10} {'samples/s':>10}")
    for k in ("dp3", "fgo"):
        print(f"{k:<8} {step_ms[k]:>10.1f} {sps[k]:>10.1f}")
    print(f"FGO/DP3 step-time ratio: {ratio:.3f} (target <= 1.05)")
    if eps_per_min is not None:
        print(f"evaluation (FGO, Lift lowdim, {args.eval_max_steps} steps max): {eps_per_min:.2f} episodes/min")
    if args.json:
        print(json.dumps({
            "bench": "train", "preset": args.preset, "batch_size": args.batch_size, "steps": n, "device": str(dev),
            "dp3_step_ms": step_ms["dp3"], "fgo_step_ms": step_ms["fgo"], "dp3_samples_per_s": sps["dp3"],
            "fgo_samples_per_s": sps["fgo"], "fgo_dp3_step_ratio": ratio, "eval_episodes_per_min": eps_per_min,
            "eval_max_steps": args.eval_max_steps if eps_per_min is not None else None,
        }))
    return 0
