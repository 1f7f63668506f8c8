"""CLI commands of the trainers: ``fgo-studio train | eval | jobs list | jobs cancel``.

Each is ``xxx_main(argv, prog) -> int``; heavy modules are imported inside the function. Bad
input raises an :class:`fgo_studio.errors.FGOStudioError`, which the front door prints as one
line (exit code 2).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
import tyro

from trainers.train.config import TrainConfig


def train_main(argv: list[str], prog: str) -> int:
    """Train a policy of any registered method; under ``torchrun`` it trains with DistributedDataParallel."""
    cfg = tyro.cli(TrainConfig, args=argv, prog=prog, description="Train a policy of any registered method (fgo_studio.registry) into a run folder.")
    from trainers.cancel import CancelToken
    from trainers.train.loop import train

    token = CancelToken().install()  # SIGTERM: finish the step, checkpoint, exit 0
    res = train(cfg, cancel=token)
    if res.status == "cancelled":
        print(f"cancelled at step {res.step}; resume with --resume (latest: {res.latest})", file=sys.stderr)
    elif res.latest is not None:
        print(f"trained {res.step} steps; latest checkpoint: {res.latest}")
    return 0


def eval_main(argv: list[str], prog: str) -> int:
    """``fgo-studio eval CKPT [CKPT ...]``: success, ATV, JerkRMS and latency per checkpoint."""
    from trainers.evaluate.runner import EvalConfig, print_results_table, run_eval

    cfg = tyro.cli(EvalConfig, args=argv, prog=prog)
    from fgo_studio.cpu import ThreadBudget

    # a fair share of the cores beside the other fgo-studio processes (unless --threads is given)
    ThreadBudget(cfg.threads, label="eval").apply()
    results = run_eval(cfg)
    print_results_table(results)
    print(f"wrote {cfg.out}")
    return 0


@dataclass(frozen=True)
class JobsListArgs:
    """List background jobs found in their run folders."""

    root: str = "runs"
    """Folder holding one sub-folder per job."""


def jobs_list_main(argv: list[str], prog: str) -> int:
    args = tyro.cli(JobsListArgs, args=argv, prog=prog)
    import time

    from trainers.jobs.manager import JobManager

    jm = JobManager(args.root)
    jobs = jm.list()
    if not jobs:
        print(f"no jobs under {args.root}")
        return 0
    print(f"{'id':<36} {'kind':<8} {'state':<10} {'pid':>7} {'created':<19} progress")
    for j in jobs:
        p = jm.progress(j.id)
        prog_s = "" if p is None else f"step {p.get('step')}" + (f" loss {p['loss']:.4f}" if "loss" in p else "")
        created = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(j.created))
        print(f"{j.id:<36} {j.kind:<8} {j.state:<10} {j.pid or '':>7} {created:<19} {prog_s}")
        if j.error:
            print(f"    error: {j.error}")
    return 0


@dataclass(frozen=True)
class JobsCancelArgs:
    """Cancel a job: a running one checkpoints and exits, a queued one never starts."""

    job_id: tyro.conf.Positional[str]
    root: str = "runs"
    wait: float = 0.0
    """Seconds to wait for the job to end (0 = return at once)."""


def jobs_cancel_main(argv: list[str], prog: str) -> int:
    args = tyro.cli(JobsCancelArgs, args=argv, prog=prog)
    from trainers.jobs.manager import JobManager

    jm = JobManager(args.root)
    rec = jm.cancel(args.job_id)
    if args.wait > 0:
        rec = jm.wait(args.job_id, timeout=args.wait)
    print(f"{rec.id}: {rec.state}" + (" (SIGTERM sent)" if rec.state == "running" else ""))
    return 0
