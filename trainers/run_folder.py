"""The run folder and its event log (docs/interfaces.md, "Run folder").

Layout::

    RUN/
      config.json          what the run was started with
      job.json             background-job record (trainers.jobs), if run as a job
      checkpoints/         step_XXXXXXX.pt, latest.pt, best.pt (atomic writes)
      events.jsonl         one JSON object per line: {"event", "step", "time", ...}
      eval/                evaluation results

The event log is append-only. Each event is written with a single ``write`` of one complete
line followed by a flush, so a reader never sees half an object except for a torn last line
after a crash, which :class:`EventReader` skips until it is completed.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from fgo_studio.atomic import atomic_write_json
from fgo_studio.errors import FGOStudioError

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
