"""Background jobs: one process per job, found again from their run folders.

The studio and the CLI both use :class:`JobManager`. A job is a run folder under the manager's
root holding:

- ``spec.json``   what to run: ``{"kind": "train"|"eval"|"render"|"generate"|"command", ...}``;
- ``job.json``    the manager's record: id, kind, state, pid, created/started/ended times;
- ``status.json`` written only by the worker (``trainers.jobs.worker``): its final state, so the
  manager and the worker never write the same file;
- ``events.jsonl`` progress, read with :class:`trainers.run_folder.EventReader`;
- ``worker.log``  the worker's stdout and stderr.

States: ``queued → running → finished | failed | cancelled`` (a queued job may also be
cancelled). At most ``max_concurrent`` jobs run at once; :meth:`JobManager.tick` starts queued
jobs when a slot frees and marks a running job whose process died without a final status as
``failed``. A train job whose run folder another process is writing (it holds ``RUN/.lock``,
:class:`trainers.run_folder.RunLock`) is not started: it turns ``failed`` with that one line as
its ``error``. Train and eval workers take a fair share of the cores as torch threads, counting the
other jobs and fgo-studio commands running (:mod:`fgo_studio.cpu`). Cancel sends SIGTERM; the worker finishes its current step, checkpoints and exits 0
with status ``cancelled``.
"""

from __future__ import annotations

import os
import re
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from fgo_studio.errors import ConfigError, FGOStudioError
from trainers.run_folder import EventReader, RunFolder, lock_holder, read_json, write_json_atomic

JOB_KINDS = ("train", "eval", "render", "generate", "command")
STATES = ("queued", "running", "finished", "failed", "cancelled")
TERMINAL = ("finished", "failed", "cancelled")
THREADED_KINDS = ("train", "eval")
"""Job kinds whose worker runs torch itself and so claims a share of the cores (fgo_studio.cpu)."""


class JobError(FGOStudioError):
    """A job id is unknown, or a job folder is malformed."""


@dataclass
class JobRecord:
    """The content of ``job.json``."""

    id: str
    kind: str
    state: str = "queued"
    created: float = field(default_factory=time.time)
    started: float | None = None
    ended: float | None = None
    pid: int | None = None
    returncode: int | None = None
    error: str | None = None
    run_dir: str = ""
    cancel_requested: float | None = None
    """When :meth:`JobManager.cancel` sent SIGTERM (so a worker killed by it counts as cancelled)."""

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "JobRecord":
        known = {k: d[k] for k in JobRecord.__dataclass_fields__ if k in d}
        if "id" not in known or "kind" not in known:
            raise JobError(f"job.json must hold 'id' and 'kind', found keys {sorted(d)}")
        return JobRecord(**known)


def _pid_alive(pid: int | None) -> bool:
    """True when ``pid`` is a live (not zombie) ``trainers.jobs.worker`` process."""
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # reap our own exited child, if it is one
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done == pid:
            return False
    except ChildProcessError:
        pass
    proc = Path(f"/proc/{pid}")
    if proc.exists():
        try:
            stat = (proc / "stat").read_text()
            if stat.rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                return False
            cmd = (proc / "cmdline").read_bytes()
            return b"trainers.jobs.worker" in cmd  # guards against a reused pid
        except OSError:
            return False
    return True


class JobManager:
    """Submits, starts, watches and cancels jobs kept as run folders under ``root``.

    Args:
        root: folder holding one sub-folder per job (created if missing).
        max_concurrent: jobs allowed to run at once (1 on a CPU machine).
        python: interpreter for the worker processes (default: this one).
    """

    def __init__(self, root: str | os.PathLike = "runs", max_concurrent: int = 1, python: str | None = None) -> None:
        if max_concurrent < 1:
            raise ConfigError(f"max_concurrent must be >= 1, got {max_concurrent=}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.max_concurrent = max_concurrent
        self.python = python or sys.executable
        self._procs: dict[str, subprocess.Popen] = {}
        self._readers: dict[str, EventReader] = {}

    # -- records ---------------------------------------------------------------------------
    def _dir(self, job_id: str) -> Path:
        return self.root / job_id

    def get(self, job_id: str) -> JobRecord:
        path = RunFolder(self._dir(job_id)).job
        if not path.exists():
            raise JobError(f"no job {job_id!r} under {self.root}; known: {[j.id for j in self.list(refresh=False)]}")
        return JobRecord.from_dict(read_json(path, "job record"))

    def _save(self, rec: JobRecord) -> None:
        write_json_atomic(RunFolder(rec.run_dir).job, asdict(rec))

    def list(self, refresh: bool = True) -> list[JobRecord]:
        """All jobs under ``root``, oldest first (``refresh`` runs :meth:`tick` first)."""
        if refresh:
            self.tick()
        recs = []
        for p in sorted(self.root.iterdir()) if self.root.exists() else []:
            if (p / "job.json").exists():
                try:
                    recs.append(JobRecord.from_dict(read_json(p / "job.json", "job record")))
                except FGOStudioError:
                    continue
        return sorted(recs, key=lambda r: (r.created, r.id))

    # -- lifecycle -------------------------------------------------------------------------
    def submit(self, kind: str, spec: dict[str, Any], name: str | None = None, start: bool = True) -> JobRecord:
        """Create a job folder with ``spec.json`` and a queued ``job.json``; start it if a slot is free.

        ``spec`` is what the worker runs (see ``trainers.jobs.worker``); ``kind`` is stored in it.
        """
        if kind not in JOB_KINDS:
            raise ConfigError(f"unknown job kind {kind!r}; expected one of {JOB_KINDS}")
        job_id = name or f"{time.strftime('%Y%m%d-%H%M%S')}-{kind}-{secrets.token_hex(2)}"
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", job_id):
            raise ConfigError(f"job name must be letters, digits, '.', '_' or '-' (a folder name), got {job_id!r}")
        run = RunFolder(self._dir(job_id))
        if run.job.exists():
            raise JobError(f"job {job_id!r} already exists in {run.root}; pick another name")
        run.make()
        write_json_atomic(run.root / "spec.json", {**spec, "kind": kind})
        rec = JobRecord(id=job_id, kind=kind, run_dir=str(run.root))
        self._save(rec)
        if start:
            self.tick()
            rec = self.get(job_id)
        return rec

    def _spawn(self, rec: JobRecord) -> JobRecord:
        run = RunFolder(rec.run_dir)
        if rec.kind == "train":
            held = lock_holder(run.root)
            if held:  # another process is writing this run folder: fail at once, write nothing there
                rec.state, rec.error, rec.started = "failed", held, time.time()
                rec.ended = rec.started
                self._save(rec)
                return rec
        try:
            spec = read_json(run.root / "spec.json", "job spec")
        except FGOStudioError:
            spec = {}  # the worker reports the broken spec as its failure
        log = open(run.root / "worker.log", "ab")
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        proc = subprocess.Popen(
            [self.python, "-m", "trainers.jobs.worker", str(run.root)],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # survives the studio; Ctrl-C in a terminal does not reach it
            env=env,
        )
        log.close()
        if rec.kind in THREADED_KINDS and int(spec.get("nproc", 1)) <= 1:  # torchrun's ranks claim for themselves
            self._claim_threads(proc.pid, rec.id)
        self._procs[rec.id] = proc
        rec.state, rec.pid, rec.started = "running", proc.pid, time.time()
        self._save(rec)
        return rec

    def _claim_threads(self, pid: int, job_id: str) -> int:
        """Claim the new worker's fair share of torch threads at once (``fgo_studio.cpu``).

        The worker claims for itself once torch is imported, seconds later; claiming here first
        means jobs started in the same tick (or a command started right after) already count it.
        """
        from fgo_studio.cpu import other_claims, cpu_count, fair_share, write_claim

        n = fair_share(cpu_count(), 1 + len(other_claims(pid)))
        try:
            write_claim(pid, n, f"job {job_id}")
        except OSError:
            pass
        return n

    def _refresh(self, rec: JobRecord) -> JobRecord:
        """Settle a running job's state from the worker's ``status.json`` or its process."""
        if rec.state != "running":
            return rec
        status_path = Path(rec.run_dir) / "status.json"
        proc = self._procs.get(rec.id)
        alive = proc.poll() is None if proc is not None else _pid_alive(rec.pid)
        status: dict[str, Any] = {}
        if status_path.exists():
            try:
                status = read_json(status_path, "worker status")
            except FGOStudioError:
                status = {}
        if status.get("state") in TERMINAL and not alive:
            rec.state = status["state"]
            rec.error = status.get("error")
            rec.returncode = proc.returncode if proc is not None else status.get("returncode")
            rec.ended = status.get("ended", time.time())
        elif not alive:
            rc = proc.returncode if proc is not None else None
            rec.returncode = rc
            if rec.cancel_requested is not None and rc in (None, -signal.SIGTERM):
                # SIGTERM arrived before the worker had installed its handler: the user's cancel
                # took effect, there was just nothing to checkpoint yet.
                rec.state = "cancelled"
                rec.error = rec.error or "cancelled before the worker had started its work"
            else:
                rec.state = "failed"
                rec.error = rec.error or f"worker process {rec.pid} died without a final status (exit code {rc})"
            rec.ended = time.time()
        else:
            return rec
        self._procs.pop(rec.id, None)
        self._save(rec)
        return rec

    def tick(self) -> list[JobRecord]:
        """Update running jobs, then start queued ones while slots are free. Returns all jobs.

        Holds an exclusive ``flock`` on ``ROOT/.jobs.lock``, so a studio and a CLI ticking the same
        root at once never start one queued job twice.
        """
        import fcntl

        with open(self.root / ".jobs.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                recs = [self._refresh(r) for r in self.list(refresh=False)]
                running = sum(r.state == "running" for r in recs)
                for r in recs:
                    if running >= self.max_concurrent:
                        break
                    if r.state == "queued" and self._spawn(r).state == "running":
                        running += 1
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
        return recs

    poll = tick

    def cancel(self, job_id: str) -> JobRecord:
        """Cancel a job: a queued one at once, a running one by SIGTERM (it checkpoints, then exits)."""
        rec = self._refresh(self.get(job_id))
        if rec.state == "queued":
            rec.state, rec.ended = "cancelled", time.time()
            self._save(rec)
        elif rec.state == "running" and rec.pid:
            rec.cancel_requested = time.time()
            self._save(rec)
            try:
                os.kill(rec.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        return rec

    def resume(self, job_id: str) -> JobRecord:
        """Queue a cancelled or failed ``train`` job again with ``resume=True`` (it continues from latest.pt)."""
        rec = self._refresh(self.get(job_id))
        if rec.kind != "train":
            raise JobError(f"only train jobs can be resumed; {job_id!r} is a {rec.kind} job")
        if rec.state not in ("cancelled", "failed"):
            raise JobError(f"job {job_id!r} is {rec.state}; only cancelled or failed jobs can be resumed")
        run = RunFolder(rec.run_dir)
        spec = read_json(run.root / "spec.json", "job spec")
        spec["config"] = {**spec.get("config", {}), "resume": True}
        write_json_atomic(run.root / "spec.json", spec)
        (run.root / "status.json").unlink(missing_ok=True)
        rec.state, rec.pid, rec.returncode, rec.error, rec.started, rec.ended = "queued", None, None, None, None, None
        self._save(rec)
        self.tick()
        return self.get(job_id)

    def wait(self, job_id: str, timeout: float = 60.0, interval: float = 0.1) -> JobRecord:
        """Tick until ``job_id`` reaches a final state; raises :class:`JobError` on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            self.tick()
            rec = self.get(job_id)
            if rec.state in TERMINAL:
                return rec
            if time.monotonic() > deadline:
                raise JobError(f"job {job_id!r} still {rec.state} after {timeout:.0f} s")
            time.sleep(interval)

    def events(self, job_id: str) -> list[dict[str, Any]]:
        """Events added to the job's ``events.jsonl`` since the last call (per manager)."""
        rec = self.get(job_id)
        if job_id not in self._readers:
            self._readers[job_id] = EventReader(RunFolder(rec.run_dir).events)
        return self._readers[job_id].read_new()

    def progress(self, job_id: str) -> dict[str, Any] | None:
        """The last ``train`` or ``eval`` progress event of a job, or ``None``."""
        from trainers.run_folder import read_events

        evs = [e for e in read_events(RunFolder(self.get(job_id).run_dir).events) if e.get("event") in ("train", "eval")]
        return evs[-1] if evs else None
