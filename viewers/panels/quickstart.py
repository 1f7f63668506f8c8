"""The Quickstart's plan, its time estimate from measured speeds, and its closing summary.

The Train tab's Quickstart runs three background jobs in turn, named ``qs-<stamp>-data`` (a
``generate`` job), ``qs-<stamp>-dp3`` and ``qs-<stamp>-fgo`` (``train`` jobs). This module holds
what the tab computes about them, with no GUI:

- :class:`QuickstartPlan`: demonstrations, steps per policy, batch size, and the training config
  of each policy (:meth:`QuickstartPlan.train_config`) with checkpoint retention and one
  in-training evaluation at the end (its success rate goes into the summary).
- :class:`Speed`: seconds per generated episode, per training step, per job start and per final
  evaluation. :data:`DEFAULT_SPEED` was measured on this project's 2-core CPU; a finished
  Quickstart writes the speeds it saw to ``runs/quickstart-speed.json`` and the next estimate in
  that workspace starts from them (:func:`load_speed`).
- :func:`progress` reads the three jobs (records and :class:`~viewers.studio.jobs_view.JobTrack`)
  and returns a :class:`QuickstartProgress`: the speeds measured so far replace the defaults
  (episodes done / time in the generate job, steps / time of a running training), so the time
  left is re-estimated at every refresh; once every job has ended, :func:`summary_markdown` is the
  closing line (success of each policy, where the checkpoints are, the disk used, "open Inspect").

The default budget (10 noisy demonstrations, 800 steps at batch 32 per policy) is the one of the
committed smoke run ``results/lift-lowdim-smoke`` (DP3 100 %, FGO 95 % success on 20 Lift
episodes); see docs/notebook/2026-12-18-quickstart-budget.md for the measured speeds.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from fgo_studio.errors import ConfigError
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, method_label

__all__ = ["DEFAULT_SPEED", "QuickstartPlan", "QuickstartProgress", "Speed", "disk_bytes", "estimate_markdown", "fmt_bytes",
           "load_speed", "progress", "save_speed", "summary_markdown"]

POLICIES = (DEFAULT_BASELINE, DEFAULT_METHOD)
"""The two policies a Quickstart trains, in order (registry names)."""
SPEED_FILE = "quickstart-speed.json"
"""Speeds a finished Quickstart measured, under the workspace's ``runs/``."""


@dataclass(frozen=True)
class Speed:
    """Wall-clock costs on this machine [s].

    Attributes:
        episode_s: one generated noisy Lift episode with point clouds.
        step_s: one training step at :attr:`batch_size` (low-dim, cpu-small, one thread), per policy.
        batch_size: batch size the step times were measured at (step time scales with it).
        job_start_s: a worker process starting (imports, env, dataset) before its first step.
        eval_s: the in-training evaluation at the end of a training (:attr:`QuickstartPlan.eval_episodes`).
        source: where the numbers come from (shown under the estimate).
    """

    episode_s: float
    step_s: Mapping[str, float]
    batch_size: int
    job_start_s: float
    eval_s: float
    source: str = "measured on this project's 2-core CPU"

    def step_at(self, policy: str, batch_size: int) -> float:
        """Seconds per step of ``policy`` at ``batch_size`` (linear in the batch)."""
        base = self.step_s.get(policy, max(self.step_s.values()))
        return base * batch_size / self.batch_size


DEFAULT_SPEED = Speed(episode_s=4.0, step_s={DEFAULT_BASELINE: 0.23, DEFAULT_METHOD: 0.26}, batch_size=32, job_start_s=20.0, eval_s=45.0)
"""This project's 2-core CPU, one torch thread (docs/notebook/2026-12-18-quickstart-budget.md): the
step and episode times are CPU seconds measured on the shared machine (an idle core's wall time);
the job start and the final 5-episode evaluation are estimates from earlier notes."""


@dataclass(frozen=True)
class QuickstartPlan:
    """What the Quickstart runs.

    Attributes:
        episodes: noisy scripted Lift demonstrations to generate (point clouds and low-dim keys).
        steps: training steps per policy.
        batch_size: samples per step.
        keep_checkpoints: step files a training keeps besides latest and best (``TrainConfig.keep_checkpoints``).
        eval_episodes: Lift episodes of the one in-training evaluation at the last step (0 = none).
        seed: seed of the data and of both trainings.
    """

    episodes: int = 10
    steps: int = 800
    batch_size: int = 32
    keep_checkpoints: int = 2
    eval_episodes: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        for name, lo in (("episodes", 1), ("steps", 1), ("batch_size", 1), ("keep_checkpoints", 1), ("eval_episodes", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or v < lo:
                raise ConfigError(f"Quickstart {name} must be a whole number >= {lo}, got {v!r}")

    def train_config(self, policy: str, dataset: str) -> dict[str, Any]:
        """The training config (``TrainConfig`` fields) of ``policy``: cpu-small, low-dim, one thread,
        validation 4 times, a periodic checkpoint at half and at the end, an evaluation at the end."""
        s = self.steps
        return {"policy": policy, "dataset": str(dataset), "preset": "cpu-small", "obs": "lowdim", "steps": s,
                "batch_size": self.batch_size, "seed": self.seed, "threads": 1,
                "val_every": max(1, s // 4), "log_every": max(1, min(10, s // 20)), "ckpt_every": max(1, s // 2),
                "keep_checkpoints": self.keep_checkpoints,
                "eval_every": s if self.eval_episodes else 0, "eval_episodes": max(1, self.eval_episodes)}

    def estimate_s(self, speed: Speed = DEFAULT_SPEED) -> float:
        """Expected wall time [s] of the whole Quickstart at ``speed`` (the jobs run one at a time)."""
        total = speed.job_start_s + self.episodes * speed.episode_s
        for p in POLICIES:
            total += self._train_s(p, self.steps, speed)
        return total

    def _train_s(self, policy: str, steps_left: int, speed: Speed, started: bool = False) -> float:
        return ((0.0 if started else speed.job_start_s) + steps_left * speed.step_at(policy, self.batch_size)
                + (speed.eval_s * self.eval_episodes / 5 if self.eval_episodes else 0.0))

    def to_spec(self) -> dict[str, Any]:
        return asdict(self)

    def generate_spec(self, out: str | os.PathLike) -> dict[str, Any]:
        """The ``generate`` job's spec: noisy Lift demonstrations with point clouds into ``out``, and the plan."""
        return {"config": {"task": "lift", "episodes": self.episodes, "noise": "human", "seed": self.seed, "out": str(out),
                           "obs_mode": "pointcloud"}, "quickstart": self.to_spec()}

    @classmethod
    def from_spec(cls, d: Mapping[str, Any] | None) -> "QuickstartPlan":
        """The plan stored in a generate job's spec (``"quickstart"``); older specs held only ``steps``."""
        d = dict(d or {})
        known = {k: int(v) for k, v in d.items() if k in cls.__dataclass_fields__}
        if "batch_size" not in known and "steps" in known:
            known["batch_size"] = 64  # Quickstarts before the plan trained at batch 64
        return cls(**known)


def load_speed(runs_dir: str | os.PathLike) -> Speed:
    """The speeds the workspace's last finished Quickstart measured, else :data:`DEFAULT_SPEED`."""
    p = Path(runs_dir) / SPEED_FILE
    try:
        d = json.loads(p.read_text())
        return Speed(episode_s=float(d["episode_s"]), step_s={k: float(v) for k, v in d["step_s"].items()},
                     batch_size=int(d["batch_size"]), job_start_s=float(d["job_start_s"]), eval_s=float(d["eval_s"]),
                     source=f"measured by the last Quickstart here ({d.get('stamp', '?')})")
    except (OSError, ValueError, KeyError, TypeError):
        return DEFAULT_SPEED


def save_speed(runs_dir: str | os.PathLike, speed: Speed, stamp: str) -> Path:
    """Write ``speed`` to ``runs/quickstart-speed.json`` (atomically)."""
    from fgo_studio.atomic import atomic_write_text

    p = Path(runs_dir) / SPEED_FILE
    d = {**asdict(speed), "step_s": dict(speed.step_s), "stamp": stamp}
    d.pop("source", None)
    atomic_write_text(p, json.dumps(d, indent=1))
    return p


def disk_bytes(paths: Iterable[str | os.PathLike]) -> int:
    """Bytes on disk under ``paths`` (files and folders), each inode counted once (hard links:
    ``latest.pt`` and ``best.pt`` share a step file's blocks)."""
    seen: set[tuple[int, int]] = set()
    total = 0
    for root in paths:
        root = Path(root)
        if not root.exists():
            continue
        walk = [(str(root.parent), [], [root.name])] if root.is_file() else os.walk(root)
        for d, _, files in walk:
            for f in files:
                try:
                    st = os.stat(os.path.join(d, f))
                except OSError:
                    continue
                if (st.st_dev, st.st_ino) in seen:
                    continue
                seen.add((st.st_dev, st.st_ino))
                total += st.st_size
    return total


def fmt_bytes(n: int) -> str:
    """``"812 kB"``, ``"85.3 MB"``, ``"1.31 GB"`` (powers of 1000)."""
    if n >= 1e9:
        return f"{n / 1e9:.2f} GB"
    if n >= 1e6:
        return f"{n / 1e6:.1f} MB"
    return f"{max(n, 0) / 1e3:.0f} kB"


@dataclass
class QuickstartProgress:
    """One Quickstart as of a refresh.

    Attributes:
        stamp: the ``<stamp>`` of its job names.
        plan: what it runs.
        speed: the speeds used: defaults replaced by what its jobs measured so far.
        elapsed_s: wall time since the generate job was created.
        left_s: estimated wall time left (0 once every job has ended).
        states: ``{"data"|"dp3"|"fgo": job state or "waiting"}``.
        done: every job has ended (finished, failed or cancelled).
        success: ``{policy: success rate in [0, 1]}`` of the in-training evaluations that ran.
        checkpoints: ``{policy: latest.pt path}`` of the trainings that finished.
        errors: ``{stage: error}`` of the jobs that failed.
        dataset: the dataset folder.
        disk: bytes the dataset and the run folders take.
    """

    stamp: str
    plan: QuickstartPlan
    speed: Speed
    elapsed_s: float
    left_s: float
    states: dict[str, str]
    done: bool
    success: dict[str, float] = field(default_factory=dict)
    checkpoints: dict[str, Path] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    dataset: Path | None = None
    disk: int = 0

    @property
    def total_s(self) -> float:
        return self.elapsed_s + self.left_s


def _dur(rec) -> float | None:
    if rec is None or not rec.started:
        return None
    return (rec.ended or time.time()) - rec.started


def progress(stamp: str, records: Mapping[str, Any], tracks: Mapping[str, Any], base: Speed = DEFAULT_SPEED,
             now: float | None = None) -> QuickstartProgress:
    """The Quickstart ``stamp`` from the job records (``{job id: JobRecord}``) and tracks (``{job id: JobTrack}``).

    The speeds start at ``base`` and are replaced by what the jobs measured: seconds per episode
    from the generate job (time since it started / episodes done), seconds per step of a training
    from its events (``JobTrack`` rate), and the start-up of a finished job. The time left adds
    the remaining episodes and steps at those speeds, plus job starts and final evaluations of the
    jobs not started yet.
    """
    from trainers.run_folder import read_json

    now = time.time() if now is None else now
    ids = {"data": f"qs-{stamp}-data", **{p: f"qs-{stamp}-{p}" for p in POLICIES}}
    recs = {k: records.get(v) for k, v in ids.items()}
    trk = {k: tracks.get(v) for k, v in ids.items()}
    data = recs["data"]
    plan, dataset = QuickstartPlan(), None
    if data is not None:
        try:
            spec = read_json(Path(data.run_dir) / "spec.json", "job spec")
            plan = QuickstartPlan.from_spec(spec.get("quickstart"))
            plan = QuickstartPlan(**{**asdict(plan), "episodes": int(spec["config"]["episodes"])})
            dataset = Path(spec["config"]["out"])
        except Exception:  # noqa: BLE001 - a job being written: the default plan
            pass
    episode_s, step_s, job_start_s, eval_s = base.episode_s, dict(base.step_s), base.job_start_s, base.eval_s
    step_s = {p: base.step_at(p, plan.batch_size) for p in POLICIES}
    t_gen = trk["data"]
    gen_done = t_gen.step if (t_gen is not None and t_gen.step is not None) else 0
    if data is not None and data.state == "finished":
        gen_done = plan.episodes
    d = _dur(data)
    if d is not None and gen_done > 0:
        episode_s = d / gen_done
    for p in POLICIES:
        r, t = recs[p], trk[p]
        rate = _step_rate(t)
        if rate is not None:
            step_s[p] = 1.0 / rate
    if all(_step_rate(trk[p]) is None for p in POLICIES):
        pass
    else:  # a policy not started yet: scale the other's measured step by the default ratio
        for p, q in (POLICIES, POLICIES[::-1]):
            if _step_rate(trk[p]) is None and _step_rate(trk[q]) is not None:
                step_s[p] = step_s[q] * base.step_at(p, 1) / base.step_at(q, 1)
    speed = Speed(episode_s=episode_s, step_s=step_s, batch_size=plan.batch_size, job_start_s=job_start_s,
                  eval_s=eval_s, source="measured by this Quickstart's jobs" if (d and gen_done) else base.source)

    left = 0.0
    states = {k: (r.state if r is not None else "waiting") for k, r in recs.items()}
    if states["data"] in ("waiting", "queued"):
        left += job_start_s + plan.episodes * episode_s
    elif states["data"] == "running":
        left += max(0.0, plan.episodes - gen_done) * episode_s
    failed_data = states["data"] in ("failed", "cancelled")
    for p in POLICIES:
        st, t = states[p], trk[p]
        if failed_data and st == "waiting":
            continue
        if st in ("waiting", "queued"):
            left += plan._train_s(p, plan.steps, speed)
        elif st == "running":
            done = t.step if (t is not None and t.step is not None) else 0
            left += plan._train_s(p, max(0, plan.steps - done), speed, started=done > 0)
    ended = ("finished", "failed", "cancelled")
    done = failed_data or all(states[p] in ended for p in POLICIES)
    created = min((r.created for r in recs.values() if r is not None and getattr(r, "created", None)), default=now)
    last_end = max((r.ended for r in recs.values() if r is not None and r.ended), default=now)
    prog = QuickstartProgress(stamp=stamp, plan=plan, speed=speed, elapsed_s=max(0.0, (last_end if done else now) - created),
                              left_s=0.0 if done else left, states=states, done=done, dataset=dataset)
    for k, r in recs.items():
        if r is not None and r.state == "failed":
            prog.errors[k] = r.error or "failed"
    for p in POLICIES:
        r, t = recs[p], trk[p]
        if t is not None and t.last_eval is not None:
            try:
                prog.success[p] = float(t.last_eval["aggregate"]["success_rate"]["mean"])
            except (KeyError, TypeError, ValueError):
                pass
        if r is not None and r.state == "finished":
            prog.checkpoints[p] = Path(r.run_dir) / "checkpoints" / "latest.pt"
    if done:
        prog.disk = disk_bytes([*(Path(r.run_dir) for r in recs.values() if r is not None),
                                *([dataset] if dataset is not None else [])])
    return prog


def _step_rate(track) -> float | None:
    """Training steps per second measured by ``track`` (``None`` before two train events)."""
    if track is None or getattr(track, "_rate", None) is None or getattr(track, "_last", None) is None:
        return None
    (t0, s0), (t1, s1) = track._rate, track._last
    if s1 <= s0 or t1 <= t0:
        return None
    return (s1 - s0) / (t1 - t0)


def measured_speed(prog: QuickstartProgress) -> Speed:
    """The speeds of a finished Quickstart, to start the next estimate from (:func:`save_speed`)."""
    return prog.speed


def estimate_markdown(prog: QuickstartProgress) -> str:
    """The live estimate line of a running Quickstart."""
    from viewers.studio.jobs_view import fmt_duration

    names = {"data": "demonstrations", **{p: method_label(p) for p in POLICIES}}
    parts = " · ".join(f"{names[k]} {v}" for k, v in prog.states.items())
    return (f"Quickstart **{prog.stamp}**: about **{fmt_duration(prog.left_s)}** left "
            f"(**{fmt_duration(prog.total_s)}** in all, {fmt_duration(prog.elapsed_s)} so far; {parts}). "
            f"Speeds {prog.speed.source}: {prog.speed.episode_s:.1f} s per demonstration, "
            + ", ".join(f"{p.upper()} {1 / prog.speed.step_s[p]:.1f} steps/s" for p in POLICIES) + ".")


def summary_markdown(prog: QuickstartProgress, workspace: str | os.PathLike | None = None) -> str:
    """The closing line: the success of each policy, where its checkpoint is, the time and disk taken."""
    from viewers.studio.jobs_view import fmt_duration
    from viewers.widgets.status import md_escape

    def rel(p: Path) -> str:
        try:
            return str(Path(p).relative_to(workspace)) if workspace is not None else str(p)
        except ValueError:
            return str(p)

    parts = []
    for p in POLICIES:
        name = p.upper()
        if p in prog.checkpoints:
            succ = f"success {prog.success[p]:.0%} on {prog.plan.eval_episodes} Lift episodes" if p in prog.success else "not evaluated"
            parts.append(f"**{name}** {succ}, `{md_escape(rel(prog.checkpoints[p]))}`")
        elif p in prog.errors:
            parts.append(f"**{name}** failed: {md_escape(prog.errors[p])}")
        else:
            parts.append(f"**{name}** {prog.states[p]}")
    if "data" in prog.errors:
        parts.insert(0, f"generating the demonstrations failed: {md_escape(prog.errors['data'])}")
    ok = len(prog.checkpoints) == len(POLICIES)
    head = f"Quickstart **{prog.stamp}** {'finished' if ok else 'ended'} in {fmt_duration(prog.elapsed_s)}"
    tail = " Open **Inspect** to compare their denoising." if ok else ""
    return f"{head}: " + "; ".join(parts) + f"; disk {fmt_bytes(prog.disk)}.{tail}"
