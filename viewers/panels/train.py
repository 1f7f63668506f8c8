"""The "Train" tab: Quickstart, a form for a new training job, and every job of the workspace.

- **Quickstart** (one click on an empty workspace): a ``generate`` job builds a small noisy Lift
  dataset (point clouds and low-dim keys), then a cpu-small DP3 and a cpu-small FGO training
  job train on it (low-dim observations on a CPU). The chain is kept in the job names
  (``qs-<stamp>-data`` → ``qs-<stamp>-dp3``, ``qs-<stamp>-fgo``), so it continues after a restart.
  Its budget, live estimate (from the speeds its jobs measure) and closing summary line come from
  :mod:`viewers.panels.quickstart`.
- **New training job**: the fields of :class:`~trainers.train.config.TrainConfig`, validated by
  its own checks (the error names the field and the value).
- **Jobs**: every job under ``workspace/runs`` (train, eval, render, generate; also those started
  from the CLI): state, progress bar, ETA, cancel and resume, and the loss and validation-loss
  curves of the chosen training, read from ``events.jsonl`` a few times per second.

A refresh thread (``studio-jobs``) ticks the job manager and tails the events; button callbacks
only queue work for it, so a click never waits on a file or a process.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fgo_studio.methods import settings_hint
from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, method_names
from viewers.studio.jobs_view import JobTrack, fmt_duration
from viewers.studio.paths import client_dataset
from viewers.panels.base import Panel
from viewers.panels.quickstart import (DEFAULT_SPEED, POLICIES, QuickstartPlan, Speed, estimate_markdown, load_speed, progress,
                                       save_speed, summary_markdown)
from viewers.widgets.live_plot import LivePlot
from viewers.widgets.path_picker import PathPicker
from viewers.widgets.status import md_escape

log = logging.getLogger(__name__)

REFRESH_S = 0.4
"""Seconds between two refreshes of the job list and the loss curves."""
STATE_COLORS = {"queued": "gray", "running": "blue", "finished": "green", "failed": "red", "cancelled": "yellow"}

# The Quickstart's budget, estimate and summary: viewers.panels.quickstart
QUICKSTART_EPISODES = QuickstartPlan().episodes
QUICKSTART_STEPS = QuickstartPlan().steps


def quickstart_estimate_s(episodes: int, steps: int, speed: Speed = DEFAULT_SPEED) -> float:
    """Expected wall time [s] of the Quickstart: one generate and two trainings in turn (at ``speed``)."""
    return QuickstartPlan(episodes=int(episodes), steps=int(steps)).estimate_s(speed)


def quickstart_train_config(policy: str, dataset: str, steps: int, seed: int = 0) -> dict[str, Any]:
    """The Quickstart's training config (:meth:`QuickstartPlan.train_config`)."""
    return QuickstartPlan(steps=int(steps), seed=int(seed)).train_config(policy, str(dataset))


class _JobRow:
    """The widgets of one job in the list."""

    def __init__(self, gui, rec, on_cancel: Callable[[str], None], on_resume: Callable[[str], None], order: float) -> None:
        self.id = rec.id
        # open while the job is live; ended jobs start folded so a long list stays short
        self.folder = gui.add_folder(f"{rec.id}", order=order, expand_by_default=rec.state in ("queued", "running"))
        with self.folder:
            self.text = gui.add_markdown("")
            self.bar = gui.add_progress_bar(0.0, animated=False)
            self.cancel = gui.add_button(f"Cancel {rec.id}", color="red", disabled=True)
            self.resume = gui.add_button(f"Resume {rec.id}", disabled=True)
        self.cancel.on_click(lambda _: on_cancel(self.id))
        self.resume.on_click(lambda _: on_resume(self.id))

    def show(self, rec, track: JobTrack) -> None:
        frac = track.fraction if track.fraction is not None else (1.0 if rec.state == "finished" else 0.0)
        value = round(100.0 * frac, 1)
        eta = track.eta_s(rec.started) if rec.state == "running" else None
        step = "" if track.step is None else f" · {track.step}" + (f" / {track.total}" if track.total else "")
        loss = f" · loss {track.loss[-1][1]:.4f}" if track.loss else ""
        val = f" · val {track.val[-1][1]:.4f}" if track.val else ""
        when = ""
        if rec.state == "running" and rec.started:
            when = f" · running {fmt_duration(time.time() - rec.started)} · ETA {fmt_duration(eta)}"
        elif rec.ended and rec.started:
            when = f" · took {fmt_duration(rec.ended - rec.started)}"
        err = f"  \n**Error:** {md_escape(rec.error)}" if rec.error and rec.state == "failed" else ""
        text = (f"**{rec.kind}** · {rec.state}{step}{loss}{val}{when}  \n"
                f"`{md_escape(str(rec.run_dir))}`{err}")
        if self.text.content != text:
            self.text.content = text
        if self.bar.value != value:
            self.bar.value = value
        color = STATE_COLORS.get(rec.state, "gray")
        if self.bar.color != color:
            self.bar.color = color
        can_cancel = rec.state in ("queued", "running")
        can_resume = rec.kind == "train" and rec.state in ("cancelled", "failed")
        if self.cancel.disabled == can_cancel:
            self.cancel.disabled = not can_cancel
        if self.resume.disabled == can_resume:
            self.resume.disabled = not can_resume

    def remove(self) -> None:
        self.folder.remove()


class TrainPanel(Panel):
    """Quickstart card, new-job form, job list with progress and loss plots.

    Attributes:
        tracks: ``{job id: JobTrack}`` of every job seen.
        records: ``{job id: JobRecord}`` as of the last refresh.
        refreshes: number of completed refreshes (tests wait on it).
    """

    title = "Train"

    def build(self) -> None:
        gui = self.server.gui
        self.tracks: dict[str, JobTrack] = {}
        self.records: dict[str, Any] = {}
        self.rows: dict[str, _JobRow] = {}
        self.refreshes = 0
        self._actions: queue.SimpleQueue[tuple[Callable[..., Any], tuple]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._plotted: tuple[str | None, int, int] = (None, -1, -1)
        self._user_picked = False

        with gui.add_folder("Quickstart"):
            gui.add_markdown(
                "From nothing to a trained **DP3** and **FGO**: generate noisy scripted Lift demonstrations "
                "(point clouds and low-dim keys), then train both (preset cpu-small, low-dim observations) as "
                "background jobs. They keep running if the page or the studio is closed.")
            # no min/max: viser would clamp a bad value without a word; checked in _update_estimate
            self.qs_episodes = gui.add_number("Demos", initial_value=QUICKSTART_EPISODES, step=1,  # "Demonstrations" wraps mid-word
                                              hint="Noisy scripted Lift demonstrations to generate (1 to 500).")
            self.qs_steps = gui.add_number("Steps per policy", initial_value=QUICKSTART_STEPS, step=1)
            self.qs_estimate = gui.add_markdown("")
            self.qs_summary = gui.add_markdown("")  # the last Quickstart's closing line
            self.qs_button = gui.add_button("Start Quickstart", color="green")
        with gui.add_folder("New training job"):
            self.f_policy = gui.add_dropdown("Policy", options=method_names(), initial_value=DEFAULT_METHOD,
                                             hint="Any registered method (fgo_studio.registry).")
            self.f_dataset = PathPicker(gui, "Dataset", self.ctx.data_dir, "dataset")
            self.f_obs = gui.add_dropdown("Observation", options=("lowdim", "pointcloud", "auto"), initial_value="lowdim",
                                          hint="lowdim: agent_pos + object_state (fast on a CPU); pointcloud: every point_cloud_* key.")
            self.f_preset = gui.add_dropdown("Preset", options=("cpu-small", "paper"), initial_value="cpu-small")
            self.f_steps = gui.add_number("Steps", initial_value=2000, step=1)
            self.f_batch = gui.add_number("Batch size", initial_value=64, step=1)
            self.f_seed = gui.add_number("Seed", initial_value=0, step=1)
            self.f_fbase = gui.add_number("f_base", initial_value=3, step=1, hint="FGO: base cut-off in DCT coefficients (0 … horizon).")
            self.f_pbase = gui.add_number("p_base", initial_value=0.2, step=0.05, hint="FGO: probability of training exactly at f_base.")
            self.f_beta = gui.add_number("KFC β", initial_value=0.5, step=0.05, hint="FGO: KFC decay; 0 = no k-f coupling, 1 = linear bound.")
            self.f_schedule = gui.add_dropdown("Guidance schedule", options=("linear", "cosine", "constant"), initial_value="linear",
                                               hint="FGO: sampling schedule of f_t and ω_t.")
            self.f_settings = gui.add_text("Method settings", initial_value="", hint=settings_hint(DEFAULT_METHOD))

            @self.f_policy.on_update
            @self.f_preset.on_update
            def _(_event) -> None:
                self.f_settings.hint = settings_hint(self.f_policy.value, self.f_preset.value)
            self.f_nproc = gui.add_number("Processes", initial_value=1, min=1, max=64, step=1,
                                          hint="> 1 trains under torchrun with DistributedDataParallel.")
            self.f_name = gui.add_text("Job name", initial_value="", hint="Folder name under runs/ (empty: generated).")
            self.f_start = gui.add_button("Start training")
        self.add_status("")
        with gui.add_folder("Loss"):
            self.plot_job = gui.add_dropdown("Training", options=("(none)",), initial_value="(none)")
            self.loss_plot = LivePlot(gui, "training loss", "step", ["loss"], min_interval_s=0.25, height=160)
            self.val_plot = LivePlot(gui, "validation loss", "step", ["val_loss"], min_interval_s=0.25, height=160,
                                     colors=("#ff7f0e",))
        self.jobs_folder = gui.add_folder("Jobs")
        with self.jobs_folder:
            self.summary = gui.add_markdown("")
        self._update_estimate()

        self.qs_episodes.on_update(lambda _: self._update_estimate())
        self.qs_steps.on_update(lambda _: self._update_estimate())
        self.qs_button.on_click(lambda _: self._queue(self._quickstart_clicked))
        self.f_start.on_click(lambda _: self._queue(self.start_training, self.form_config(), int(self.f_nproc.value),
                                                    self.f_name.value.strip() or None))
        @self.plot_job.on_update
        def _(event) -> None:
            if event.client is not None:
                self._user_picked = True  # stop following the newest running training
            self._queue(self._plot_selected, True)

    # --- life cycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="studio-jobs", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.loss_plot.close()
        self.val_plot.close()

    def _queue(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on the refresh thread (callbacks never wait on files or processes)."""
        self._actions.put((fn, args))

    def _loop(self) -> None:
        while not self._stop.is_set():
            while True:
                try:
                    fn, args = self._actions.get_nowait()
                except queue.Empty:
                    break
                try:
                    fn(*args)
                except Exception as e:  # noqa: BLE001 - shown to the user, the loop goes on
                    self.show_error(e)
            try:
                self.refresh()
            except Exception:  # noqa: BLE001
                log.exception("Train: refresh failed")
            self._stop.wait(REFRESH_S)

    # --- actions (refresh thread) -------------------------------------------------------------------
    def form_config(self) -> dict[str, Any]:
        """The form's values as TrainConfig fields (not validated yet)."""
        return {"policy": self.f_policy.value, "dataset": self.f_dataset.value or "", "obs": self.f_obs.value,
                "preset": self.f_preset.value, "steps": int(self.f_steps.value), "batch_size": int(self.f_batch.value),
                "seed": int(self.f_seed.value), "f_base": int(self.f_fbase.value), "p_base": float(self.f_pbase.value),
                "kfc_beta": float(self.f_beta.value), "guidance_schedule": self.f_schedule.value,
                "settings": tuple(self.f_settings.value.split())}

    def start_training(self, config: dict[str, Any], nproc: int = 1, name: str | None = None):
        """Validate ``config`` with TrainConfig's own checks and submit a train job."""
        from fgo_studio.errors import ConfigError
        from trainers.train.config import TrainConfig

        if not config.get("dataset"):
            raise ConfigError("choose a dataset (the list shows the workspace's data/ folder) or type its path")
        # inside the workspace (or the --dataset it was started with); relative: to it or its data/
        config = {**config, "dataset": str(client_dataset(self.ctx.workspace, config["dataset"], (self.ctx.options.get("dataset"),)))}
        TrainConfig.from_dict({**config, "out": "."})  # the config's own checks; out is the job folder
        if nproc < 1:
            raise ConfigError(f"processes must be >= 1, got {nproc}")
        spec: dict[str, Any] = {"config": config}
        if nproc > 1:
            spec["nproc"] = int(nproc)
        rec = self.ctx.jobs.submit("train", spec, name=name)
        self.set_status(f"Started training job **{md_escape(rec.id)}**.")
        return rec

    def start_quickstart(self, episodes: int, steps: int, stamp: str | None = None):
        """Submit the Quickstart's generate job; its trainings follow when it finishes (:meth:`_chain`)."""
        from fgo_studio.errors import ConfigError

        if episodes < 1 or steps < 1:
            raise ConfigError(f"Quickstart needs demonstrations >= 1 and steps >= 1, got {episodes} and {steps}")
        plan = QuickstartPlan(episodes=int(episodes), steps=int(steps))
        stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
        out = self.ctx.data_dir / f"quickstart-{stamp}.zarr"
        spec = plan.generate_spec(out)
        rec = self.ctx.jobs.submit("generate", spec, name=f"qs-{stamp}-data")
        self.set_status(f"Quickstart **{md_escape(stamp)}** started: {episodes} demonstrations into `{md_escape(out.name)}`, "
                        f"then DP3 and FGO {steps} steps each (the estimate above follows the jobs).")
        return rec

    def _quickstart_clicked(self) -> None:
        from viewers.widgets.numbers import checked_int

        self.start_quickstart(checked_int(self.qs_episodes.value, "Demos", 1, 500),
                              checked_int(self.qs_steps.value, "Steps per policy", 1, 200_000))

    def _chain(self, recs: list[Any]) -> None:
        """Submit the two trainings of every finished Quickstart generate job that has none yet."""
        from trainers.run_folder import read_json

        ids = {r.id for r in recs}
        for r in recs:
            if r.kind != "generate" or r.state != "finished" or not (r.id.startswith("qs-") and r.id.endswith("-data")):
                continue
            stamp = r.id[len("qs-") : -len("-data")]
            todo = [p for p in (DEFAULT_BASELINE, DEFAULT_METHOD) if f"qs-{stamp}-{p}" not in ids]
            if not todo:
                continue
            spec = read_json(Path(r.run_dir) / "spec.json", "job spec")
            plan = QuickstartPlan.from_spec(spec.get("quickstart"))
            steps = plan.steps
            for p in todo:
                self.ctx.jobs.submit("train", {"config": plan.train_config(p, spec["config"]["out"])},
                                     name=f"qs-{stamp}-{p}")
            self.ctx.notify("Quickstart", f"Dataset ready; training DP3 and FGO ({steps} steps each).", color="blue")

    def cancel_job(self, job_id: str) -> None:
        rec = self.ctx.jobs.cancel(job_id)
        self.set_status(f"Cancelling **{md_escape(job_id)}** ({rec.state}).")

    def resume_job(self, job_id: str) -> None:
        rec = self.ctx.jobs.resume(job_id)
        self.set_status(f"Resumed **{md_escape(job_id)}** ({rec.state}).")

    # --- refresh (refresh thread) -------------------------------------------------------------------
    def refresh(self) -> None:
        """Tick the manager, tail every job's events, update rows, plots and the other tabs' pickers."""
        recs = self.ctx.jobs.tick()
        self._chain(recs)
        if any(r.kind == "generate" and r.id.startswith("qs-") for r in recs):
            recs = self.ctx.jobs.list(refresh=False)
        finished_now = []
        for order, r in enumerate(recs):
            if r.id not in self.tracks:
                self.tracks[r.id] = JobTrack(r.run_dir, r.kind)
            self.tracks[r.id].update()
            prev = self.records.get(r.id)
            if r.state == "finished" and (prev is None or prev.state != "finished"):
                finished_now.append(r)
            if r.id not in self.rows:
                with self.jobs_folder:
                    self.rows[r.id] = _JobRow(self.server.gui, r, lambda i: self._queue(self.cancel_job, i),
                                              lambda i: self._queue(self.resume_job, i), order=-float(r.created))
            self.rows[r.id].show(r, self.tracks[r.id])
        for gone in set(self.rows) - {r.id for r in recs}:
            self.rows.pop(gone).remove()
        self.records = {r.id: r for r in recs}
        if finished_now and self.refreshes > 0:  # (the first refresh only finds what the pickers listed at build)
            self._refresh_pickers()
        self._update_summary(recs)
        self._update_quickstart(recs)
        self._plot_selected()
        self.refreshes += 1

    def _refresh_pickers(self) -> None:
        """New datasets or checkpoints: every tab's path pickers list them (no page reload)."""
        for p in self.ctx.panels:
            for v in list(vars(p).values()):
                if isinstance(v, PathPicker):
                    try:
                        v.refresh()
                    except Exception:  # noqa: BLE001
                        log.debug("picker refresh failed", exc_info=True)

    def _update_summary(self, recs: list[Any]) -> None:
        trains = [r.id for r in recs if r.kind == "train"]
        options = ("(none)", *trains) if trains else ("(none)",)
        running = [r.id for r in recs if r.kind == "train" and r.state == "running"]
        current = self.plot_job.value
        if tuple(self.plot_job.options) != options:
            self.plot_job.options = options
        if self._user_picked and current in options and current != "(none)":
            want = current
        else:  # follow the newest running training, else the newest one
            want = (running or trains or ["(none)"])[-1]
        if self.plot_job.value != want:
            self.plot_job.value = want
        counts = {s: sum(r.state == s for r in recs) for s in STATE_COLORS}
        text = (f"**{len(recs)} jobs** in `{md_escape(str(self.ctx.runs_dir))}`: " + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
                if recs else f"No jobs yet in `{md_escape(str(self.ctx.runs_dir))}`.")
        if self.summary.content != text:
            self.summary.content = text

    def _plot_selected(self, force: bool = False) -> None:
        job = self.plot_job.value
        track = self.tracks.get(job)
        if track is None:
            return
        key = (job, len(track.loss), len(track.val))
        if key == self._plotted and not force:
            return
        self._plotted = key
        if track.loss:
            a = np.asarray(track.loss, dtype=np.float64)
            self.loss_plot.set_data(a[:, 0], a[:, 1])
        if track.val:
            v = np.asarray(track.val, dtype=np.float64)
            self.val_plot.set_data(v[:, 0], v[:, 1])

    def _update_estimate(self) -> None:
        """The estimate of a Quickstart not started yet, at the speeds measured here (refused values say so)."""
        from fgo_studio.errors import ConfigError
        from viewers.widgets.numbers import checked_int

        if getattr(self, "quickstart", None) is not None and not self.quickstart.done:
            return  # a running Quickstart's live estimate is shown (_update_quickstart)
        try:
            eps = checked_int(self.qs_episodes.value, "Demos", 1, 500)
            steps = checked_int(self.qs_steps.value, "Steps per policy", 1, 200_000)
        except ConfigError as e:
            self.qs_estimate.content = f"**Error:** {md_escape(str(e))}"
            return
        speed = load_speed(self.ctx.runs_dir)
        plan = QuickstartPlan(episodes=eps, steps=steps)
        self.qs_estimate.content = (f"Expected time: about **{fmt_duration(plan.estimate_s(speed))}** "
                                    f"({eps} demonstrations, then {steps} steps at batch {plan.batch_size} for each policy, "
                                    f"one job at a time; speeds {speed.source}).")

    def _update_quickstart(self, recs: list[Any]) -> None:
        """The newest Quickstart: its live estimate while it runs, its summary line once it has ended."""
        stamps = sorted({r.id[len("qs-"):].rsplit("-", 1)[0] for r in recs if r.id.startswith("qs-") and r.id.endswith("-data")})
        if not stamps:
            return
        was = getattr(self, "quickstart", None)
        if was is not None and was.done and was.stamp == stamps[-1] and all(
                (self.records[i].state if i in self.records else "waiting") == was.states[k]
                for k, i in ((k, f"qs-{was.stamp}-{k}") for k in ("data", *POLICIES))):
            return  # ended and unchanged: no need to walk its folders for the disk again
        prog = progress(stamps[-1], self.records, self.tracks, base=load_speed(self.ctx.runs_dir))
        self.quickstart = prog
        if not prog.done:
            text = estimate_markdown(prog)
            if self.qs_estimate.content != text:
                self.qs_estimate.content = text
        else:
            if was is not None and not was.done and was.stamp == prog.stamp and len(prog.checkpoints) == 2:
                save_speed(self.ctx.runs_dir, prog.speed, prog.stamp)  # the next estimate starts from these
            text = summary_markdown(prog, self.ctx.workspace)
            if self.status is not None and self.status.content.startswith(f"Quickstart **{md_escape(prog.stamp)}** started"):
                self.set_status(text)  # the "started ..." line ends with its job
            if self.qs_summary.content != text:
                self.qs_summary.content = text
            if was is not None and not was.done:
                self._update_estimate()  # back to the estimate of a next Quickstart
