"""``fgo-studio bench sampling``: per-chunk sampling latency of every registered method, and one training step.

All policies share the same network sizes and observation layout, and the variants are timed
round-robin (one call of each in turn, the order reversed every other round), so slow drifts of
a shared machine hit them equally. Figures are medians over ``--calls`` calls after ``--warmup``
calls, at batch 1. ``--methods`` picks the methods (default, or ``--methods all``: every
registered one, ``fgo_studio.registry``, so a method appears here as soon as it is registered);
the baseline (``registry.DEFAULT_BASELINE``) is always timed, and every ratio is a method against
the baseline measured in the same run. ``--preset all`` runs cpu-small, then paper, in one process
(one table each; the JSON line holds both under ``by_preset``). Each table ends with the ratios
beside the paper's Table 4 (:mod:`fgo_studio.bench.paper`; "—" for a method it has no row for).

Variants, per method (chosen by the method's capabilities, not its name):
    <m>             a method without a ``branch_mode`` setting, as it samples: one network
                    evaluation per step (DP3), or its own way of running two branches (CFG: one
                    doubled batch per step)
    <m>_batched     ``has_branches`` with a ``branch_mode`` setting (FGO): base+fine as one
                    batch-2B pass, skipping the unneeded branch
    <m>_sequential  the same: base and fine as two batch-B passes, skipping the unneeded branch
    <m>_naive       ``has_branches`` and ``uses_cutoff``: both branches at every step, two passes
                    (20 evals for 10 steps), as a plain loop would
    <m>_ref,        with ``--reference`` only: the method's variant (``<m>_batched`` for one with
    <m>_batched_ref branches) with PyTorch's own convolution kernels (``DiffusionPolicy.FOLDED_CONV``
                    off), as sampling ran before changes 5 and 6 of docs/cpu.md

A method with branch modes is compared with the baseline in the branch mode it picks by default on
the device ('auto': batched on CUDA; on a CPU, whichever of the two its trials measured faster,
with a margin for batched); the output names that mode (``<m>_default_mode``) and the trial
timings (``<m>_auto``).

The training step (loss + backward + AdamW) is timed ``--train-steps`` times per method after
``--train-warmup`` steps, the methods interleaved (one step of each in turn, the order reversed
every other repetition). Its ratio is the median over the repetitions of each repetition's step
time against the baseline's step of the same repetition, printed with the repetitions, the
p25–p75 of those per-repetition ratios and a distribution-free 95 % interval of their median;
the same ratio in the process's CPU time (not inflated by other processes taking the cores)
follows.

JSON: the generic entries are keyed by method (``ratio_vs_baseline``, ``sampling_ms``,
``train_step_ms``, ``train_step_ratio_vs_baseline``, ...); the flat keys older consumers read
(``fgo_over_dp3_sampling``, ``fgo_batched_over_dp3``, ``fgo_over_dp3_train_step``,
``fgo_default_mode``, ``fgo_auto``, ``folded_conv_speedup``, ...) are derived from them.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Literal

from fgo_studio.bench import paper
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, get_method, method_label, method_names


ALL = "all"
"""``--methods all``: every registered method (the default); ``--preset all``: both presets."""
PRESETS = ("cpu-small", "paper")
"""The network presets ``--preset all`` runs, in order."""


def registered_methods() -> Any:
    """``Literal["all", <every registered method>]`` for tyro, evaluated at each parse (the
    annotation is a string), so a method registered before a command runs is one of ``--methods``'
    choices."""
    return Literal[(ALL, *method_names())]


def bench_methods(methods: tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    """The methods a bench times, in order: the baseline first (added if missing: every ratio is
    against it), then ``methods`` (default: every registered method) without repeats. Raises
    ``ConfigError`` for an unregistered name; ``"all"`` among ``methods`` stands for every registered method."""
    names = list(method_names() if methods is None or ALL in methods else methods)
    for n in names:
        get_method(n)
    get_method(DEFAULT_BASELINE)
    return tuple(dict.fromkeys([DEFAULT_BASELINE, *names]))


def has_branch_modes(method: str) -> bool:
    """``method`` has branches and a ``branch_mode`` setting (batched / sequential / auto, FGO's),
    so both modes are timed; a method with branches but no such setting (CFG: always one doubled
    batch) is timed as it samples."""
    import dataclasses

    from fgo_studio.methods import settings_class

    return get_method(method).has_branches and "branch_mode" in {f.name for f in dataclasses.fields(settings_class(method))}


def variant_names(method: str) -> tuple[str, ...]:
    """The latency variants timed for ``method`` (by capability; see the module docstring)."""
    info = get_method(method)
    naive = (f"{method}_naive",) if info.has_branches and info.uses_cutoff else ()
    if not has_branch_modes(method):
        return (method, *naive)
    return (f"{method}_batched", f"{method}_sequential", *naive)


def reference_variant(method: str) -> str:
    """The ``--reference`` variant of ``method``: its batched (or only) variant on PyTorch's kernels."""
    return f"{method}_batched_ref" if has_branch_modes(method) else f"{method}_ref"


@dataclass(frozen=True)
class BenchSamplingConfig:
    """Sampling latency and training step of every registered method against the baseline."""

    preset: Literal["paper", "cpu-small", "all"] = "cpu-small"
    """Network sizes of all policies; ``all`` runs cpu-small, then paper, in one process."""
    device: Literal["cpu", "cuda"] = "cpu"
    obs: Literal["pointcloud", "lowdim"] = "pointcloud"
    """pointcloud: two 512-point clouds + 16-D proprioception (Lift); lowdim: 16-D + 10-D state."""
    methods: tuple[registered_methods(), ...] = field(default_factory=method_names)
    """Methods to time (default, or ``all``: every registered method); the baseline is always timed."""
    calls: int = 20
    """Timed calls per variant (after warm-up)."""
    warmup: int = 2
    train_batch: int = 16
    """Batch size of the timed training step."""
    train_steps: int = 30
    """Timed training steps per method (after --train-warmup), interleaved; the ratio is their median."""
    train_warmup: int = 2
    """Untimed training steps per method before the timed ones."""
    threads: int = 0
    """torch CPU threads (0 = leave torch's default)."""
    reference: bool = False
    """Also time each method's ``_ref`` variant: one GEMM per sample in every convolution
    (PyTorch's native kernel) instead of one GEMM over the batch."""
    json: bool = False
    """Print one JSON line with all figures as the last line of stdout."""


def _obs_shapes(kind: str) -> dict[str, tuple[int, ...]]:
    if kind == "pointcloud":
        return {"agent_pos": (16,), "point_cloud_frontview": (512, 3), "point_cloud_robot0_eye_in_hand": (512, 3)}
    return {"agent_pos": (16,), "object_state": (10,)}


def _quartiles(xs: list[float]) -> tuple[float, float, float]:
    """(p25, median, p75) of ``xs`` (linear interpolation, as ``numpy.percentile``)."""
    s = sorted(xs)

    def q(p: float) -> float:
        i = p * (len(s) - 1)
        lo = int(i)
        hi = min(lo + 1, len(s) - 1)
        return s[lo] + (s[hi] - s[lo]) * (i - lo)

    return q(0.25), q(0.5), q(0.75)


def median_ci95(xs: list[float]) -> tuple[float, float]:
    """Distribution-free 95 % confidence interval of the median of ``xs``: the order statistics of
    ranks n/2 ∓ 0.98·√n (rank n/2 + 1 + 0.98·√n above), rounded and clipped to the sample."""
    s = sorted(xs)
    n = len(s)
    half = 0.98 * n ** 0.5
    lo = min(max(round(n / 2 - half), 1), n)
    hi = min(max(round(n / 2 + 1 + half), 1), n)
    return s[lo - 1], s[hi - 1]


def run(cfg: BenchSamplingConfig) -> dict:
    import numpy as np
    import torch

    from fgo_studio.config import make_policy_config
    from fgo_studio.errors import ConfigError
    from fgo_studio.frequency import low_pass
    from fgo_studio.networks.conditional_unet1d import batch_folded_conv
    from fgo_studio.policies import make_policy
    from fgo_studio.schedules import guidance_schedule

    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch.cuda.is_available() is False on this machine")
    if cfg.calls < 1 or cfg.warmup < 0:
        raise ConfigError(f"--calls must be >= 1 and --warmup >= 0, got {cfg.calls=} {cfg.warmup=}")
    if cfg.train_steps < 1 or cfg.train_warmup < 0:
        raise ConfigError(f"--train-steps must be >= 1 and --train-warmup >= 0, got {cfg.train_steps=} {cfg.train_warmup=}")
    methods = bench_methods(cfg.methods)
    base = DEFAULT_BASELINE
    info = {m: get_method(m) for m in methods}
    modes = {m: has_branch_modes(m) for m in methods}
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    dev = torch.device(cfg.device)
    shapes = _obs_shapes(cfg.obs)
    stats = {"action": {"min": -np.ones(10), "max": np.ones(10)}}
    stats.update({k: {"min": -np.ones(s[-1]), "max": np.ones(s[-1])} for k, s in shapes.items()})

    def build(name: str, mode: str = "auto"):
        pc = make_policy_config(name, shapes, 10, preset=cfg.preset, settings=_with_branch_mode(name, cfg.preset, mode))
        torch.manual_seed(0)
        p = make_policy(pc).to(dev)
        p.set_normalizer_stats(stats)
        return p.eval()

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    g = torch.Generator(device=dev).manual_seed(0)
    obs = {k: torch.rand((1, 2, *s), generator=g, device=dev) * 2 - 1 for k, s in shapes.items()}

    def naive(p):
        """Algorithm 2 as a plain two-pass loop (both branches at every step), on the same
        convolution kernels as ``predict_action``."""

        @torch.no_grad()
        def fn() -> torch.Tensor:
            pc = p.cfg
            fb = pc.settings.f_base
            sched = p._sample_scheduler
            sched.set_timesteps(pc.scheduler.num_inference_steps, device=dev)
            cond = p.encode_obs(obs)
            x = torch.randn((1, pc.horizon, pc.action_dim), generator=g, device=dev)
            with batch_folded_conv(p._folds(1)):
                for t, f_t, w in guidance_schedule([int(t) for t in sched.timesteps], pc.settings, pc.horizon):
                    tt = torch.tensor([t], device=dev)
                    e_b = p.unet(low_pass(x, fb), tt, cond, torch.tensor([fb], device=dev))
                    e_f = p.unet(low_pass(x, f_t), tt, cond, torch.tensor([f_t], device=dev))
                    x = sched.step((1 - w) * e_b + w * e_f, t, x).prev_sample
            return x

        return fn

    def predict(p):
        return lambda: p.predict_action(obs, generator=g)

    # The variants of each method, by capability.
    variants: dict[str, Any] = {}
    variant_method: dict[str, str] = {}
    policies: dict[str, Any] = {}  # the (first) policy of each method, for its parameter count

    def add(variant: str, method: str, fn: Any) -> None:
        variants[variant], variant_method[variant] = fn, method

    for m in methods:
        if modes[m]:
            pb, ps = build(m, "batched"), build(m, "sequential")
            ps.load_state_dict(pb.state_dict())
            add(f"{m}_batched", m, predict(pb))
            add(f"{m}_sequential", m, predict(ps))
            policies[m] = pb
            if info[m].uses_cutoff:
                add(f"{m}_naive", m, naive(ps))
        else:
            policies[m] = build(m)
            add(m, m, predict(policies[m]))
            if info[m].has_branches and info[m].uses_cutoff:
                add(f"{m}_naive", m, naive(policies[m]))
    if cfg.reference:
        for m in methods:
            pr = build(m, "batched" if modes[m] else "auto")
            pr.load_state_dict(policies[m].state_dict())
            pr.FOLDED_CONV = False
            add(reference_variant(m), m, predict(pr))

    times: dict[str, list[float]] = {k: [] for k in variants}
    order = list(variants)
    for i in range(cfg.warmup + cfg.calls):
        for name in (order if i % 2 == 0 else order[::-1]):
            sync()
            t0 = time.perf_counter()
            variants[name]()
            sync()
            if i >= cfg.warmup:
                times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}

    # The variant each method samples with by default ('auto' chooses the branch mode on this device).
    default_variant: dict[str, str] = {}
    auto_reports: dict[str, Any] = {}
    for m in methods:
        if modes[m]:
            auto = build(m)
            auto.predict_action(obs, generator=g)  # lets 'auto' measure and choose on this device
            mode = auto.branch_mode(1) if hasattr(auto, "branch_mode") else "batched"
            default_variant[m] = f"{m}_{mode}" if f"{m}_{mode}" in variants else f"{m}_batched"
            auto_reports[m] = auto.auto_report(1) if hasattr(auto, "auto_report") else None  # None on CUDA
        else:
            default_variant[m] = m
    sampling_ms = {m: med[default_variant[m]] for m in methods}

    # Frequency operators alone, as one call of a method with a cut-off uses them (two low-pass calls per step).
    freq_ops: dict[str, dict[str, float]] = {}
    for m in methods:
        if not info[m].uses_cutoff:
            continue
        pc = policies[m].cfg
        x = torch.randn((1, pc.horizon, pc.action_dim), device=dev)
        plan = guidance_schedule(list(range(90, -1, -10)), pc.settings, pc.horizon)
        op_times = []
        for _ in range(cfg.calls):
            sync()
            t0 = time.perf_counter()
            for _, f_t, _ in plan:
                low_pass(x, pc.settings.f_base)
                low_pass(x, f_t)
            sync()
            op_times.append(time.perf_counter() - t0)
        ops_ms = statistics.median(op_times) * 1e3
        freq_ops[m] = {"ms": round(ops_ms, 4), "share": round(ops_ms / sampling_ms[m], 5)}

    # One training step (loss + backward + AdamW step, as trainers.train.loop makes it) of each method,
    # interleaved and the order reversed every other repetition.
    tb = cfg.train_batch
    batch = {"obs": {k: torch.rand((tb, 2, *s), device=dev) * 2 - 1 for k, s in shapes.items()},
             "action": torch.rand((tb, policies[base].cfg.horizon, 10), device=dev) * 2 - 1}
    models = {m: build(m).train() for m in methods}
    opts = {k: torch.optim.AdamW(mod.parameters(), lr=1e-4, fused=True) for k, mod in models.items()}
    step_times: dict[str, list[float]] = {k: [] for k in models}
    step_cpu: dict[str, list[float]] = {k: [] for k in models}  # CPU time of this process: immune to being descheduled
    for i in range(cfg.train_warmup + cfg.train_steps):
        for k in (methods if i % 2 == 0 else methods[::-1]):
            mod = models[k]
            sync()
            c0, t0 = time.process_time(), time.perf_counter()
            loss = mod.compute_loss(batch, generator=g)
            opts[k].zero_grad(set_to_none=True)
            loss.backward()
            opts[k].step()
            sync()
            if i >= cfg.train_warmup:
                step_times[k].append(time.perf_counter() - t0)
                step_cpu[k].append(time.process_time() - c0)
    train_q = {k: tuple(1e3 * q for q in _quartiles(v)) for k, v in step_times.items()}
    paired = {m: [a / b for a, b in zip(step_times[m], step_times[base])] for m in methods if m != base}
    paired_cpu = {m: [a / b for a, b in zip(step_cpu[m], step_cpu[base]) if b > 0] for m in methods if m != base}
    ratio_q = {m: _quartiles(v) for m, v in paired.items()}
    cpu_q = {m: _quartiles(v) for m, v in paired_cpu.items() if v}

    ratio_vs_baseline = {m: round(sampling_ms[m] / sampling_ms[base], 4) for m in methods}
    variant_vs_baseline = {v: round(t / med[base], 4) for v, t in med.items()}
    out: dict[str, Any] = {
        "benchmark": "sampling",
        "preset": cfg.preset,
        "device": str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev),
        "obs": cfg.obs,
        "threads": torch.get_num_threads(),
        "calls": cfg.calls,
        "methods": list(methods),
        "baseline": base,
        "unet_params_m": round(policies[base].n_parameters("unet") / 1e6, 2),
        **{f"{m}_unet_params_m": round(policies[m].n_parameters("unet") / 1e6, 2) for m in methods if m != base},
        "latency_ms": {k: round(v, 3) for k, v in med.items()},
        "latency_vs_baseline": variant_vs_baseline,
        "default_variant": default_variant,
        "sampling_ms": {m: round(v, 3) for m, v in sampling_ms.items()},
        "ratio_vs_baseline": ratio_vs_baseline,
        "auto": auto_reports,
    }
    # The flat keys of earlier versions (e.g. fgo_default_mode, fgo_auto, fgo_over_dp3_sampling,
    # fgo_batched_over_dp3, fgo_naive_over_dp3), derived from the entries above.
    for m in methods:
        if modes[m]:
            out[f"{m}_default_mode"] = default_variant[m]
            out[f"{m}_auto"] = auto_reports[m]
    for m in methods:
        if m != base:
            out[f"{m}_over_{base}_sampling"] = ratio_vs_baseline[m]
    for v in med:
        if variant_method[v] != base and v != variant_method[v]:
            out[f"{v}_over_{base}"] = variant_vs_baseline[v]
    if cfg.reference:
        ref = {m: med[reference_variant(m)] for m in methods}
        fold = {m: round(ref[m] / med[variant_names(m)[0]], 4) for m in methods}
        out["reference_ratio_vs_baseline"] = {m: round(ref[m] / ref[base], 4) for m in methods}
        out["folded_conv_speedup_by_method"] = fold
        for m in methods:
            if m != base:
                out[f"ref_{m}_over_{base}"] = out["reference_ratio_vs_baseline"][m]
        if DEFAULT_METHOD in fold:
            out["folded_conv_speedup"] = fold[DEFAULT_METHOD]
        out[f"folded_conv_speedup_{base}"] = fold[base]
    if freq_ops:
        out["frequency_ops"] = freq_ops
        main_m = DEFAULT_METHOD if DEFAULT_METHOD in freq_ops else next(iter(freq_ops))
        out["frequency_ops_ms"] = freq_ops[main_m]["ms"]
        out["frequency_ops_share"] = freq_ops[main_m]["share"]
    out.update({
        "train_step_ms": {k: round(q[1], 3) for k, q in train_q.items()},
        "train_step_p25_p75_ms": {k: [round(q[0], 3), round(q[2], 3)] for k, q in train_q.items()},
        "train_batch": tb,
        "train_steps": cfg.train_steps,
        "train_warmup": cfg.train_warmup,
        "train_step_ratio_vs_baseline": {m: round(q[1], 4) for m, q in ratio_q.items()},
        "train_step_ratio_p25_p75": {m: [round(q[0], 4), round(q[2], 4)] for m, q in ratio_q.items()},
        "train_step_ratio_ci95": {m: [round(x, 4) for x in median_ci95(v)] for m, v in paired.items()},
        "train_step_cpu_ms": {k: round(1e3 * statistics.median(v), 3) for k, v in step_cpu.items()},
        "train_step_cpu_ratio_vs_baseline": {m: round(q[1], 4) for m, q in cpu_q.items()},
        "train_step_cpu_ratio_p25_p75": {m: [round(q[0], 4), round(q[2], 4)] for m, q in cpu_q.items()},
        "train_step_cpu_ratio_ci95": {m: [round(x, 4) for x in median_ci95(paired_cpu[m])] for m in cpu_q},
    })
    for m, q in ratio_q.items():
        out[f"{m}_over_{base}_train_step"] = round(q[1], 4)
    out["paper_table4"] = {"source": paper.SOURCE, "inference_ms": paper.paper_entries(methods, "inference_ms"),
                           "train_gpu_h": paper.paper_entries(methods, "train_gpu_h")}
    return out


def run_presets(cfg: BenchSamplingConfig) -> dict:
    """:func:`run` at ``cfg.preset``, or at every preset of :data:`PRESETS` in turn for ``--preset all``
    (then ``{"benchmark": "sampling", "presets": [...], "by_preset": {preset: run's dict}}``)."""
    import dataclasses

    if cfg.preset != ALL:
        return run(cfg)
    by = {p: run(dataclasses.replace(cfg, preset=p)) for p in PRESETS}
    first = by[PRESETS[0]]
    return {"benchmark": "sampling", "presets": list(PRESETS), "methods": first["methods"], "baseline": first["baseline"],
            "device": first["device"], "by_preset": by,
            "ratio_vs_baseline": {p: r["ratio_vs_baseline"] for p, r in by.items()},
            "train_step_ratio_vs_baseline": {p: r["train_step_ratio_vs_baseline"] for p, r in by.items()},
            "paper_table4": first["paper_table4"]}


def format_table(r: dict) -> str:
    base = r["baseline"]
    bl = method_label(base)
    lines = [
        f"bench sampling — preset {r['preset']}, device {r['device']}, obs {r['obs']}, "
        f"{r['threads']} threads, U-Net {r['unet_params_m']} M params, median of {r['calls']} calls at batch 1",
        f"{'variant':<21}{'ms/chunk':>11}{'× ' + bl:>9}",
    ]
    defaults = {v: m for m, v in r["default_variant"].items() if v != m}
    for k, v in r["latency_ms"].items():
        mark = f"  ← {method_label(defaults[k])} default" if k in defaults else ""
        lines.append(f"{k:<21}{v:>11.2f}{v / r['latency_ms'][base]:>9.3f}{mark}")
    for m, v in r["default_variant"].items():
        if v == m:
            continue
        a = r["auto"].get(m)
        if a:
            lines.append(f"{method_label(m)}: branch mode 'auto' chose {a['mode']} (median of its trials: batched "
                         f"{a['batched_ms']:.2f} ms, sequential {a['sequential_ms']:.2f} ms per two-branch step; "
                         f"{a['measurements']} measurement(s))")
        else:
            lines.append(f"{method_label(m)}: branch mode 'auto' chose {v.removeprefix(m + '_')}")
    others = [m for m in r["methods"] if m != base]
    if others:
        lines.append("per chunk against " + bl + ": " + ", ".join(
            f"{method_label(m)} {r['ratio_vs_baseline'][m]:.3f}" for m in others))
    for m, f in r.get("frequency_ops", {}).items():
        lines.append(f"frequency operators: {f['ms']:.3f} ms per {method_label(m)} call = {100 * f['share']:.2f}% of it")
    ts, tq = r["train_step_ms"], r["train_step_p25_p75_ms"]
    lines.append(f"training step (batch {r['train_batch']}, median of {r['train_steps']} interleaved steps per method "
                 f"after {r['train_warmup']} warm-up): " + ", ".join(
                     f"{method_label(m)} {ts[m]:.2f} ms (p25–p75 {tq[m][0]:.2f}–{tq[m][1]:.2f})" for m in r["methods"]))
    for m in others:
        q, ci = r["train_step_ratio_p25_p75"][m], r["train_step_ratio_ci95"][m]
        lines.append(f"  {method_label(m)}/{bl} = {r['train_step_ratio_vs_baseline'][m]:.3f} (median of "
                     f"{r['train_steps']} paired steps, p25–p75 {q[0]:.3f}–{q[1]:.3f}, 95% CI of the median "
                     f"{ci[0]:.3f}–{ci[1]:.3f})")
        if m in r.get("train_step_cpu_ratio_vs_baseline", {}):
            cq, cci = r["train_step_cpu_ratio_p25_p75"][m], r["train_step_cpu_ratio_ci95"][m]
            lines.append(f"  {method_label(m)}/{bl} in CPU time = {r['train_step_cpu_ratio_vs_baseline'][m]:.3f} "
                         f"(p25–p75 {cq[0]:.3f}–{cq[1]:.3f}, 95% CI of the median {cci[0]:.3f}–{cci[1]:.3f})")
    lines.append(paper.beside_table(r["ratio_vs_baseline"], "inference_ms", "per-chunk latency"))
    lines.append(paper.beside_table({base: 1.0, **r["train_step_ratio_vs_baseline"]}, "train_gpu_h",
                                    "training step (paper: training time)"))
    return "\n".join(lines)


def _with_branch_mode(method: str, preset: str, mode: str):
    """``method``'s settings for ``preset`` with its ``branch_mode`` set when it has one (FGO's)."""
    import dataclasses

    from fgo_studio.methods import default_settings

    st = default_settings(method, preset)
    names = {f.name for f in dataclasses.fields(st)}
    return dataclasses.replace(st, branch_mode=mode) if "branch_mode" in names else st


def main(argv: list[str], prog: str = "fgo-studio bench sampling") -> int:
    import tyro

    cfg = tyro.cli(BenchSamplingConfig, args=argv, prog=prog)
    result = run_presets(cfg)
    tables = [format_table(r) for r in result["by_preset"].values()] if "by_preset" in result else [format_table(result)]
    print("\n\n".join(tables), file=sys.stderr if cfg.json else sys.stdout, flush=True)
    if cfg.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
