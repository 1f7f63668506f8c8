"""``fgo-studio grid``: tasks × methods × seeds under a named protocol, resumable, on local jobs or Ray.

Each cell (task, method spec, training seed; :mod:`trainers.experiments.cell`) generates or
reuses its dataset, trains or resumes, evaluates, and writes
``OUT/cells/<task>/<spec>/seed_<s>/results.json`` atomically. Running the same command again
skips every cell with a results file, resumes a half-trained one from its checkpoint and reuses
finished evaluations, so a killed grid picks up where it stopped. Cells that share a training
(``dp3``, ``dp3+lowpass4``, ``dp3+ensemble`` of one task and seed) run as one group.

Methods come from the method registry (any registered name, optionally ``+lowpass<f>`` or
``+ensemble``), tasks from the task registry, protocols from :mod:`trainers.experiments.protocols`.

Backends:

- ``local`` (default): one job of the job manager (``trainers.jobs.manager``, folders under
  ``OUT/jobs/``; ``fgo-studio jobs list --root OUT/jobs``) per group, ``--parallel`` at once;
- ``ray``: one Ray task per group (``num_cpus`` = ``--threads``, ``num_gpus`` =
  ``--gpus-per-cell``, retried ``--retries`` times); without ``--address`` a local Ray instance on
  the loopback interface only, with ``--address`` an existing cluster (the output folder must be
  on a file system every node shares). Ray is an optional extra (``pip install -e .[ray]``).

The tables (``OUT/tables.md``, :mod:`trainers.experiments.grid_tables`) are regenerated from
the cells' files after every run; ``--publish results/<name>`` copies the small JSON files
(``grid.json`` and every cell's ``results.json``) where ``fgo-studio results`` turns them into
``docs/results/<name>.md``.
"""

from __future__ import annotations

import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from fgo_studio.errors import ConfigError
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD
from fgo_studio.sim.tasks import DEFAULT_TASK, registered_tasks
from trainers.experiments.protocols import PAPER_SEEDS, registered_protocols

GRID_FILE = "grid.json"


@dataclass(frozen=True)
class GridArgs:
    """Run a grid of tasks × methods × seeds under a named protocol (resumable; local jobs or Ray)."""

    out: str = "runs/grid"
    """Grid folder: grid.json, data/, runs/, cells/, jobs/, tables.md."""
    protocol: registered_protocols() = "cpu"
    """Named protocol (trainers.experiments.protocols): paper, cpu, cpu-last or smoke."""
    tasks: tuple[registered_tasks(), ...] = (DEFAULT_TASK,)
    """Tasks from the task registry (fgo_studio.sim.tasks)."""
    methods: tuple[str, ...] = (DEFAULT_BASELINE, DEFAULT_METHOD)
    """Registered method names (fgo_studio.registry), each optionally with a post-hoc smoother:
    dp3+lowpass4, dp3+lowpass8, dp3+ensemble (a bare lowpass4 or ensemble wraps dp3). Table order; the first is the reference."""
    seeds: tuple[int, ...] = PAPER_SEEDS
    """Training seeds (the paper: 0 1 2)."""
    backend: Annotated[Literal["local", "ray"], tyro.conf.arg(aliases=("--executor",))] = "local"
    """Where cells run: local jobs (default) or Ray tasks (--executor ray is the same flag)."""
    address: str | None = None
    """--backend ray: address of an existing Ray cluster (default: start a local instance on 127.0.0.1)."""
    parallel: int = 2
    """Groups running at once (local backend; and the CPUs of a local Ray instance, times --threads)."""
    threads: int | None = 1
    """torch CPU threads per cell (and a Ray task's num_cpus)."""
    gpus_per_cell: float = 0.0
    """--backend ray: GPUs a cell asks Ray for (e.g. 1 with --device cuda)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    eval_batch: int = 1
    """Episodes evaluated at once (batched policy calls over parallel environments, trainers.evaluate.batched)."""
    retries: int = 1
    """--backend ray: retries of a failed cell (it resumes from its checkpoint; finished cells are never redone)."""
    tables_only: bool = False
    """Run nothing: regenerate OUT/tables.md from the cells present."""
    publish: str | None = None
    """Also copy grid.json and every cell's results.json into this folder (e.g. results/<name>) for 'fgo-studio results'."""

    def __post_init__(self) -> None:
        if not self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise ConfigError(f"--tasks must name at least one task, each once, got {self.tasks}")
        if self.methods:  # canonical spec names: a bare smoother "lowpass4" is "dp3+lowpass4"
            from trainers.experiments.cell import parse_method_spec

            object.__setattr__(self, "methods", tuple(parse_method_spec(m).name for m in self.methods))
        if not self.methods or len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"--methods must name at least one method, each once, got {self.methods}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"--seeds must name at least one seed, each once, got {self.seeds}")
        for k in ("parallel", "eval_batch"):
            if getattr(self, k) < 1:
                raise ConfigError(f"--{k.replace('_', '-')} must be >= 1, got {getattr(self, k)}")
        if self.retries < 0 or self.gpus_per_cell < 0:
            raise ConfigError(f"--retries and --gpus-per-cell must be >= 0, got {self.retries}, {self.gpus_per_cell}")
        if self.address and self.backend != "ray":
            raise ConfigError("--address names a Ray cluster; it needs --backend ray")


def plan_groups(args: GridArgs, code: str) -> list[dict[str, Any]]:
    """The groups to run, seed by seed (a stopped grid has whole seeds first), then task, then method."""
    from trainers.experiments.cell import parse_method_spec
    from trainers.experiments.protocols import get_protocol

    protocol = get_protocol(args.protocol)
    specs = [parse_method_spec(m) for m in args.methods]
    bases = list(dict.fromkeys(s.method for s in specs))
    groups = []
    for seed in args.seeds:
        for task in args.tasks:
            protocol.demos_for(task)
            for base in bases:
                groups.append({"out": str(Path(args.out).resolve()), "protocol": protocol.to_dict(), "task": task, "method": base,
                               "seed": int(seed), "specs": [s.name for s in specs if s.method == base], "device": args.device,
                               "threads": args.threads, "eval_batch": args.eval_batch, "code": code})
    return groups


def group_id(g: dict[str, Any]) -> str:
    return f"{g['task']}-{g['method']}-s{g['seed']}"


def _cells(groups: list[dict[str, Any]]) -> list[tuple[str, str, int]]:
    return [(g["task"], s, g["seed"]) for g in groups for s in g["specs"]]


def write_grid_file(args: GridArgs, out: Path, code: str) -> dict[str, Any]:
    """Write ``OUT/grid.json`` (protocol, tasks, methods, seeds); an existing one must have the same protocol."""
    from trainers.experiments.protocols import get_protocol
    from trainers.run_folder import read_json, write_json_atomic

    import json

    protocol = json.loads(json.dumps(get_protocol(args.protocol).to_dict()))  # tuples as JSON lists, as read back
    path = out / GRID_FILE
    old = read_json(path, "grid file") if path.exists() else {}
    if old and old.get("protocol_settings") != protocol:
        raise ConfigError(f"{path} was run under protocol {old.get('protocol')!r} with other settings; a grid folder holds one "
                          f"protocol: choose another --out")
    merged = lambda key, new: list(dict.fromkeys([*old.get(key, []), *new]))  # noqa: E731 - earlier cells stay listed
    doc = {"kind": "fgo-studio grid", "protocol": args.protocol, "protocol_settings": protocol, "tasks": merged("tasks", args.tasks),
           "methods": merged("methods", args.methods), "seeds": merged("seeds", [int(s) for s in args.seeds]),
           "code": code if not old else old.get("code", code), "backend": args.backend}
    write_json_atomic(path, doc)
    return doc


class Progress:
    """Cells done of the total, per cell and overall, with an ETA from this run's pace."""

    def __init__(self, out: Path, cells: list[tuple[str, str, int]]) -> None:
        from trainers.experiments.cell import cell_done

        self.out, self.cells, self.t0 = out, cells, time.monotonic()
        self.seen = {c for c in cells if cell_done(out, *c)}
        self.skipped = len(self.seen)
        print(f"[grid] {len(cells)} cells, {self.skipped} already done", flush=True)

    def update(self) -> None:
        from trainers.experiments.cell import cell_done, cell_path
        from trainers.run_folder import read_json

        for c in self.cells:
            if c not in self.seen and cell_done(self.out, *c):
                self.seen.add(c)
                r = read_json(cell_path(self.out, *c) / "results.json")
                new = len(self.seen) - self.skipped
                elapsed = time.monotonic() - self.t0
                left = len(self.cells) - len(self.seen)
                eta = f", ETA {elapsed / new * left / 60:.1f} min" if left else ""
                print(f"[grid] cell {c[0]} {c[1]} seed {c[2]}: success {100 * r['aggregate']['success_rate']['mean']:.1f} % "
                      f"(step {r['selected_step']}); {len(self.seen)}/{len(self.cells)} done, {elapsed / 60:.1f} min{eta}", flush=True)


def _log_tail(path: Path, n: int = 6) -> str:
    try:
        return " | ".join(path.read_text(errors="replace").strip().splitlines()[-n:])
    except OSError:
        return ""


def run_local(args: GridArgs, groups: list[dict[str, Any]], out: Path, progress: Progress) -> list[str]:
    """One job-manager job per group (``OUT/jobs/``), ``--parallel`` at once; returns the failures.

    A group whose job from an earlier command is still running (a grid driver killed while its
    jobs went on) is waited for, not started twice.
    """
    from trainers.experiments.cell import cell_done
    from trainers.jobs.manager import TERMINAL, JobManager
    from trainers.run_folder import write_json_atomic

    jm = JobManager(out / "jobs", max_concurrent=args.parallel)
    running_before = {r.id.rsplit("-", 1)[0]: r.id for r in jm.list() if r.state in ("running", "queued")}
    jobs: dict[str, dict[str, Any]] = {}
    for g in groups:
        gid = group_id(g)
        if all(cell_done(out, g["task"], s, g["seed"]) for s in g["specs"]):
            continue
        if gid in running_before:
            jobs[running_before[gid]] = g
            continue
        spec_path = out / "jobs" / "groups" / f"{gid}.json"
        write_json_atomic(spec_path, g)
        rec = jm.submit("command", {"argv": [sys.executable, "-m", "trainers.experiments.cell", str(spec_path)]},
                        name=f"{gid}-{secrets.token_hex(3)}", start=False)
        jobs[rec.id] = g
    failures: list[str] = []
    pending = set(jobs)
    while pending:
        for r in jm.tick():
            if r.id in pending and r.state in TERMINAL:
                pending.discard(r.id)
                if r.state != "finished":
                    failures.append(f"{group_id(jobs[r.id])}: job {r.id} {r.state}: {r.error} "
                                    f"({_log_tail(Path(r.run_dir) / 'worker.log')})")
                    print(f"[grid] FAILED {failures[-1]}", flush=True)
        progress.update()
        if pending:
            time.sleep(0.2)
    progress.update()
    return failures


def run_ray(args: GridArgs, groups: list[dict[str, Any]], out: Path, progress: Progress) -> list[str]:
    """One Ray task per group; a local instance on 127.0.0.1 unless ``--address``; returns the failures."""
    try:
        import ray
    except ImportError as e:
        raise ConfigError("--backend ray needs Ray: pip install 'fgo-studio[ray]' (or pip install ray)") from e
    from trainers.experiments.cell import cell_done, run_group

    cpus = max(1, int(args.threads or 1))
    kw: dict[str, Any] = {"include_dashboard": False, "ignore_reinit_error": True, "log_to_driver": False}
    if args.address:
        ray.init(address=args.address, **kw)
    else:
        # address="local": always a new instance, never a cluster another `ray start` left on this machine
        ray.init(address="local", num_cpus=args.parallel * cpus, num_gpus=1 if args.gpus_per_cell else 0, _node_ip_address="127.0.0.1",
                 object_store_memory=128 * 1024 ** 2, **kw)
    failures: list[str] = []
    try:
        task = ray.remote(num_cpus=cpus, num_gpus=args.gpus_per_cell, max_retries=args.retries, retry_exceptions=True)(run_group)
        refs = {task.remote(g): g for g in groups if not all(cell_done(out, g["task"], s, g["seed"]) for s in g["specs"])}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                g = refs.pop(ref)
                try:
                    ray.get(ref)
                except Exception as e:  # noqa: BLE001 - one failed cell must not stop the others
                    failures.append(f"{group_id(g)}: {type(e).__name__}: {str(e).strip().splitlines()[-1] if str(e).strip() else ''}")
                    print(f"[grid] FAILED {failures[-1]}", flush=True)
            progress.update()
    finally:
        ray.shutdown()
    progress.update()
    return failures


def publish(out: Path, dest: Path) -> list[Path]:
    """Copy ``grid.json`` and every cell's ``results.json`` from ``out`` into ``dest`` (same layout)."""
    from fgo_studio.atomic import atomic_write_bytes

    files = [out / GRID_FILE, *sorted((out / "cells").glob("*/*/seed_*/results.json"))]
    written = []
    for f in files:
        if f.is_file():
            atomic_write_bytes(dest / f.relative_to(out), f.read_bytes())
            written.append(dest / f.relative_to(out))
    return written


def run_grid(args: GridArgs) -> int:
    """Run (or resume) the grid, regenerate its tables; returns 0, or 1 when a cell failed."""
    from fgo_studio.atomic import atomic_write_text
    from trainers.experiments.cell import _code_version
    from trainers.experiments.grid_tables import grid_figures, grid_markdown, read_grid

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    failures: list[str] = []
    if not args.tables_only:
        code = _code_version()
        write_grid_file(args, out, code)
        groups = plan_groups(args, code)
        progress = Progress(out, _cells(groups))
        failures = (run_ray if args.backend == "ray" else run_local)(args, groups, out, progress)
    grid = read_grid(out)
    atomic_write_text(out / "tables.md", grid_markdown(grid, out.name))
    figures = grid_figures(grid, out) if grid.cells else []
    print(f"[grid] wrote {out / 'tables.md'}" + (f" and {len(figures)} figures" if figures else ""))
    if args.publish:
        dest = Path(args.publish)
        n = len(publish(out, dest))
        print(f"[grid] published {n} files to {dest}; run 'fgo-studio results' to regenerate docs/results/")
    if failures:
        print(f"[grid] {len(failures)} group(s) failed; run the same command again to resume them:", file=sys.stderr)
        for f in failures:
            print(f"  {f}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str], prog: str) -> int:
    args = tyro.cli(GridArgs, args=argv, prog=prog, description=GridArgs.__doc__)
    return run_grid(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:], "fgo-studio grid"))

