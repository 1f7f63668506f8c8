"""What the studio shows of a background job: progress, ETA and loss curves read from its folder.

:class:`JobTrack` tails one job's ``events.jsonl`` (``trainers.run_folder.EventReader``) and keeps
what the Train and Evaluate tabs draw: the loss and validation-loss series of a training, the
progress fraction of any job (training steps, evaluation episodes, generated episodes) and an ETA.
Reading is incremental, so following many jobs a few times per second costs little.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from trainers.run_folder import EventReader, read_json


def check_in_workspace(path: str | Path, workspace: Path, allowed: tuple[str | Path | None, ...] = ()) -> Path:
    """``path`` resolved; a :class:`ConfigError` when it lies outside ``workspace`` and is not in ``allowed``
    (paths the studio was started with, e.g. ``--dataset``); relative paths start at the workspace
    (:func:`viewers.studio.paths.client_path`, which every panel path field uses)."""
    from viewers.studio.paths import client_path

    return client_path(workspace, path, allowed=allowed)


def fmt_duration(seconds: float | None) -> str:
    """``"1 h 02 min"``, ``"3 min 05 s"``, ``"12 s"``; ``"–"`` for unknown."""
    if seconds is None or seconds != seconds or seconds < 0:
        return "–"
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


class JobTrack:
    """The progress of one job, from its run folder.

    Attributes:
        loss: ``[(step, loss)]`` of the ``train`` events.
        val: ``[(step, val_loss)]`` of the ``val`` events.
        fraction: progress in [0, 1], or ``None`` before the first progress event.
        step: last step (training step, episodes done) or ``None``.
        total: the job's total (steps of a training, episodes of an evaluation or generation).
    """

    def __init__(self, run_dir: str | Path, kind: str) -> None:
        self.run_dir = Path(run_dir)
        self.kind = kind
        self._reader = EventReader(self.run_dir / "events.jsonl")
        self.loss: list[tuple[int, float]] = []
        self.val: list[tuple[int, float]] = []
        self.fraction: float | None = None
        self.step: int | None = None
        self.total: int | None = None
        self.last_eval: dict[str, Any] | None = None
        self._rate: tuple[float, int] | None = None  # (time, step) of the first train event this session
        self._last: tuple[float, int] | None = None
        try:
            spec = read_json(self.run_dir / "spec.json", "job spec")
        except Exception:  # noqa: BLE001 - a job being created; the total stays unknown
            spec = {}
        cfg = spec.get("config", {}) if isinstance(spec, dict) else {}
        if kind == "train":
            self.total = int(cfg.get("steps", 2000))
        elif kind == "eval":
            self.total = int(cfg.get("episodes", 50)) * max(1, len(cfg.get("checkpoints", ())))
        elif kind == "generate":
            self.total = int(cfg.get("episodes", 0)) or None

    def update(self) -> bool:
        """Read the events added since the last call; returns whether any arrived."""
        evs = self._reader.read_new()
        for e in evs:
            kind, step = e.get("event"), int(e.get("step", 0))
            if kind == "train" and "loss" in e:
                self.loss.append((step, float(e["loss"])))
                self.step = step
                t = float(e.get("time", time.time()))
                if self._rate is None:
                    self._rate = (t, step)
                self._last = (t, step)
                if self.total:
                    self.fraction = min(1.0, step / self.total)
            elif kind == "val" and "val_loss" in e:
                self.val.append((step, float(e["val_loss"])))
            elif kind == "eval" and "progress" in e:
                self.fraction = float(e["progress"])
                self.step = step
                self._time_progress(e)
            elif kind == "eval" and "aggregate" in e:
                self.last_eval = e
            elif kind == "progress":
                self.fraction = float(e.get("progress", 0.0))
                self.step = step
                self.total = int(e.get("total") or self.total or 0) or None
                self._time_progress(e)
            elif kind == "status" and e.get("state") == "finished":
                self.fraction = 1.0
        return bool(evs)

    def _time_progress(self, e: dict[str, Any]) -> None:
        t = float(e.get("time", time.time()))
        if self._rate is None:
            self._rate = (t, int(e.get("step", 0)))
        self._last = (t, int(e.get("step", 0)))

    def eta_s(self, started: float | None = None, now: float | None = None) -> float | None:
        """Seconds left at the current rate (steps or episodes per second), or ``None`` when unknown."""
        if self.total is None or self._last is None or self.step is None:
            return None
        left = self.total - self.step
        if left <= 0:
            return 0.0
        t0, s0 = self._rate if self._rate is not None else (started or self._last[0], 0)
        t1, s1 = self._last
        if s1 <= s0 and started is not None:  # one event so far: the rate since the job started
            t0, s0 = started, 0
        if s1 <= s0 or t1 <= t0:
            return None
        rate = (s1 - s0) / (t1 - t0)
        since = max(0.0, (now or time.time()) - t1)
        return max(0.0, left / rate - since)


def progress_line(rec: Any, track: JobTrack | None, now: float | None = None) -> str:
    """One Markdown line of a queued or running job: kind, id, percent and step, elapsed and ETA
    (percent, step and ETA where the job reports them: train, eval and generate jobs do).

    ``rec`` is a :class:`trainers.jobs.manager.JobRecord`; ``track`` its :class:`JobTrack` (updated).
    E.g. ``**eval** `eval-…-none` · 40 % · 8 / 20 · running 1 min 05 s · ETA 1 min 38 s``.
    """
    from viewers.widgets.status import md_escape

    head = f"**{md_escape(rec.kind)}** `{md_escape(rec.id)}`"
    if rec.state == "queued":
        return f"{head} · queued (waits for a free slot)"
    now = time.time() if now is None else now
    parts = [head]
    if track is not None and track.fraction is not None:
        parts.append(f"{100.0 * track.fraction:.0f} %")
    if track is not None and track.step is not None:
        parts.append(f"{track.step}" + (f" / {track.total}" if track.total else ""))
    parts.append(f"running {fmt_duration(now - rec.started)}" if rec.started else "starting")
    if track is not None and track.total:  # jobs without a known total (render) have no ETA
        parts.append(f"ETA {fmt_duration(track.eta_s(rec.started, now))}")
    return " · ".join(parts)


class TabJobs:
    """The progress of the jobs one tab started, as one Markdown element with a line per live job.

    Each tab that submits jobs (Evaluate's evaluations, Record's point-cloud renders) adds one
    below its form and calls :meth:`update` from its refresh loop with the manager's records; a job
    shows while it is ``queued`` or ``running`` and its line goes when it ends (the results, or the
    error, are the tab's own status line). The element is hidden when no job of the tab is live.

    Args:
        gui: the server's GUI API (the element goes where the caller's ``with`` block is).
        owns: which records belong to the tab, e.g. ``lambda r: r.kind == "eval"``.
    """

    LIVE = ("queued", "running")

    def __init__(self, gui: Any, owns: Any) -> None:
        self.owns = owns
        self.tracks: dict[str, JobTrack] = {}
        self.element = gui.add_markdown("", visible=False)
        self.lines: list[str] = []

    def update(self, recs: list[Any], now: float | None = None) -> list[str]:
        """Tail the events of the tab's live jobs and show one line each; returns the lines."""
        lines = []
        live = [r for r in recs if self.owns(r) and r.state in self.LIVE]
        for r in sorted(live, key=lambda r: r.created):
            track = self.tracks.get(r.id)
            if track is None:
                track = self.tracks[r.id] = JobTrack(r.run_dir, r.kind)
            track.update()
            lines.append(progress_line(r, track, now))
        for gone in set(self.tracks) - {r.id for r in live}:  # ended: forget it (its line goes)
            del self.tracks[gone]
        if lines != self.lines:
            self.element.content = "  \n".join(lines)
            self.element.visible = bool(lines)
            self.lines = lines
        return lines
