"""``fgo-studio bench sampling``: per-chunk sampling latency of DP3 and FGO, and one training step.

All policies share the same network sizes and observation layout, and the variants are timed
round-robin (one call of each in turn), so slow drifts of a shared machine hit them equally.
Figures are medians over ``--calls`` calls after ``--warmup`` calls, at batch 1.

Variants:
    dp3             one network evaluation per step (10 for 10 steps)
    fgo_batched     base+fine as one batch-2B pass, skipping the unneeded branch (10 passes)
    fgo_sequential  base and fine as two batch-B passes, skipping the unneeded branch (18 evals)
    fgo_naive       both branches at every step, two passes (20 evals), as a plain loop would
    dp3_ref,        with ``--reference`` only: DP3 and fgo_batched with PyTorch's own convolution
    fgo_batched_ref kernels (``DiffusionPolicy.FOLDED_CONV`` off), as sampling ran before
                    changes 5 and 6 of docs/cpu.md

``fgo_over_dp3_sampling`` uses the branch mode FGO picks by default on the device ('auto':
batched on CUDA; on a CPU, whichever of the two its trials measured faster, with a margin for
batched), and the output names that mode and the trial timings (``fgo_auto``).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class BenchSamplingConfig:
    """Sampling latency benchmark of DP3 vs FGO."""

    preset: Literal["paper", "cpu-small"] = "cpu-small"
    """Network sizes of both policies."""
    device: Literal["cpu", "cuda"] = "cpu"
    obs: Literal["pointcloud", "lowdim"] = "pointcloud"
    """pointcloud: two 512-point clouds + 16-D proprioception (Lift); lowdim: 16-D + 10-D state."""
    calls: int = 20
    """Timed calls per variant (after warm-up)."""
    warmup: int = 2
    train_batch: int = 16
    """Batch size of the timed training step."""
    train_steps: int = 10
    """Timed training steps per policy (after one warm-up step)."""
    threads: int = 0
    """torch CPU threads (0 = leave torch's default)."""
    reference: bool = False
    """Also time ``fgo_batched_ref``: the batched pass with one GEMM per sample in every
    convolution (PyTorch's native kernel) instead of one GEMM over the batch."""
    json: bool = False
    """Print one JSON line with all figures as the last line of stdout."""


def _obs_shapes(kind: str) -> dict[str, tuple[int, ...]]:
    if kind == "pointcloud":
        return {"agent_pos": (16,), "point_cloud_frontview": (512, 3), "point_cloud_robot0_eye_in_hand": (512, 3)}
    return {"agent_pos": (16,), "object_state": (10,)}


def run(cfg: BenchSamplingConfig) -> dict:
    import numpy as np
    import torch

    from fgo_studio.config import FrequencyGuidance, make_policy_config
    from fgo_studio.errors import ConfigError
    from fgo_studio.frequency import low_pass
    from fgo_studio.networks.conditional_unet1d import batch_folded_conv
    from fgo_studio.policies import make_policy
    from fgo_studio.schedules import guidance_schedule

    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch.cuda.is_available() is False on this machine")
    if cfg.calls < 1 or cfg.warmup < 0:
        raise ConfigError(f"--calls must be >= 1 and --warmup >= 0, got {cfg.calls=} {cfg.warmup=}")
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    dev = torch.device(cfg.device)
    shapes = _obs_shapes(cfg.obs)
    stats = {"action": {"min": -np.ones(10), "max": np.ones(10)}}
    stats.update({k: {"min": -np.ones(s[-1]), "max": np.ones(s[-1])} for k, s in shapes.items()})

    def build(name: str, mode: str = "auto"):
        pc = make_policy_config(name, shapes, 10, preset=cfg.preset, guidance=FrequencyGuidance(branch_mode=mode))
        torch.manual_seed(0)
        p = make_policy(pc).to(dev)
        p.set_normalizer_stats(stats)
        return p.eval()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    dp3 = build("dp3")
    fgo_b = build("fgo", "batched")
    fgo_s = build("fgo", "sequential")
    fgo_s.load_state_dict(fgo_b.state_dict())
    fgo_r = dp3_r = None
    if cfg.reference:
        fgo_r = build("fgo", "batched")
        fgo_r.load_state_dict(fgo_b.state_dict())
        fgo_r.FOLDED_CONV = False
        dp3_r = build("dp3")
        dp3_r.FOLDED_CONV = False
    g = torch.Generator(device=dev).manual_seed(0)
    obs = {k: torch.rand((1, 2, *s), generator=g, device=dev) * 2 - 1 for k, s in shapes.items()}

    @torch.no_grad()
    def fgo_naive() -> torch.Tensor:
        """Algorithm 2 as a plain two-pass loop (both branches at every step), on the same
        convolution kernels as ``predict_action``."""
        p = fgo_s
        sched = p._sample_scheduler
        sched.set_timesteps(p.cfg.scheduler.num_inference_steps, device=dev)
        cond = p.encode_obs(obs)
        x = torch.randn((1, 16, 10), generator=g, device=dev)
        with batch_folded_conv(p._folds(1)):
            for t, f_t, w in guidance_schedule([int(t) for t in sched.timesteps], p.cfg.guidance, 16):
                tt = torch.tensor([t], device=dev)
                e_b = p.unet(low_pass(x, 3), tt, cond, torch.tensor([3], device=dev))
                e_f = p.unet(low_pass(x, f_t), tt, cond, torch.tensor([f_t], device=dev))
                x = sched.step((1 - w) * e_b + w * e_f, t, x).prev_sample
        return x

    variants = {
        "dp3": lambda: dp3.predict_action(obs, generator=g),
        "fgo_batched": lambda: fgo_b.predict_action(obs, generator=g),
        "fgo_sequential": lambda: fgo_s.predict_action(obs, generator=g),
        "fgo_naive": fgo_naive,
    }
    if fgo_r is not None:
        variants["dp3_ref"] = lambda: dp3_r.predict_action(obs, generator=g)
        variants["fgo_batched_ref"] = lambda: fgo_r.predict_action(obs, generator=g)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(cfg.warmup + cfg.calls):
        for name, fn in variants.items():
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            if i >= cfg.warmup:
                times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}

    # Frequency operators alone, as one FGO call uses them (two low-pass calls per step).
    x = torch.randn((1, 16, 10), device=dev)
    plan = guidance_schedule(list(range(90, -1, -10)), fgo_b.cfg.guidance, 16)
    op_times = []
    for _ in range(cfg.calls):
        sync()
        t0 = time.perf_counter()
        for _, f_t, _ in plan:
            low_pass(x, 3)
            low_pass(x, f_t)
        sync()
        op_times.append(time.perf_counter() - t0)
    auto = build("fgo")
    auto.predict_action(obs, generator=g)  # lets 'auto' measure and choose on this device
    default_mode = "fgo_" + auto.branch_mode(1)
    auto_report = auto.auto_report(1)  # None on CUDA (always batched)
    ops_ms = statistics.median(op_times) * 1e3

    # One training step (loss + backward + AdamW step, as trainers.train makes it) of each policy.
    train_ms: dict[str, float] = {}
    tb = cfg.train_batch
    batch = {"obs": {k: torch.rand((tb, 2, *s), device=dev) * 2 - 1 for k, s in shapes.items()},
             "action": torch.rand((tb, 16, 10), device=dev) * 2 - 1}
    models = {"dp3": build("dp3").train(), "fgo": build("fgo").train()}
    opts = {k: torch.optim.AdamW(m.parameters(), lr=1e-4, fused=True) for k, m in models.items()}
    step_times: dict[str, list[float]] = {k: [] for k in models}
    for i in range(cfg.train_steps + 1):
        for k, m in models.items():
            sync()
            t0 = time.perf_counter()
            loss = m.compute_loss(batch, generator=g)
            opts[k].zero_grad(set_to_none=True)
            loss.backward()
            opts[k].step()
            sync()
            if i > 0:
                step_times[k].append(time.perf_counter() - t0)
    train_ms = {k: statistics.median(v) * 1e3 for k, v in step_times.items()}

    return {
        "benchmark": "sampling",
        "preset": cfg.preset,
        "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
        "obs": cfg.obs,
        "threads": torch.get_num_threads(),
        "calls": cfg.calls,
        "unet_params_m": round(dp3.n_parameters("unet") / 1e6, 2),
        "fgo_unet_params_m": round(fgo_b.n_parameters("unet") / 1e6, 2),
        "latency_ms": {k: round(v, 3) for k, v in med.items()},
        "fgo_default_mode": default_mode,
        "fgo_auto": auto_report,
        "fgo_over_dp3_sampling": round(med[default_mode] / med["dp3"], 4),
        "fgo_batched_over_dp3": round(med["fgo_batched"] / med["dp3"], 4),
        "fgo_sequential_over_dp3": round(med["fgo_sequential"] / med["dp3"], 4),
        "fgo_naive_over_dp3": round(med["fgo_naive"] / med["dp3"], 4),
        **({"fgo_batched_ref_over_dp3": round(med["fgo_batched_ref"] / med["dp3"], 4),
            "ref_fgo_over_dp3": round(med["fgo_batched_ref"] / med["dp3_ref"], 4),
            "folded_conv_speedup": round(med["fgo_batched_ref"] / med["fgo_batched"], 4),
            "folded_conv_speedup_dp3": round(med["dp3_ref"] / med["dp3"], 4)} if fgo_r is not None else {}),
        "frequency_ops_ms": round(ops_ms, 4),
        "frequency_ops_share": round(ops_ms / med[default_mode], 5),
        "train_step_ms": {k: round(v, 3) for k, v in train_ms.items()},
        "train_batch": tb,
        "fgo_over_dp3_train_step": round(train_ms["fgo"] / train_ms["dp3"], 4),
    }


def format_table(r: dict) -> str:
    lines = [
        f"bench sampling — preset {r['preset']}, device {r['device']}, obs {r['obs']}, "
        f"{r['threads']} threads, U-Net {r['unet_params_m']} M params, median of {r['calls']} calls at batch 1",
        f"{'variant':<17}{'ms/chunk':>11}{'× DP3':>9}",
    ]
    for k, v in r["latency_ms"].items():
        mark = "  ← FGO default" if k == r["fgo_default_mode"] else ""
        lines.append(f"{k:<17}{v:>11.2f}{v / r['latency_ms']['dp3']:>9.3f}{mark}")
    a = r.get("fgo_auto")
    if a:
        lines.append(f"branch mode 'auto' chose {a['mode']} (median of its trials: batched {a['batched_ms']:.2f} ms, "
                     f"sequential {a['sequential_ms']:.2f} ms per two-branch step; {a['measurements']} measurement(s))")
    else:
        lines.append(f"branch mode 'auto' chose {r['fgo_default_mode'].removeprefix('fgo_')}")
    lines.append(f"frequency operators: {r['frequency_ops_ms']:.3f} ms per FGO call = {100 * r['frequency_ops_share']:.2f}% of it")
    ts = r["train_step_ms"]
    lines.append(f"training step (batch {r['train_batch']}): DP3 {ts['dp3']:.2f} ms, FGO {ts['fgo']:.2f} ms, "
                 f"FGO/DP3 = {r['fgo_over_dp3_train_step']:.3f}")
    return "\n".join(lines)


def main(argv: list[str], prog: str = "fgo-studio bench sampling") -> int:
    import tyro

    cfg = tyro.cli(BenchSamplingConfig, args=argv, prog=prog)
    result = run(cfg)
    print(format_table(result), file=sys.stderr if cfg.json else sys.stdout, flush=True)
    if cfg.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
