"""The run folder and its event log (docs/interfaces.md, "Run folder").

Layout::

    RUN/
      .lock                held (flock) by the one process writing the run; names it
      config.json          what the run was started with
      job.json             background-job record (trainers.jobs.manager), if run as a job
      checkpoints/         step_XXXXXXX.pt, latest.pt, best.pt (atomic writes)
      events.jsonl         one JSON object per line: {"event", "step", "time", ...}
      eval/                evaluation results

The event log is append-only. Each event is written with a single ``write`` of one complete
line followed by a flush, so a reader never sees half an object except for a torn last line
after a crash, which :class:`EventReader` skips until it is completed.

One writer per run folder: training holds an exclusive ``fcntl.flock`` on ``RUN/.lock`` for the
whole run (:class:`RunLock`); a second ``train`` (``--resume`` or not) on the same folder is
refused with :class:`RunFolderLocked`, naming the holder's pid and host, before it touches any
file of the run. The kernel drops the lock when the holder exits, however it exits (SIGKILL
included), so a crashed run never leaves a stale lock; the file itself stays (it is never
deleted, which would let two processes lock two different files of one name).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from fgo_studio.atomic import atomic_write_json
from fgo_studio.errors import ConfigError, FGOStudioError

EVENT_KINDS = ("train", "val", "eval", "checkpoint", "status", "progress")
"""``progress``: ``step`` units done of ``total`` (``progress`` = the fraction), from jobs that are
neither training nor evaluation (a ``generate`` job counts episodes)."""


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as JSON (indented, sorted keys) to ``path`` atomically (:func:`fgo_studio.atomic.atomic_write_json`)."""
    atomic_write_json(path, obj, indent=2, sort_keys=True, default=_json_default)


def read_json(path: str | os.PathLike, what: str = "JSON file") -> Any:
    """Read JSON, raising :class:`FGOStudioError` with the path on a missing or broken file."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as e:
        raise FGOStudioError(f"{what} not found: {path}") from e
    except json.JSONDecodeError as e:
        raise FGOStudioError(f"{what} {path} is not valid JSON ({e})") from e


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


@dataclass(frozen=True)
class RunFolder:
    """Paths inside one run folder."""

    root: Path

    def __init__(self, root: str | os.PathLike) -> None:
        object.__setattr__(self, "root", Path(root))

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def lock(self) -> Path:
        return self.root / ".lock"

    @property
    def job(self) -> Path:
        return self.root / "job.json"

    @property
    def events(self) -> Path:
        return self.root / "events.jsonl"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def eval_dir(self) -> Path:
        return self.root / "eval"

    @property
    def latest(self) -> Path:
        return self.checkpoints / "latest.pt"

    @property
    def best(self) -> Path:
        return self.checkpoints / "best.pt"

    def step_checkpoint(self, step: int) -> Path:
        return self.checkpoints / f"step_{step:07d}.pt"

    def make(self) -> "RunFolder":
        for p in (self.root, self.checkpoints, self.eval_dir):
            p.mkdir(parents=True, exist_ok=True)
        return self


class RunFolderLocked(ConfigError):
    """Another process is writing this run folder (it holds ``RUN/.lock``)."""


class RunLock:
    """The exclusive lock of one run folder: ``fcntl.flock(LOCK_EX)`` on ``RUN/.lock``.

    :meth:`acquire` creates the folder if needed, takes the lock without waiting (retrying for
    ``wait_s``, so that a momentary :meth:`holder` probe never refuses a real writer), and writes
    ``{"pid", "host", "since", "argv"}`` into the file; the lock is the open file, released by
    :meth:`release` or by the process's exit. On a lock held by another open file (another
    process, or another ``RunLock`` in this one) it raises :class:`RunFolderLocked` with one line
    naming the holder. Works on local file systems; on NFS, Linux maps ``flock`` to NFS locks.
    Also a context manager.
    """

    def __init__(self, root: str | os.PathLike, what: str = "train") -> None:
        self.run = RunFolder(root)
        self.what = what
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, wait_s: float = 0.5) -> "RunLock":
        import fcntl
        import socket

        if self._fd is not None:
            return self
        self.run.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.run.lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                os.close(fd)
                raise RunFolderLocked(self._refusal()) from None
            except BaseException:
                os.close(fd)
                raise
        import sys

        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                "what": self.what, "argv": sys.argv[:8]}
        data = (json.dumps(info) + "\n").encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)  # in place on purpose: the lock is this inode, it must not be replaced
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (the file stays, holding the last holder's record)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)  # closing the last descriptor of the open file releases the flock

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()

    def _refusal(self) -> str:
        h = read_holder(self.run.root)
        who = "another process"
        if h:
            who = f"pid {h.get('pid')} on {h.get('host')}"
            if h.get("what"):
                who += f" ({h['what']}"
                try:
                    who += time.strftime(", since %Y-%m-%d %H:%M:%S", time.localtime(float(h["since"])))
                except (KeyError, TypeError, ValueError, OverflowError, OSError):
                    pass
                who += ")"
        return (f"run folder {self.run.root} is in use by {who}, which holds {self.run.lock}; "
                "one process writes a run at a time: wait for it to end or cancel it, or choose another --out")


def read_holder(root: str | os.PathLike) -> dict[str, Any] | None:
    """The record in ``RUN/.lock`` (``pid``, ``host``, ``since``, ...) or None; it may be a past holder's."""
    path = RunFolder(root).lock
    for _ in range(10):  # the holder writes its record just after taking the lock
        try:
            rec = json.loads(path.read_bytes() or b"null")
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            rec = None
        if isinstance(rec, dict):
            return rec
        time.sleep(0.02)
    return None


def lock_holder(root: str | os.PathLike) -> str | None:
    """None when nobody holds ``RUN/.lock``; else the one-line refusal a writer would get.

    Probes with a momentary non-blocking ``flock`` (a writer starting at that instant retries,
    see :meth:`RunLock.acquire`).
    """
    import fcntl

    path = RunFolder(root).lock
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return RunLock(root)._refusal()
    finally:
        os.close(fd)
    return None


class EventLog:
    """Appends events to ``events.jsonl``. Use only from one process (rank 0)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, step: int, **fields: Any) -> dict[str, Any]:
        """Append ``{"event", "step", "time", **fields}`` as one line and return it."""
        if event not in EVENT_KINDS:
            raise FGOStudioError(f"unknown event kind {event!r}; expected one of {EVENT_KINDS}")
        rec = {"event": event, "step": int(step), "time": time.time(), **fields}
        line = json.dumps(rec, default=_json_default, allow_nan=True) + "\n"
        with open(self.path, "a") as f:
            f.write(line)
            f.flush()
        return rec


class EventReader:
    """Tails an ``events.jsonl``: each :meth:`read_new` returns the events added since the last call.

    A last line without its newline (a write in progress, or a crash mid-write) is held back
    until it is completed; a line that is not valid JSON is skipped.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._offset = 0

    def read_new(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        end = data.rfind(b"\n")
        if end < 0:
            return []
        self._offset += end + 1
        out = []
        for line in data[: end + 1].splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict):
                out.append(rec)
        return out

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.read_new())


def read_events(path: str | os.PathLike, event: str | None = None) -> list[dict[str, Any]]:
    """All complete events in ``path`` (optionally only those of kind ``event``)."""
    evs = EventReader(path).read_new()
    return [e for e in evs if event is None or e.get("event") == event]
