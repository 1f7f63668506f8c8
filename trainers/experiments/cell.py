"""One unit of ``fgo-studio grid``: a training and the cells that evaluate it.

A *cell* is (task, method spec, training seed) under a protocol
(:mod:`trainers.experiments.protocols`). A method spec is a registered method name
(``fgo_studio.registry``), optionally with a post-hoc smoother of
``trainers.evaluate.baselines``: ``dp3``, ``dp3+lowpass4``, ``dp3+ensemble``. Cells with the same
task, base method and seed share one training, so they run as one *group*
(:func:`run_group`), in that order:

1. generate-or-reuse the task's demonstrations into ``OUT/data/`` under an exclusive ``flock``
   (two groups of one task never write one dataset; the second finds it complete);
2. train-or-resume the base method into ``OUT/runs/<task>/<method>/seed_<s>/`` (``resume=True``: a
   half-trained run continues from ``latest.pt``; a finished one is not touched), with a
   checkpoint at each of :func:`trainers.experiments.protocols.eval_steps`;
3. per cell without a ``results.json``: evaluate each of those checkpoints on the same episode
   seeds ``s .. s + episodes − 1`` (``OUT/cells/<task>/<spec>/seed_<s>/evals/step_XXXXXXX.json``,
   kept and reused when a resumed group finds them), pick the reported one (protocol ``select``),
   and write the cell's ``results.json`` atomically (:data:`CELL_KIND`).

``python -m trainers.experiments.cell GROUP.json`` runs one group from its JSON description (what
the local backend's jobs run); the Ray backend calls :func:`run_group` in a Ray worker.
"""

from __future__ import annotations

import fcntl
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fgo_studio.errors import ConfigError

CELL_KIND = "fgo-studio grid cell"
"""``kind`` of a cell's results.json."""
CELL_VERSION = 1


@dataclass(frozen=True)
class MethodSpec:
    """A registered method, optionally wrapped by a post-hoc smoother (``baseline``)."""

    method: str
    baseline: str = "none"

    @property
    def name(self) -> str:
        """``method`` or ``method+baseline``: the cell's folder name and table key."""
        return self.method if self.baseline == "none" else f"{self.method}+{self.baseline}"

    @property
    def label(self) -> str:
        """Table label, as ``fgo-studio experiment smoothness`` writes it."""
        from fgo_studio.registry import method_label

        base = method_label(self.method)
        if self.baseline == "none":
            return base
        if self.baseline == "ensemble":
            return f"{base} + temporal ensemble"
        return f"{base} + low-pass (f={self.baseline[len('lowpass'):]})"


def parse_method_spec(text: str) -> MethodSpec:
    """``"dp3"`` / ``"dp3+lowpass4"`` → :class:`MethodSpec`; the method must be registered and the
    smoother one of ``trainers.evaluate.baselines`` (``ensemble`` or ``lowpass<f>``). A bare
    smoother (``"lowpass4"``, ``"ensemble"``) wraps the registry's baseline: ``dp3+lowpass4``."""
    from fgo_studio.registry import DEFAULT_BASELINE, get_method, method_names

    method, plus, baseline = str(text).partition("+")
    if not plus and method not in method_names() and (method == "ensemble" or method.startswith("lowpass")):
        method, plus, baseline = DEFAULT_BASELINE, "+", method
    if plus and not baseline:
        raise ConfigError(f"method spec {text!r}: expected METHOD or METHOD+SMOOTHER (e.g. dp3+lowpass4, dp3+ensemble)")
    get_method(method)  # ConfigError naming the registered methods
    baseline = baseline or "none"
    if baseline != "none":
        from trainers.evaluate.baselines import check_baseline

        check_baseline(baseline)
    return MethodSpec(method, baseline)


# ----------------------------------------------------------------------------------------------
# the folders of one grid


def dataset_path(out: Path, task: str, protocol: Any, seed: int) -> Path:
    data_seed = seed if protocol.data_seed is None else protocol.data_seed
    return out / "data" / f"{task}_{protocol.obs}{'_moving' if getattr(protocol, 'drop_static', False) else ''}_{protocol.noise}_{protocol.demos_for(task)}demos_seed{data_seed}.zarr"


def run_path(out: Path, task: str, method: str, seed: int) -> Path:
    return out / "runs" / task / method / f"seed_{seed}"


def cell_path(out: Path, task: str, spec: str, seed: int) -> Path:
    return out / "cells" / task / spec / f"seed_{seed}"


def cell_done(out: Path, task: str, spec: str, seed: int) -> bool:
    """A cell is done when its results.json exists (it is written atomically, last)."""
    return (cell_path(out, task, spec, seed) / "results.json").is_file()


class FileLock:
    """An exclusive ``flock`` on ``path`` (created), held inside ``with``; waits for the holder."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> "FileLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "a")
        fcntl.flock(self._f, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc: Any) -> None:
        fcntl.flock(self._f, fcntl.LOCK_UN)
        self._f.close()


# ----------------------------------------------------------------------------------------------
# one group


def _read_wall(path: Path) -> dict[str, float]:
    from trainers.run_folder import read_json

    try:
        d = read_json(path)
        return {k: float(v) for k, v in d.items()} if isinstance(d, dict) else {}
    except Exception:  # noqa: BLE001 - a missing or damaged side file only loses the time
        return {}


def _add_wall(path: Path, key: str, seconds: float) -> None:
    """Add ``seconds`` to ``key`` of the JSON side file ``path`` (the time of every attempt adds up)."""
    from trainers.run_folder import write_json_atomic

    wall = _read_wall(path)
    wall[key] = wall.get(key, 0.0) + float(seconds)
    write_json_atomic(path, wall)


def _training_finished(run: Path, steps: int) -> bool:
    """The run's last status says it finished at ``steps`` (then train is not started again)."""
    from trainers.run_folder import read_events

    ev = run / "events.jsonl"
    if not ev.exists() or not (run / "checkpoints" / "latest.pt").exists():
        return False
    st = [e for e in read_events(ev, "status") if e.get("state") in ("finished", "cancelled", "stopped", "resumed", "started")]
    return bool(st) and st[-1].get("state") == "finished" and int(st[-1].get("step", -1)) >= steps


def _batches_per_epoch(dataset: Path, obs: str, batch_size: int, seed: int) -> int:
    """Batches in one epoch of the training split, as the training loop cuts it (``epochs`` protocols)."""
    from types import SimpleNamespace

    from fgo_studio.data.store import ReplayStore
    from fgo_studio.data.windows import WindowDataset, dataset_splits
    from trainers.train.config import TrainConfig
    from trainers.train.data_order import BatchOrder
    from trainers.train.loop import select_obs_keys

    d = TrainConfig()
    store = ReplayStore.open(str(dataset), mode="r")
    train_eps, _ = dataset_splits(store, d.val_ratio, seed)
    keys = select_obs_keys(store.keys(), SimpleNamespace(obs_keys=None, obs=obs))
    n = len(WindowDataset(store, keys, episodes=train_eps, horizon=d.horizon, n_obs_steps=d.n_obs_steps,
                          n_action_steps=d.n_action_steps))
    return BatchOrder(n, batch_size, seed).batches_per_epoch


def _train_config(dataset: Path, run: Path, method: str, steps: int, evals: int, seed: int, protocol: Any,
                  device: str = "auto", threads: int | None = 1) -> Any:
    from trainers.experiments.protocols import eval_steps
    from trainers.train.config import TrainConfig

    first = eval_steps(steps, evals)[0]
    kw = {}
    if protocol.down_dims is not None:
        kw["down_dims"] = tuple(protocol.down_dims)
    if protocol.num_inference_steps is not None:
        kw["num_inference_steps"] = int(protocol.num_inference_steps)
    return TrainConfig(dataset=str(dataset), out=str(run), policy=method, preset=protocol.preset, obs=protocol.obs,
                       steps=steps, batch_size=protocol.batch_size, seed=seed, device=device, threads=threads, resume=True,
                       ckpt_every=first, val_every=max(1, steps // protocol.val_every_fraction), log_every=max(1, steps // 50), **kw)


def _select(evals: list[dict[str, Any]], rule: str) -> dict[str, Any]:
    """The reported evaluation: the last, or the best success (ties: the later step)."""
    if rule == "last":
        return evals[-1]
    return max(evals, key=lambda e: (e["aggregate"]["success_rate"]["mean"], e["step"]))


def _code_version() -> str:
    """``git describe --always --dirty`` of the checkout this code runs from, or ``unknown``."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_group(group: dict[str, Any]) -> dict[str, Any]:
    """Run one group (see the module docstring); returns ``{"cells": {spec: "done" | "skipped"}, ...}``.

    ``group``: ``{"out", "protocol" (Protocol fields), "task", "method", "seed", "specs" [names],
    "device", "threads", "eval_batch", "code"}``; every cell's results.json is written
    atomically, so a kill at any moment leaves each cell either done or not started.
    """
    from trainers.experiments.protocols import Protocol, eval_steps
    from trainers.experiments.smoothness import _finished_eval
    from trainers.run_folder import read_events, write_json_atomic

    out = Path(group["out"])
    protocol = Protocol(**{k: tuple(v) if isinstance(v, list) else v for k, v in group["protocol"].items()})
    task, method, seed = group["task"], group["method"], int(group["seed"])
    specs = [parse_method_spec(s) for s in group["specs"]]
    if any(s.method != method for s in specs):
        raise ConfigError(f"every spec of a group must wrap {method!r}, got {[s.name for s in specs]}")
    todo = [s for s in specs if not cell_done(out, task, s.name, seed)]
    status = {s.name: "skipped" for s in specs}
    if not todo:
        return {"cells": status}
    device, threads = group.get("device", "auto"), group.get("threads", 1)
    if threads:
        import torch

        torch.set_num_threads(int(threads))
    host = socket.gethostname()

    # 1. the dataset, shared by every group of this task
    data = dataset_path(out, task, protocol, seed)
    data_seed = seed if protocol.data_seed is None else protocol.data_seed
    t0 = time.perf_counter()
    with FileLock(data.with_suffix(".lock")):
        from fgo_studio.data.generate import generate_dataset

        gen = generate_dataset(task, protocol.demos_for(task), noise=protocol.noise, seed=data_seed, out=data,
                               obs_mode=protocol.obs, progress=False, drop_static=protocol.drop_static or None)
        if gen["new_episodes"]:
            _add_wall(data.with_suffix(".wall.json"), "generate_s", time.perf_counter() - t0)

    # 2. the training, shared by the cells of this group
    run = run_path(out, task, method, seed)
    steps = protocol.train_steps(_batches_per_epoch(data, protocol.obs, protocol.batch_size, seed) if protocol.epochs else 1)
    cfg = _train_config(data, run, method, steps, protocol.evals, seed, protocol, device, threads)
    if not _training_finished(run, steps):
        from trainers.train.loop import train

        t0 = time.perf_counter()
        res = train(cfg, progress=False)
        _add_wall(run / "grid_wall.json", "train_s", time.perf_counter() - t0)
        if res.status != "finished":
            raise RuntimeError(f"training {run} ended {res.status} at step {res.step} of {steps}")
    val = [(int(e["step"]), float(e["val_loss"])) for e in read_events(run / "events.jsonl", "val")]

    # 3. each cell: the periodic checkpoints on the same episode seeds, then its results.json
    from trainers.evaluate.runner import EvalConfig, run_eval
    from trainers.run_folder import RunFolder

    for spec in todo:
        cdir = cell_path(out, task, spec.name, seed)
        evals = []
        for step in eval_steps(steps, protocol.evals):
            ck = RunFolder(run).step_checkpoint(step)
            if not ck.exists():
                raise ConfigError(f"{ck}: expected the checkpoint of step {step} (the protocol evaluates every "
                                  f"{eval_steps(steps, protocol.evals)}); the run folder was trained otherwise")
            ecfg = EvalConfig(checkpoints=(str(ck),), episodes=protocol.episodes, seed=seed, baseline=spec.baseline,
                              out=str(cdir / "evals" / f"step_{step:07d}.json"), task=task, device=device, threads=threads,
                              max_steps=protocol.max_steps, success_hold=protocol.success_hold, **({"batch_envs": int(group["eval_batch"])}
                                                               if int(group.get("eval_batch", 1)) > 1 else {}))
            r = _finished_eval(Path(ecfg.out), ecfg)
            if r is None:
                t0 = time.perf_counter()
                r = run_eval(ecfg, progress=False)
                _add_wall(cdir / "evals" / "wall.json", f"step_{step:07d}", time.perf_counter() - t0)
            c = r["checkpoints"][0]
            evals.append({"step": step, "checkpoint": str(ck), "aggregate": c["aggregate"], "episodes": c["episodes"]})
        chosen = _select(evals, protocol.select)
        eval_wall = _read_wall(cdir / "evals" / "wall.json")
        results = {
            "kind": CELL_KIND, "version": CELL_VERSION, "task": task, "method": spec.name, "base_method": method,
            "baseline": spec.baseline, "label": spec.label, "seed": seed, "protocol": protocol.name,
            "protocol_settings": protocol.to_dict(), "code": group.get("code") or _code_version(), "host": host,
            "demos": protocol.demos_for(task), "data_seed": data_seed, "train_steps": steps, "dataset": str(data), "run": str(run),
            "episode_seeds": list(range(seed, seed + protocol.episodes)), "eval_batch": int(group.get("eval_batch", 1)),
            "evals": [{k: e[k] for k in ("step", "checkpoint", "aggregate")} for e in evals],
            "selected_step": chosen["step"], "aggregate": chosen["aggregate"], "episodes": chosen["episodes"],
            "val_loss": val,
            "wall_s": {"generate": _read_wall(data.with_suffix(".wall.json")).get("generate_s", 0.0),
                       "train": _read_wall(run / "grid_wall.json").get("train_s", 0.0),
                       "eval": sum(eval_wall.values())},
        }
        write_json_atomic(cdir / "results.json", results)
        status[spec.name] = "done"
    return {"cells": status}


def main(argv: list[str] | None = None) -> int:
    """``python -m trainers.experiments.cell GROUP.json``: run one group (the local backend's job)."""
    from trainers.run_folder import read_json

    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print("usage: python -m trainers.experiments.cell GROUP.json", file=sys.stderr)
        return 2
    group = read_json(argv[0], "grid group")
    marker = Path(argv[0]).with_suffix(".pid")
    marker.write_text(str(os.getpid()))  # the test kills this process mid-way
    res = run_group(group)
    print(f"[grid] {group['task']} {group['method']} seed {group['seed']}: {res['cells']}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
