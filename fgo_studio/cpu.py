"""CPU runtime settings: torch threads shared fairly between processes, and large buffers kept.

**Threads.** torch's default is one thread per core in every process, so two commands side by
side on a 2-core machine run 4 busy threads on 2 cores; with OpenMP's spinning barriers that can
be 10× slower than one thread each. :func:`pick_threads` gives this process a fair share of the
cores instead: ``cores // n`` (at least 1), where ``n`` counts this process and the other live
FGO Studio processes that have claimed threads. A claim is a small file
``<claim dir>/<pid>.json`` (:func:`claim_dir`: ``$FGO_STUDIO_THREAD_DIR``, else a per-user
folder under the temporary directory); files of processes that have died are ignored and
removed. :class:`ThreadBudget` holds one claim, and its :meth:`ThreadBudget.refresh` lowers or
raises the thread count while a long job runs, when other processes start or end.

An explicit thread count (``--threads N``) is used as given and still claimed, so others see it.
``OMP_NUM_THREADS`` set in the environment caps the automatic choice.

**Large buffers.** glibc's ``malloc`` hands blocks above its mmap threshold (at most 32 MB by
default) straight back to the kernel on ``free``; a point-cloud training step allocates and frees
tensors of that size dozens of times, and every fresh mapping is zero-filled page by page on
first touch. :func:`keep_freed_memory` raises the threshold so freed blocks are reused.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from fgo_studio.atomic import atomic_write_json

CLAIM_ENV = "FGO_STUDIO_THREAD_DIR"
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_kept = False


def keep_freed_memory(threshold_bytes: int = 1 << 30) -> bool:
    """Let glibc's ``malloc`` reuse freed blocks up to ``threshold_bytes`` instead of unmapping them.

    Returns True when the setting took effect (glibc), False elsewhere. Safe to call repeatedly.
    """
    global _kept
    if _kept:
        return True
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes)) == 1
        ok = ok and libc.mallopt(_M_TRIM_THRESHOLD, int(2 * threshold_bytes)) == 1
    except (OSError, AttributeError):
        return False
    _kept = ok
    return ok


def cpu_count() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def claim_dir() -> Path:
    """Folder of the thread claims (``$FGO_STUDIO_THREAD_DIR`` or a per-user temporary folder)."""
    env = os.environ.get(CLAIM_ENV)
    if env:
        return Path(env)
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"fgo-studio-{uid}" / "threads"


def _start_time(pid: int) -> str | None:
    """The process's start time from ``/proc`` (guards against a reused pid), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    now = _start_time(pid)
    return start is None or now is None or now == start


def write_claim(pid: int, threads: int, label: str = "", folder: Path | None = None) -> Path:
    """Record that ``pid`` uses ``threads`` torch threads (atomic write). Returns the claim file."""
    folder = claim_dir() if folder is None else Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{pid}.json"
    return atomic_write_json(path, {"pid": pid, "threads": int(threads), "start": _start_time(pid), "label": label,
                                    "time": time.time()})


def other_claims(pid: int | None = None, folder: Path | None = None) -> dict[int, int]:
    """``{pid: threads}`` of the live processes other than ``pid`` that hold a claim (stale ones are removed)."""
    folder = claim_dir() if folder is None else Path(folder)
    me = os.getpid() if pid is None else pid
    out: dict[int, int] = {}
    if not folder.is_dir():
        return out
    for p in folder.glob("*.json"):
        try:
            d = json.loads(p.read_text())
            other = int(d["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if other == me:
            continue
        if not _alive(other, d.get("start")):
            p.unlink(missing_ok=True)
            continue
        out[other] = max(1, int(d.get("threads", 1)))
    return out


def fair_share(cores: int, n_processes: int, cap: int | None = None) -> int:
    """Threads for one of ``n_processes`` sharing ``cores``: ``cores // n`` (at least 1, at most ``cap``)."""
    n = max(1, cores // max(1, n_processes))
    return min(n, cap) if cap else n


def _env_cap() -> int | None:
    try:
        v = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        return None
    return v if v > 0 else None


def pick_threads(requested: int | None = None, folder: Path | None = None) -> int:
    """Threads for this process: ``requested`` when given, else its fair share (module docstring)."""
    if requested:
        return int(requested)
    return fair_share(cpu_count(), 1 + len(other_claims(folder=folder)), _env_cap())


class ThreadBudget:
    """This process's claim on torch threads.

    ``ThreadBudget(None).apply()`` picks a fair share, sets ``torch.set_num_threads`` and writes
    the claim; :meth:`refresh` (cheap, rate-limited to ``interval_s``) re-reads the other claims
    and adjusts; :meth:`release` removes the claim (also at interpreter exit).
    """

    def __init__(self, requested: int | None = None, label: str = "", interval_s: float = 10.0,
                 folder: Path | None = None) -> None:
        if requested is not None and requested < 1:
            from fgo_studio.errors import ConfigError

            raise ConfigError(f"threads must be >= 1 or None (automatic), got {requested=}")
        self.requested = requested
        self.label = label
        self.interval_s = interval_s
        self.folder = claim_dir() if folder is None else Path(folder)
        self.threads = 0
        self._checked = 0.0
        self._path: Path | None = None

    @property
    def auto(self) -> bool:
        return not self.requested

    def apply(self) -> int:
        """Pick the thread count, set it in torch, write the claim; returns the count."""
        import atexit

        import torch

        n = pick_threads(self.requested, folder=self.folder)
        if n != torch.get_num_threads():
            torch.set_num_threads(n)
        self.threads = n
        self._checked = time.monotonic()
        try:
            self._path = write_claim(os.getpid(), n, self.label, self.folder)
            atexit.register(self.release)
        except OSError:  # a read-only temp dir must not stop training
            self._path = None
        return n

    def refresh(self, force: bool = False) -> int:
        """Re-pick an automatic count when ``interval_s`` has passed (or ``force``); returns the count."""
        if not self.auto or (not force and time.monotonic() - self._checked < self.interval_s):
            return self.threads
        self._checked = time.monotonic()
        n = pick_threads(None, folder=self.folder)
        if n != self.threads:
            import torch

            torch.set_num_threads(n)
            self.threads = n
            try:
                self._path = write_claim(os.getpid(), n, self.label, self.folder)
            except OSError:
                pass
        return self.threads

    def release(self) -> None:
        if self._path is not None:
            self._path.unlink(missing_ok=True)
            self._path = None
