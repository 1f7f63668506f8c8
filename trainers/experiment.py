"""``fgo-studio experiment smoothness``: DP3 vs FGO (and a post-hoc low-pass) on noisy Lift demos.

Steps, each resumable (running the command again on the same ``--out`` continues):

1. generate ``--demos`` Lift demonstrations with the scripted expert and the human-likeness
   noise model (``fgo_studio.data.generate.generate_dataset``) into ``DIR/data/``;
2. train DP3 and FGO with the same preset, budget, batch and seed into ``DIR/runs/{dp3,fgo}``;
3. evaluate DP3, DP3 + low-pass (``f = --lowpass``) and FGO on the same ``--episodes`` seeds
   (latest checkpoint, EMA weights) into ``DIR/eval/``;
4. print the paper-style table (success rate, ATV, JerkRMS, latency; the obs mode that ran) and
   write it to ``DIR/results.md`` and ``DIR/results.json``.

The defaults are sized for a 2-core CPU with ``--obs lowdim`` (see the README for timings).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import tyro


@dataclass(frozen=True)
class SmoothnessArgs:
    """Train DP3 and FGO on noisy Lift demonstrations and compare success and smoothness."""

    out: str = "runs/smoothness"
    """Experiment folder (data/, runs/, eval/, results.md, results.json)."""
    obs: Literal["lowdim", "pointcloud"] = "lowdim"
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
    lowpass: int = 4
    """Cut-off of the post-hoc low-pass baseline applied to DP3's chunks."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = 1
    """torch CPU threads. 1 by default: on a 2-core CPU shared with the simulator (or with other
    processes) two threads were measured to be many times slower (oversubscription); None = torch's default."""
    max_steps: int | None = None
    """Cap on control steps per evaluation episode (default: the task's 200)."""
    parallel: int = 2
    """Processes for the two trainings and the three evaluations (each uses ``threads`` torch
    threads); 2 keeps both cores of a 2-core CPU busy. 1 runs everything in this process."""


def _phase(name: str, t0: float, timings: dict[str, float]) -> None:
    timings[name] = time.perf_counter() - t0
    print(f"[smoothness] {name}: {timings[name] / 60:.1f} min")


def _train_one(cfg) -> str:
    """Train one policy (top level so a spawned process can run it); returns latest.pt."""
    from trainers.train import train

    return str(train(cfg).latest)


def _eval_one(cfg) -> dict:
    from trainers.evaluate import run_eval

    return run_eval(cfg)


def _map(fn, items: list, parallel: int) -> list:
    """``[fn(x) for x in items]``, in up to ``parallel`` spawned processes."""
    if parallel <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(parallel, len(items)), mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(fn, items))


def run_smoothness(args: SmoothnessArgs) -> dict:
    """Run the whole experiment; returns the results dict also written to ``DIR/results.json``."""
    from fgo_studio.data.generate import generate_dataset
    from trainers.evaluate import EvalConfig, format_table, results_rows
    from trainers.run_folder import write_json_atomic
    from trainers.train_config import TrainConfig

    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    data = root / "data" / f"lift_{args.noise}_{args.obs}.zarr"
    gen = generate_dataset("lift", args.demos, noise=args.noise, seed=args.seed, out=data, obs_mode=args.obs, progress=True)
    _phase("generate", t0, timings)

    t0 = time.perf_counter()
    names = ("dp3", "fgo")
    cfgs = [TrainConfig(dataset=str(data), out=str(root / "runs" / name), policy=name, preset=args.preset, obs=args.obs,
                        steps=args.train_steps, batch_size=args.batch_size, seed=args.seed, device=args.device,
                        threads=args.threads, resume=True, ckpt_every=max(1, args.train_steps // 4),
                        val_every=max(1, args.train_steps // 10)) for name in names]
    ckpts = dict(zip(names, _map(_train_one, cfgs, args.parallel)))
    _phase("train dp3 + fgo", t0, timings)

    common = dict(episodes=args.episodes, seed=args.seed, device=args.device, threads=args.threads, max_steps=args.max_steps)
    t0 = time.perf_counter()
    # Every evaluation uses the same seeds seed..seed+episodes-1, so splitting them over processes
    # keeps the comparison paired.
    eval_cfgs = [
        EvalConfig(checkpoints=(ckpts["dp3"],), out=str(root / "eval" / "dp3.json"), **common),
        EvalConfig(checkpoints=(ckpts["fgo"],), out=str(root / "eval" / "fgo.json"), **common),
        EvalConfig(checkpoints=(ckpts["dp3"],), baseline=f"lowpass{args.lowpass}",
                   out=str(root / "eval" / f"dp3_lowpass{args.lowpass}.json"), **common),
    ]
    e_dp3, e_fgo, e_low = _map(_eval_one, eval_cfgs, args.parallel)
    evals = {"dp3": e_dp3, "fgo": e_fgo, "lowpass": e_low}
    _phase("eval dp3, fgo, dp3 + low-pass", t0, timings)

    by = {"dp3": e_dp3["checkpoints"][0], "fgo": e_fgo["checkpoints"][0]}
    rows = [results_rows(e_dp3, "DP3")[0],
            results_rows(e_low, f"DP3 + low-pass (f={args.lowpass})")[0],
            results_rows(e_fgo, "FGO")[0]]
    j_dp3 = by["dp3"]["aggregate"]["jerk_rms"]["mean"]
    j_fgo = by["fgo"]["aggregate"]["jerk_rms"]["mean"]
    jerk_change = 100.0 * (j_fgo - j_dp3) / j_dp3 if j_dp3 else float("nan")
    header = (f"Lift, obs **{args.obs}**, {args.demos} demonstrations (noise: {args.noise}), {args.train_steps} training steps "
              f"per policy (preset {args.preset}, batch {args.batch_size}, seed {args.seed}), {args.episodes} evaluation "
              f"episodes on the same seeds {args.seed}..{args.seed + args.episodes - 1}, latest checkpoint (EMA).")
    table = format_table(rows)
    md = "\n".join([
        "# Smoothness experiment", "", header, "", table, "",
        f"FGO vs DP3 JerkRMS: {jerk_change:+.1f}% (paper, Can: −20%).",
        "ATV in action units per control step over the first 32 executed commands; JerkRMS in rad/s³ from the "
        "joint positions over the first 32 control steps (Δt = 1/20 s); latency in ms per chunk inference.",
        "", "Phase times (min): " + ", ".join(f"{k} {v / 60:.1f}" for k, v in timings.items()), "",
    ])
    results = {"args": asdict(args), "dataset": gen, "checkpoints": ckpts, "rows": rows, "jerk_change_percent": jerk_change,
               "timings_s": timings, "evaluations": {k: v for k, v in evals.items()}}
    write_json_atomic(root / "results.json", results)
    tmp = root / ".results.md.tmp"
    tmp.write_text(md)
    tmp.replace(root / "results.md")
    print(header)
    print(table)
    print(f"FGO vs DP3 JerkRMS: {jerk_change:+.1f}%")
    print(f"wrote {root / 'results.md'} and {root / 'results.json'}")
    return results


def main(argv: list[str], prog: str) -> int:
    args = tyro.cli(SmoothnessArgs, args=argv, prog=prog)
    run_smoothness(args)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    raise SystemExit(main(sys.argv[1:], "fgo-studio experiment smoothness"))
