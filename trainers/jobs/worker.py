"""The process that runs one background job: ``python -m trainers.jobs.worker RUN_DIR``.

It reads ``RUN_DIR/spec.json`` (``{"kind": ..., ...}``), runs the job, and writes its final
state to ``RUN_DIR/status.json`` (``finished``, ``cancelled`` or ``failed`` with the error).
SIGTERM sets a :class:`trainers.cancel.CancelToken`: training finishes its current step,
checkpoints and returns; the worker then exits 0 with status ``cancelled``.

Spec per kind:

- ``train``:   ``{"config": TrainConfig fields, "nproc": 1}`` (``out`` is forced to RUN_DIR;
  ``nproc > 1`` runs it under torchrun with DDP);
- ``eval``:    ``{"config": EvalConfig fields}``;
- ``render``:  ``{"argv": [...]}`` for ``fgo-studio dataset render``;
- ``generate``: ``{"config": generate_dataset keyword arguments}`` (``task``, ``episodes``,
  ``noise``, ``seed``, ``out``, ``obs_mode``, ...); it logs ``progress`` events (episodes saved of
  ``episodes``) and resumes an existing ``out``;
- ``command``: ``{"argv": [...], "env": {...}}``, any program; it gets ``FGO_RUN_DIR`` in its
  environment and SIGTERM is forwarded to it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import traceback
from typing import Any

from trainers.cancel import CancelToken, JobCancelled
from trainers.run_folder import EventLog, RunFolder, read_json, write_json_atomic


def _run_command(spec: dict[str, Any], run: RunFolder, token: CancelToken) -> str:
    argv = spec.get("argv")
    if not isinstance(argv, list) or not argv:
        raise ValueError(f"a 'command' job needs a non-empty 'argv' list, got {argv!r}")
    env = {**os.environ, **{str(k): str(v) for k, v in spec.get("env", {}).items()}, "FGO_RUN_DIR": str(run.root)}
    proc = subprocess.Popen([str(a) for a in argv], env=env, cwd=spec.get("cwd"))
    forwarded = False
    while proc.poll() is None:
        if token.cancelled and not forwarded:
            proc.send_signal(signal.SIGTERM)
            forwarded = True
        time.sleep(0.05)
    if token.cancelled and proc.returncode in (0, -signal.SIGTERM):
        return "cancelled"
    if proc.returncode != 0:
        raise RuntimeError(f"command {argv[0]!r} exited with code {proc.returncode}")
    return "finished"


def _run_torchrun(spec: dict[str, Any], run: RunFolder, token: CancelToken) -> str:
    """A train job over ``spec["nproc"]`` processes: ``torchrun -m trainers.train.entry``."""
    import socket

    from trainers.run_folder import read_events
    from trainers.train.config import TrainConfig

    cfg = TrainConfig.from_dict({**spec.get("config", {}), "out": str(run.root)})  # validates
    cfg_path = run.root / "train_config.json"
    write_json_atomic(cfg_path, cfg.to_dict())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    argv = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={int(spec['nproc'])}",
            "--master_addr=127.0.0.1", f"--master_port={port}", "-m", "trainers.train.entry", str(cfg_path)]
    try:
        _run_command({"argv": argv, "env": spec.get("env", {})}, run, token)
    except RuntimeError:
        if not token.cancelled:
            raise
    # torchrun's own exit code after a forwarded SIGTERM is not 0; rank 0's last status decides
    states = [e.get("state") for e in read_events(run.events, "status") if e.get("step", -1) >= 0]
    if states and states[-1] in ("finished", "cancelled"):
        return states[-1]
    raise RuntimeError(f"torchrun ended without a final training status (last: {states[-1:] or 'none'})")


def _committed_episodes(dataset: str | os.PathLike) -> int | None:
    """Episodes committed in a dataset being written (its root ``.zattrs``), or ``None`` before it exists."""
    try:
        return int(read_json(os.path.join(os.fspath(dataset), ".zattrs"), "dataset attributes").get("n_episodes", 0))
    except Exception:  # noqa: BLE001 - not created yet, or being replaced this instant
        return None


def _run_generate(spec: dict[str, Any], run: RunFolder, token: CancelToken, poll_s: float = 0.5) -> str:
    """A ``generate`` job: scripted demonstrations into ``config["out"]``, with per-episode progress events."""
    import threading

    from fgo_studio.data.generate import generate_dataset

    cfg = dict(spec.get("config", {}))
    if not cfg.get("out") or "task" not in cfg or int(cfg.get("episodes", 0)) < 1:
        raise ValueError(f"a 'generate' job needs config 'task', 'out' and 'episodes' >= 1, got {cfg!r}")
    total = int(cfg["episodes"])
    log = EventLog(run.events)
    stop = threading.Event()

    def watch() -> None:  # the store commits each episode atomically; its count is the progress
        last = None
        while not stop.wait(poll_s):
            n = _committed_episodes(cfg["out"])
            if n is not None and n != last:
                log.write("progress", n, total=total, progress=min(1.0, n / total), unit="episodes")
                last = n

    watcher = threading.Thread(target=watch, name="generate-progress", daemon=True)
    watcher.start()
    token.raise_on_signal = True  # generate_dataset has no cancel checks; each append is atomic
    try:
        res = generate_dataset(progress=False, **cfg)
    except JobCancelled:
        return "cancelled"
    finally:
        stop.set()
        watcher.join()
    log.write("progress", res["n_episodes"], total=total, progress=1.0, unit="episodes", result=res)
    return "finished"


def run_job(run_dir: str | os.PathLike, token: CancelToken) -> str:
    """Run the job in ``run_dir``; returns ``"finished"`` or ``"cancelled"`` (raises on failure)."""
    run = RunFolder(run_dir)
    spec = read_json(run.root / "spec.json", "job spec")
    kind = spec.get("kind")
    if kind == "command":
        return _run_command(spec, run, token)
    if kind == "train" and int(spec.get("nproc", 1)) > 1:
        return _run_torchrun(spec, run, token)
    if kind == "train":
        from trainers.train.loop import TrainConfig, train

        cfg = TrainConfig.from_dict({**spec.get("config", {}), "out": str(run.root)})
        status = train(cfg, cancel=token).status
        return "cancelled" if status == "cancelled" else "finished"
    if kind == "eval":
        from fgo_studio.cpu import ThreadBudget
        from trainers.evaluate.runner import EvalConfig, run_eval

        cfg = EvalConfig.from_dict(spec.get("config", {}))
        ThreadBudget(cfg.threads, label=f"eval job {run.root.name}").apply()
        run_eval(cfg, cancel=token, run_dir=run.root)
        return "cancelled" if token.cancelled else "finished"
    if kind == "generate":
        return _run_generate(spec, run, token)
    if kind == "render":
        from fgo_studio.data.commands import render_main

        token.raise_on_signal = True
        try:
            rc = render_main([str(a) for a in spec.get("argv", [])], prog="fgo-studio dataset render")
        except JobCancelled:
            return "cancelled"
        if rc:
            raise RuntimeError(f"dataset render exited with code {rc}")
        return "finished"
    raise ValueError(f"unknown job kind {kind!r}; expected train, eval, render, generate or command")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print("usage: python -m trainers.jobs.worker RUN_DIR", file=sys.stderr)
        return 2
    run = RunFolder(argv[0])
    token = CancelToken().install((signal.SIGTERM, signal.SIGINT))
    status_path = run.root / "status.json"
    write_json_atomic(status_path, {"state": "running", "pid": os.getpid(), "started": time.time()})
    from trainers.run_folder import RunFolderLocked

    log = EventLog(run.events)
    locked = False
    try:
        state = run_job(run.root, token)
        error = None
    except JobCancelled:
        state, error = "cancelled", None
    except RunFolderLocked as e:  # another process writes this run: its events.jsonl is not ours to append to
        state, error, locked = "failed", f"{type(e).__name__}: {e}", True
    except BaseException as e:  # noqa: BLE001 - every failure must end up in status.json
        traceback.print_exc()
        state, error = "failed", f"{type(e).__name__}: {e}"
    try:  # a train job logs its own final status (with its step); others get it here (step -1)
        kind = read_json(run.root / "spec.json", "job spec").get("kind")
        if (kind != "train" or state == "failed") and not locked:
            log.write("status", -1, state=state, error=error)
    except Exception:  # noqa: BLE001
        pass
    rc = 0 if state in ("finished", "cancelled") else 1
    write_json_atomic(status_path, {"state": state, "error": error, "returncode": rc, "ended": time.time(), "pid": os.getpid()})
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
