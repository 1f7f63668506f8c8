"""``fgo-studio experiment smoothness``: registered methods (DP3 vs FGO by default) against post-hoc smoothing, on one task.

Steps, each resumable (running the command again on the same ``--out`` continues where it
stopped: the dataset resumes, trainings resume from ``latest.pt``, finished evaluations are kept):

1. generate ``--demos`` demonstrations of ``--task`` with the scripted expert and the
   human-likeness noise model (``fgo_studio.data.generate.generate_dataset``) into ``DIR/data/``;
2. train every ``--methods`` entry (DP3 and FGO by default) with the same preset, budget, batch
   and seed into ``DIR/runs/<method>``;
3. evaluate every method, and each ``--smoothed`` method (DP3 by default) + post-hoc low-pass at
   every cut-off of ``--lowpass`` and + temporal ensembling, on the same ``--episodes`` seeds
   (latest checkpoint, EMA weights) into ``DIR/eval/``;
4. print the paper-style table (success rate, ATV, JerkRMS, latency), write it to
   ``DIR/results.md`` / ``DIR/results.json``, and draw ``DIR/success_vs_jerk.png`` (the
   trade-off: success against JerkRMS per method) and ``DIR/val_loss.png`` (convergence).

``--seeds 0 1 2`` runs the whole experiment once per seed under ``DIR/seed_<s>/`` and adds the
mean ± std over seeds (``DIR/results.md``, ``DIR/success_vs_jerk.png``). ``--background``
submits the same command as a job (``trainers.jobs.manager``, folder under ``--jobs-root``) and returns;
``fgo-studio jobs list`` follows it and a resumed job continues where it stopped.

The defaults are sized for a 2-core CPU with ``--obs lowdim`` (timings in docs/notebook/).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import tyro

from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD
from fgo_studio.sim.tasks import DEFAULT_TASK, registered_tasks
from trainers.train.config import registered_methods


@dataclass(frozen=True)
class SmoothnessArgs:
    """Train registered methods (DP3 and FGO by default) on noisy demonstrations and compare success and smoothness with post-hoc smoothing."""

    out: str = "runs/smoothness"
    """Experiment folder (data/, runs/, eval/, results.md, results.json, *.png)."""
    task: registered_tasks() = DEFAULT_TASK
    """Simulation task (fgo_studio.sim.tasks); can and square need precision, lift does not."""
    obs: Literal["lowdim", "pointcloud"] = "lowdim"
    drop_static: bool = False
    """With --obs pointcloud: clouds without the geoms welded to the world (table, bins, the
    robot's mount), so their points fall on the arm and the objects (``TaskSpec.drop_static``)."""
    episodes: int = 50
    """Evaluation episodes (seeds seed .. seed+episodes-1, the same for every method)."""
    demos: int = 20
    """Demonstrations to generate (the paper uses 20 on robosuite Lift)."""
    noise: Literal["human", "none"] = "human"
    train_steps: int = 4000
    """Optimiser steps per policy (same for DP3 and FGO)."""
    batch_size: int = 64
    preset: Literal["cpu-small", "paper"] = "cpu-small"
    seed: int = 0
    """Seed of the demonstrations, of both trainings and of the evaluation episodes."""
    seeds: tuple[int, ...] = ()
    """Run once per seed (under DIR/seed_<s>) and report the mean ± std over seeds; overrides --seed."""
    methods: tuple[registered_methods(), ...] = (DEFAULT_BASELINE, DEFAULT_METHOD)
    """Registered methods to train and evaluate (fgo_studio.registry), in table order; the first is
    the reference every JerkRMS change is measured against."""
    smoothed: tuple[registered_methods(), ...] = (DEFAULT_BASELINE,)
    """Methods whose chunks the post-hoc smoothers (--lowpass, --ensemble) wrap; each must be in --methods."""
    lowpass: tuple[int, ...] = (2, 4, 8)
    """Cut-offs of the post-hoc low-pass baselines applied to the --smoothed methods' chunks (one evaluation each)."""
    ensemble: bool = True
    """Also evaluate the --smoothed methods with ACT-style temporal ensembling."""
    curve: bool = False
    """Also evaluate every method at its periodic checkpoints (every train_steps // 4 steps) on the
    same seeds: success and JerkRMS against training step (success_vs_step.png and a table in
    results.md), to tell whether success has stopped rising at this budget."""
    ablations: tuple[Literal["cosine", "omega1", "full_band", "p_base0", "no_kfc"], ...] = ()
    """Ablations of the first listed method with a cut-off (``uses_cutoff``: FGO), each evaluated
    on the same seeds. Sampling ablations reuse FGO's checkpoint:
    cosine (cosine f_t/ω_t schedule), omega1 (constant ω = 1: the fine branch only, f_t still ramping),
    full_band (f_base = N: f_t = N at every step, FGO's network sampled like DP3). Training ablations
    train one more FGO each with the same budget: p_base0 (p_base = 0), no_kfc (KFC β = 0)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = 1
    """torch CPU threads. 1 by default: on a 2-core CPU shared with the simulator (or with other
    processes) two threads were measured to be many times slower (oversubscription); None = torch's default."""
    max_steps: int | None = None
    """Cap on control steps per evaluation episode (default: the task's episode length)."""
    parallel: int = 2
    """Processes for the two trainings and the evaluations (each uses ``threads`` torch
    threads); 2 keeps both cores of a 2-core CPU busy. 1 runs everything in this process."""
    background: bool = False
    """Submit this command as a background job and return at once (see 'fgo-studio jobs list')."""
    jobs_root: str = "runs"
    """Job folder root for --background."""

    def __post_init__(self) -> None:
        from fgo_studio.errors import ConfigError

        for name in ("episodes", "demos", "train_steps", "batch_size", "parallel"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if any(f < 1 for f in self.lowpass):
            raise ConfigError(f"every --lowpass cut-off must be an integer >= 1, got {self.lowpass}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"--seeds must not repeat a seed, got {self.seeds}")
        if not self.methods or len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"--methods must name at least one method, each once, got {self.methods}")
        if missing := [m for m in self.smoothed if m not in self.methods]:
            raise ConfigError(f"--smoothed methods must be among --methods {list(self.methods)}, got {missing}")
        if self.ablations and ablated_method(self.methods) is None:
            raise ConfigError(f"--ablations need a method with a cut-off (FGO) in --methods, got {list(self.methods)}")
        if self.drop_static and self.obs != "pointcloud":
            raise ConfigError(f"--drop-static changes point clouds; it needs --obs pointcloud, got --obs {self.obs}")


def ablated_method(methods: tuple[str, ...]) -> str | None:
    """The method the FGO ablations apply to: the first of ``methods`` with ``uses_cutoff``."""
    from fgo_studio.registry import get_method

    return next((m for m in methods if get_method(m).uses_cutoff), None)


def _phase(name: str, t0: float, timings: dict[str, float]) -> None:
    timings[name] = time.perf_counter() - t0
    print(f"[smoothness] {name}: {timings[name] / 60:.1f} min")


def _format_timings(timings: dict[str, float]) -> str:
    return ", ".join(f"{k} {v / 60:.1f}" for k, v in timings.items())


def _earlier_timings(path: Path) -> list[dict[str, float]]:
    """Phase times of the earlier runs into this folder, oldest first, from its ``results.json``
    (a resumed run does little work, and its own times alone would hide what the folder cost)."""
    from trainers.run_folder import read_json

    if not path.exists():
        return []
    try:
        prev = read_json(path)
    except Exception:  # noqa: BLE001 - a damaged file only loses the history
        return []
    return list(prev.get("timings_history", [prev["timings_s"]] if "timings_s" in prev else []))


def _train_one(cfg) -> str:
    """Train one policy (top level so a spawned process can run it); returns latest.pt."""
    from trainers.train.loop import train

    return str(train(cfg).latest)


def _eval_one(cfg) -> dict:
    from trainers.evaluate.runner import run_eval

    return run_eval(cfg)


def _map(fn, items: list, parallel: int) -> list:
    """``[fn(x) for x in items]``, in up to ``parallel`` spawned processes."""
    if parallel <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(parallel, len(items)), mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(fn, items))


TRAIN_ABLATIONS = {"p_base0": ("p_base = 0", {"p_base": 0.0}), "no_kfc": ("no KFC (β = 0)", {"kfc_beta": 0.0})}
"""Training ablations: label suffix and TrainConfig overrides (one more training each)."""
"""Training ablations: label and TrainConfig overrides of the extra FGO run ``runs/fgo_<name>``."""


def _sampling_ablations(horizon: int) -> dict[str, tuple[str, dict]]:
    """Sampling ablations of the ablated method's checkpoint: label suffix and EvalConfig overrides."""
    return {"cosine": ("cosine schedule", {"sample_schedule": "cosine"}),
            "omega1": ("constant ω = 1 (fine branch only)", {"sample_schedule": "constant", "sample_weight": 1.0}),
            "full_band": (f"f_base = N = {horizon} (sampled like DP3)", {"sample_f_base": horizon})}


def train_runs(args: SmoothnessArgs) -> dict[str, tuple[str, dict]]:
    """``{run name: (method, TrainConfig overrides)}``: every method, then the training ablations
    (``<method>_<ablation>``) of :func:`ablated_method`."""
    runs = {m: (m, {}) for m in args.methods}
    ab = ablated_method(args.methods)
    runs.update({f"{ab}_{a}": (ab, TRAIN_ABLATIONS[a][1]) for a in args.ablations if a in TRAIN_ABLATIONS})
    return runs


def _method_evals(args: SmoothnessArgs, horizon: int = 16) -> list[tuple[str, str, str, str, dict]]:
    """``(key, label, baseline, run, eval overrides)`` of every evaluation, in table order; ``run``
    names the trained policy (``runs/<run>``). With the defaults: DP3, its post-hoc smoothers, FGO,
    FGO's ablations (the keys and labels of the earlier, DP3/FGO-only experiment)."""
    from fgo_studio.registry import method_label

    out = []
    ab = ablated_method(args.methods)
    sampling = _sampling_ablations(horizon)
    for m in args.methods:
        label = method_label(m)
        out.append((m, label, "none", m, {}))
        if m in args.smoothed:
            out += [(f"{m}_lowpass{f}", f"{label} + low-pass (f={f})", f"lowpass{f}", m, {}) for f in sorted(args.lowpass)]
            if args.ensemble:
                out.append((f"{m}_ensemble", f"{label} + temporal ensemble", "ensemble", m, {}))
        if m == ab:
            for name in args.ablations:
                if name in sampling:
                    out.append((f"{m}_{name}", f"{label}, {sampling[name][0]}", "none", m, sampling[name][1]))
                else:
                    out.append((f"{m}_{name}", f"{label}, {TRAIN_ABLATIONS[name][0]}", "none", f"{m}_{name}", {}))
    return out


def _finished_eval(path: Path, cfg) -> dict | None:
    """The results at ``path`` if they answer exactly ``cfg`` (same checkpoint, seeds, baseline)."""
    from trainers.run_folder import read_json

    if not path.exists():
        return None
    try:
        r = read_json(path)
    except Exception:  # noqa: BLE001 - a damaged file is recomputed
        return None
    seeds = list(range(cfg.seed, cfg.seed + cfg.episodes))
    same = (r.get("seeds") == seeds and r.get("baseline") == cfg.baseline
            and r.get("sampling_overrides", {}) == cfg.sampling_overrides()
            and [Path(c["checkpoint"]).resolve() for c in r.get("checkpoints", [])] == [Path(c).resolve() for c in cfg.checkpoints]
            and r.get("max_steps", cfg.max_steps) == cfg.max_steps)
    return r if same else None


def _point(label: str, agg: dict) -> dict:
    return {"method": label, "success_mean": agg["success_rate"]["mean"], "success_std": agg["success_rate"]["std"],
            "jerk_mean": agg["jerk_rms"]["mean"], "jerk_std": agg["jerk_rms"]["std"]}


def jerk_changes(methods: tuple[str, ...], aggs: dict[str, dict]) -> dict[str, float]:
    """``{method: 100 · (JerkRMS − reference's) / reference's}`` with the first method as reference."""
    ref = aggs[methods[0]]["jerk_rms"]["mean"]
    return {m: (100.0 * (aggs[m]["jerk_rms"]["mean"] - ref) / ref if ref else float("nan")) for m in methods}


def _val_curves(root: Path, names: list[str]) -> dict[str, tuple[list[int], list[float]]]:
    from trainers.run_folder import read_events

    curves = {}
    for name in names:
        evs = read_events(root / "runs" / name / "events.jsonl", "val") if (root / "runs" / name / "events.jsonl").exists() else []
        curves[name.upper()] = ([int(e["step"]) for e in evs], [float(e["val_loss"]) for e in evs])
    return curves


def curve_runs(args: SmoothnessArgs) -> dict[str, str]:
    """Runs whose periodic checkpoints ``--curve`` evaluates (every method): run name and label."""
    from fgo_studio.registry import method_label

    return {m: method_label(m) for m in args.methods}


def curve_steps(train_steps: int) -> list[int]:
    """Training steps of ``--curve``: the periodic checkpoints (every ``train_steps // 4``) and the last step."""
    every = max(1, train_steps // 4)
    return sorted({*range(every, train_steps, every), train_steps})


def _curve_configs(args: SmoothnessArgs, root: Path, common: dict) -> dict[tuple[str, int], object]:
    """``{(run, step): EvalConfig}`` of ``--curve``: DP3's and FGO's ``step_XXXXXXX.pt`` at each of
    :func:`curve_steps` but the last (that one is the main evaluation of ``latest.pt``), into
    ``eval/curve/<run>_step_XXXXXXX.json``. A missing checkpoint (a run folder trained with another
    ``ckpt_every``) leaves its step out and is named."""
    from trainers.evaluate.runner import EvalConfig
    from trainers.run_folder import RunFolder

    cfgs, missing = {}, []
    for run in curve_runs(args):
        for s in curve_steps(args.train_steps)[:-1]:
            ck = RunFolder(root / "runs" / run).step_checkpoint(s)
            if not ck.exists():
                missing.append(str(ck))
                continue
            cfgs[(run, s)] = EvalConfig(checkpoints=(str(ck),), baseline="none",
                                        out=str(root / "eval" / "curve" / f"{run}_step_{s:07d}.json"), **common)
    if missing:
        print(f"[smoothness] --curve: no checkpoint at {', '.join(missing)}; those steps are left out")
    return cfgs


def _curve_points(args: SmoothnessArgs, done: dict[tuple[str, int], dict], main_evals: dict) -> dict[str, list[dict]]:
    """``{label: [{"step", "episodes", success/jerk mean and std}, ...]}`` from the checkpoint
    evaluations ``done`` and, at the last step, the main evaluations."""
    curve: dict[str, list[dict]] = {}
    for run, label in curve_runs(args).items():
        pts = [(s, done[(run, s)]) for s in curve_steps(args.train_steps)[:-1] if (run, s) in done]
        pts.append((args.train_steps, main_evals[run]))
        curve[label] = [{"step": s, "episodes": args.episodes, **_point(label, r["checkpoints"][0]["aggregate"])} for s, r in pts]
    return curve


def _curve_table(curve: dict[str, list[dict]]) -> str:
    """Markdown: one row per training step, success (%) / JerkRMS per policy."""
    labels = list(curve)
    by_step = {label: {p["step"]: p for p in pts} for label, pts in curve.items()}
    steps = sorted({p["step"] for pts in curve.values() for p in pts})
    lines = ["| training step | " + " | ".join(f"{lb}: success (%) / JerkRMS" for lb in labels) + " |",
             "|---|" + "---|" * len(labels)]
    for s in steps:
        cells = [f"{100 * p['success_mean']:.1f} / {p['jerk_mean']:.2f}" if (p := by_step[lb].get(s)) else "—" for lb in labels]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_smoothness(args: SmoothnessArgs) -> dict:
    """Run the whole experiment for ``args.seed``; returns the results also written to ``DIR/results.json``."""
    from fgo_studio.atomic import atomic_write_text
    from fgo_studio.data.generate import generate_dataset
    from trainers.evaluate.runner import EvalConfig, format_table, results_rows
    from trainers.experiments.plots import plot_success_vs_step, plot_tradeoff, plot_val_loss
    from trainers.run_folder import write_json_atomic
    from fgo_studio.registry import method_label
    from trainers.train.config import TrainConfig

    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    history = [*_earlier_timings(root / "results.json"), timings]

    t0 = time.perf_counter()
    moving = args.obs == "pointcloud" and args.drop_static
    data = root / "data" / f"{args.task}_{args.noise}_{args.obs}{'_moving' if moving else ''}.zarr"
    gen = generate_dataset(args.task, args.demos, noise=args.noise, seed=args.seed, out=data, obs_mode=args.obs, progress=True,
                           drop_static=moving or None)
    _phase("generate", t0, timings)

    t0 = time.perf_counter()
    runs = train_runs(args)
    cfgs = [TrainConfig(dataset=str(data), out=str(root / "runs" / name), policy=method, preset=args.preset,
                        obs=args.obs, steps=args.train_steps, batch_size=args.batch_size, seed=args.seed, device=args.device,
                        threads=args.threads, resume=True, ckpt_every=max(1, args.train_steps // 4),
                        val_every=max(1, args.train_steps // 20), **over) for name, (method, over) in runs.items()]
    ckpts = dict(zip(runs, _map(_train_one, cfgs, args.parallel)))
    _phase(f"train {' + '.join(runs)}", t0, timings)

    common = dict(episodes=args.episodes, seed=args.seed, device=args.device, threads=args.threads, max_steps=args.max_steps,
                  task=args.task)
    t0 = time.perf_counter()
    # Every evaluation uses the same seeds seed..seed+episodes-1, so splitting them over processes
    # keeps the comparison paired. Finished evaluations of the same question are kept (resume).
    methods = _method_evals(args, cfgs[0].horizon)
    eval_cfgs = {key: EvalConfig(checkpoints=(ckpts[run],), baseline=baseline, out=str(root / "eval" / f"{key}.json"), **common, **over)
                 for key, _, baseline, run, over in methods}
    evals = {key: _finished_eval(Path(c.out), c) for key, c in eval_cfgs.items()}
    curve_cfgs = _curve_configs(args, root, common) if args.curve else {}
    at_step = {k: _finished_eval(Path(c.out), c) for k, c in curve_cfgs.items()}
    # One pool for all, so no core idles between the methods and the checkpoints. DP3 and FGO
    # first: a run stopped during the evaluations already has the main comparison; then the other
    # methods; then the checkpoints, latest first (whether success was still rising at the end).
    todo = sorted((key for key, r in evals.items() if r is None), key=lambda k: k not in args.methods)
    todo_curve = sorted((k for k, r in at_step.items() if r is None), key=lambda k: (-k[1], k[0]))
    jobs = [eval_cfgs[k] for k in todo] + [curve_cfgs[k] for k in todo_curve]
    for key, r in zip([*todo, *todo_curve], _map(_eval_one, jobs, args.parallel)):
        (evals if isinstance(key, str) else at_step)[key] = r
    _phase(f"eval {len(todo)} of {len(methods)} methods"
           + (f" + {len(todo_curve)} of {len(curve_cfgs)} checkpoints" if args.curve else ""), t0, timings)
    curve = _curve_points(args, at_step, evals) if args.curve else {}

    rows = [results_rows(evals[key], label)[0] for key, label, *_ in methods]
    aggs = {key: evals[key]["checkpoints"][0]["aggregate"] for key, *_ in methods}
    jerk_vs_ref = jerk_changes(args.methods, aggs)
    ref, compared = args.methods[0], (args.methods[1] if len(args.methods) > 1 else args.methods[0])
    jerk_change = jerk_vs_ref[compared]
    versus = f"{method_label(compared)} vs {method_label(ref)} JerkRMS: {jerk_change:+.1f}%"
    header = (f"{args.task.capitalize()}, obs **{args.obs}**, {args.demos} demonstrations (noise: {args.noise}), "
              f"{args.train_steps} training steps per policy (preset {args.preset}, batch {args.batch_size}, seed {args.seed}), "
              f"{args.episodes} evaluation episodes on the same seeds {args.seed}..{args.seed + args.episodes - 1}, "
              "latest checkpoint (EMA).")
    title = f"{args.task}, {args.obs}, {args.demos} demos, {args.train_steps} steps, {args.episodes} episodes, seed {args.seed}"
    points = [_point(label, aggs[key]) for key, label, *_ in methods]
    plot_tradeoff(points, root / "success_vs_jerk.png", title)
    curves = _val_curves(root, list(runs))
    plot_val_loss(curves, root / "val_loss.png", title)
    if curve:
        plot_success_vs_step(curve, root / "success_vs_step.png", title + " (± standard error over episodes)")
    table = format_table(rows)
    md = "\n".join([
        "# Smoothness experiment", "", header, "", table, "",
        versus + (" (paper, Can: −20%)." if (ref, compared) == (DEFAULT_BASELINE, DEFAULT_METHOD) else "."),
        *([("Against " + method_label(ref) + ": " + ", ".join(f"{method_label(m)} {c:+.1f}%" for m, c in jerk_vs_ref.items() if m != ref) + ".")]
          if len(args.methods) > 2 else []),
        "ATV in action units per control step over the first 32 executed commands; JerkRMS in rad/s³ from the "
        "joint positions over the first 32 control steps (Δt = 1/20 s); latency in ms per chunk inference.",
        *(["", f"Success and JerkRMS against training step (the same {args.episodes} seeds; the last row is the table above):",
            "", _curve_table(curve)] if curve else []),
        "", "Figures: success_vs_jerk.png (trade-off), val_loss.png (validation loss per step)"
        + (", success_vs_step.png (success and JerkRMS per checkpoint)." if curve else "."),
        "", "Phase times (min): " + _format_timings(timings), "",
        *(["Earlier runs into this folder (min): " + "; ".join(f"run {i + 1}: {_format_timings(t)}" for i, t in enumerate(history[:-1])), ""]
          if len(history) > 1 else []),
    ])
    results = {"args": asdict(args), "dataset": gen, "checkpoints": ckpts, "rows": rows, "points": points,
               "jerk_change_percent": jerk_change, "jerk_change_vs_reference": jerk_vs_ref, "timings_s": timings, "timings_history": history, "val_loss": curves, "curve": curve, "evaluations": evals}
    write_json_atomic(root / "results.json", results)
    atomic_write_text(root / "results.md", md)
    print(header)
    print(table)
    print(versus)
    print(f"wrote {root / 'results.md'}, {root / 'results.json'}, {root / 'success_vs_jerk.png'}, {root / 'val_loss.png'}")
    return results


def _mean_std(xs: list[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    return m, (math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0)


def _curve_over_seeds(per_seed: list[dict[str, list[dict]]]) -> dict[str, list[dict]]:
    """Mean ± std over seeds of each policy's curve, at the steps every seed has."""
    out = {}
    for label in per_seed[0]:
        by_step = [{p["step"]: p for p in c.get(label, [])} for c in per_seed]
        pts = []
        for s in sorted(set.intersection(*(set(b) for b in by_step))):
            (sm, ss), (jm, js) = (_mean_std([b[s][k] for b in by_step]) for k in ("success_mean", "jerk_mean"))
            pts.append({"step": s, "episodes": by_step[0][s]["episodes"], "method": label, "success_mean": sm, "success_std": ss,
                        "success_err": ss, "jerk_mean": jm, "jerk_std": js, "jerk_err": js, "seeds": len(per_seed)})
        out[label] = pts
    return out


def run_seeds(args: SmoothnessArgs) -> dict:
    """Run :func:`run_smoothness` once per seed of ``args.seeds`` and aggregate over the seeds.

    Per method, the per-seed means of success and JerkRMS are averaged; ± is their standard
    deviation over seeds (not over episodes).
    """
    from fgo_studio.atomic import atomic_write_text
    from trainers.experiments.plots import plot_success_vs_step, plot_tradeoff
    from trainers.run_folder import write_json_atomic

    root = Path(args.out)
    per_seed = {}
    t0 = time.perf_counter()
    for s in args.seeds:
        per_seed[s] = run_smoothness(replace(args, seed=s, seeds=(), out=str(root / f"seed_{s}")))
    wall = time.perf_counter() - t0
    methods = [p["method"] for p in per_seed[args.seeds[0]]["points"]]
    points, lines = [], ["| method | success (%) | JerkRMS (rad/s³) | per seed: success / JerkRMS |", "|---|---|---|---|"]
    for i, m in enumerate(methods):
        succ = [per_seed[s]["points"][i]["success_mean"] for s in args.seeds]
        jerk = [per_seed[s]["points"][i]["jerk_mean"] for s in args.seeds]
        (sm, ss), (jm, js) = _mean_std(succ), _mean_std(jerk)
        points.append({"method": m, "success_mean": sm, "success_std": ss, "jerk_mean": jm, "jerk_std": js})
        each = "; ".join(f"{100 * a:.0f} / {b:.1f}" for a, b in zip(succ, jerk))
        lines.append(f"| {m} | {100 * sm:.1f} ± {100 * ss:.1f} | {jm:.2f} ± {js:.2f} | {each} |")
    title = (f"{args.task}, {args.obs}, {args.demos} demos, {args.train_steps} steps, {args.episodes} episodes, "
             f"seeds {', '.join(map(str, args.seeds))} (mean ± std over seeds)")
    plot_tradeoff(points, root / "success_vs_jerk.png", title)
    curve = _curve_over_seeds([per_seed[s]["curve"] for s in args.seeds]) if args.curve else {}
    if curve:
        plot_success_vs_step(curve, root / "success_vs_step.png", title)
    md = "\n".join(["# Smoothness experiment over seeds", "", title, "", *lines, "",
                     *(["Success and JerkRMS against training step, mean over seeds:", "", _curve_table(curve), ""] if curve else []),
                     f"Wall time: {wall / 60:.1f} min for {len(args.seeds)} seeds.", ""])
    out = {"args": asdict(args), "points": points, "curve": curve, "wall_s": wall,
           "per_seed": {str(s): r["rows"] for s, r in per_seed.items()}}
    write_json_atomic(root / "results.json", out)
    atomic_write_text(root / "results.md", md)
    print(md)
    return out


def submit_background(args: SmoothnessArgs, argv: list[str]) -> str:
    """Submit ``fgo-studio experiment smoothness ARGV`` (without --background) as a job; returns its id."""
    from trainers.jobs.manager import JobManager

    rest = [a for a in argv if a not in ("--background", "--no-background")]
    out = str(Path(args.out).resolve())
    rest = [*rest, "--out", out]  # the job runs in its own folder: make --out absolute
    jm = JobManager(args.jobs_root)
    rec = jm.submit("command", {"argv": [sys.executable, "-m", "fgo_studio.cli", "experiment", "smoothness", *rest]},
                    name=f"smoothness-{args.task}-{args.obs}")
    return rec.id


def main(argv: list[str], prog: str) -> int:
    args = tyro.cli(SmoothnessArgs, args=argv, prog=prog)
    if args.background:
        job = submit_background(args, argv)
        print(f"submitted job {job!r} under {args.jobs_root}; follow it with 'fgo-studio jobs list --root {args.jobs_root}'")
        return 0
    if args.seeds:
        run_seeds(args)
    else:
        run_smoothness(args)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    raise SystemExit(main(sys.argv[1:], "fgo-studio experiment smoothness"))
