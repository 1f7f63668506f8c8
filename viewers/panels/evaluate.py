"""The "Evaluate" tab: start evaluation jobs, compare their results, and play their rollouts back.

- **New evaluation**: tick any checkpoints of the workspace (the list follows new trainings),
  set episodes, seed and an optional step cap, tick baselines (none, ``lowpass4``,
  ``lowpass8``, ``ensemble``). One ``eval`` job runs per baseline, every checkpoint on the same
  seeds (``trainers.evaluate.runner``); each job's folder keeps ``results.json`` and every episode
  under ``rollouts/``.
- **Progress**: one line per queued or running evaluation of this tab (percent, episodes, ETA;
  :class:`viewers.studio.jobs_view.TabJobs`), gone when it ends.
- **Results**: one row per checkpoint and baseline of every finished evaluation: success rate,
  ATV, JerkRMS and latency as mean ± std with n, read from the job's ``results.json``; beside
  it a bar chart of JerkRMS and success. A checkpoint shows as its short label
  (``qs-1345-fgo/latest``, :mod:`viewers.widgets.checkpoint_label`), the full path on hover.
- **Rollout playback**: pick an episode; its stored states play in the scene (sim worker, at the
  control rate) with the executed end-effector path and the chunk planned at that step drawn.

A 1 Hz thread (``studio-eval``) looks for new checkpoints and finished evaluations; loading a
rollout runs on the compute worker.
"""

from __future__ import annotations

import html
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from viewers.panels.base import PlayingPanel
from viewers.widgets.numbers import checked_int, range_text, watch
from viewers.studio.jobs_view import TabJobs
from viewers.widgets.checkpoint_label import checkpoint_cell, checkpoint_label, run_label
from viewers.widgets.path_picker import find_checkpoints
from viewers.widgets.status import md_escape

log = logging.getLogger(__name__)

BASELINES = ("none", "lowpass4", "lowpass8", "ensemble")
REFRESH_S = 1.0
TICKER = "evaluate-rollout"
NO_ROLLOUT = "(none)"
MAX_EPISODES = 1000
"""Most evaluation episodes per checkpoint the form accepts."""
PATH_COLOR = (40, 160, 60)
CHUNK_COLOR = (240, 120, 20)


def result_rows(job_id: str, results: dict[str, Any]) -> list[dict[str, Any]]:
    """Table rows of one evaluation's results: method, checkpoint and the formatted metrics with n."""
    from fgo_studio.metrics import format_mean_std

    rows = []
    for c in results.get("checkpoints", []):
        a = c["aggregate"]
        base = results.get("baseline", "none")
        rows.append({
            "job": job_id,
            "method": f"{c['policy']}{'' if base == 'none' else ' + ' + base}",
            "checkpoint": checkpoint_label(c["checkpoint"], compact=True),
            "checkpoint_path": str(c["checkpoint"]),
            "step": c.get("step"),
            "success": format_mean_std(a["success_rate"], 1, scale=100.0),
            "atv": format_mean_std(a["atv"], 4),
            "jerk_rms": format_mean_std(a["jerk_rms"], 2),
            "latency_ms": format_mean_std(a["latency_ms"], 1),
            "n": int(a["success_rate"]["n"]),
            "jerk_mean": float(a["jerk_rms"]["mean"]),
            "success_mean": float(a["success_rate"]["mean"]),
        })
    return rows


TABLE_CSS = ("<style>.fgo-results{border-collapse:collapse;width:100%;font-size:0.8em;line-height:1.25}"
             ".fgo-results th,.fgo-results td{padding:3px 2px;border-bottom:1px solid rgba(128,128,128,0.3);"
             "vertical-align:top}.fgo-results th{text-align:left;font-weight:600}"
             ".fgo-results td.num{text-align:right}.fgo-results td.run{max-width:10em}"
             ".fgo-results .ck{display:block;opacity:0.75;white-space:nowrap;overflow:hidden;text-overflow:ellipsis}</style>")
"""Compact cells so the table fits the control panel (issue #27: it needed a sideways scroll): the
first column is at most 10em wide, a longer checkpoint label ends in "…" (the full path is its hover
text), and a mean ± std breaks before the ``±`` only."""
NO_RESULTS = "<div style='font-size:0.8em;color:#888'>No finished evaluations yet.</div>"


def _mean_std_cell(text: str) -> str:
    """``0.0123 ± 0.0021`` with a no-break space after ``±``, so a narrow cell breaks before ``±`` only."""
    return html.escape(text).replace("± ", "±&nbsp;")


def results_html(rows: list[dict[str, Any]]) -> str:
    """The results table (HTML): method above its checkpoint's short label (full path and step on
    hover), then success, ATV, JerkRMS and latency as mean ± std, and n."""
    if not rows:
        return NO_RESULTS
    head = ("<tr><th>method · checkpoint</th><th>success (%)</th><th>ATV</th><th>JerkRMS (rad/s³)</th>"
            "<th>latency (ms)</th><th>n</th></tr>")
    body = "".join(
        f"<tr><td class='run'><b>{html.escape(r['method'])}</b><br><span class='ck'>"
        f"{checkpoint_cell(r.get('checkpoint_path', r['checkpoint']), r.get('step'))}</span></td>"
        + "".join(f"<td class='num'>{_mean_std_cell(r[k])}</td>" for k in ("success", "atv", "jerk_rms", "latency_ms"))
        + f"<td class='num'>{int(r['n'])}</td></tr>" for r in rows)
    return f"{TABLE_CSS}<table class='fgo-results'><thead>{head}</thead><tbody>{body}</tbody></table>"


def bars_html(rows: list[dict[str, Any]]) -> str:
    """Horizontal bars, JerkRMS (scaled to the largest) beside success rate (0–100 %), per row."""
    if not rows:
        return "<div style='font-size:0.8em;color:#888'>No results yet.</div>"
    top = max(r["jerk_mean"] for r in rows) or 1.0
    out = ["<div style='font-size:0.75em;line-height:1.2'>",
           "<div><span style='color:#d62728'>■</span> JerkRMS (lower is smoother) "
           "<span style='color:#2ca02c'>■</span> success</div>"]
    for r in rows:
        jw, sw = 100.0 * r["jerk_mean"] / top, 100.0 * r["success_mean"]
        out.append(
            f"<div style='margin-top:4px' title='{html.escape(r.get('checkpoint_path', r['checkpoint']), quote=True)}'>"
            f"{html.escape(r['method'])} · {html.escape(r['checkpoint'])}</div>"
            f"<div style='display:flex;gap:4px'>"
            f"<div style='flex:1;background:#eee'><div class='jerk-bar' style='width:{jw:.1f}%;background:#d62728;"
            f"color:white;white-space:nowrap'>{r['jerk_mean']:.1f}</div></div>"
            f"<div style='flex:1;background:#eee'><div class='success-bar' style='width:{sw:.1f}%;background:#2ca02c;"
            f"color:white;white-space:nowrap'>{sw:.0f} %</div></div></div>")
    out.append("</div>")
    return "".join(out)


class EvaluatePanel(PlayingPanel):
    """Evaluation form, results table and bars, rollout playback.

    Attributes:
        results: ``{eval job id: results dict}`` of the finished evaluations found.
        rows: the table rows shown.
        rollout: the loaded rollout's arrays (``trainers.evaluate.runner.ROLLOUT_KEYS``), or ``None``.
        frame: the rollout frame shown.
    """

    title = "Evaluate"
    ticker = TICKER

    def build(self) -> None:
        gui = self.server.gui
        self.results: dict[str, dict[str, Any]] = {}
        self.rows: list[dict[str, Any]] = []
        self.rollout: dict[str, np.ndarray] | None = None
        self.frame = 0
        self.refreshes = 0
        self._rollouts: dict[str, tuple[Path, dict[str, Any]]] = {}
        self._ckpt_boxes: dict[str, Any] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._nodes: dict[str, Any] = {}

        with gui.add_folder("New evaluation"):
            self.ckpt_folder = gui.add_folder("Checkpoints")
            with self.ckpt_folder:
                self.no_ckpt = gui.add_markdown("No checkpoints in the workspace yet (train first).")
            self.typed_ckpts = gui.add_text("More checkpoints", initial_value="", hint="Comma-separated .pt paths.")
            # no min/max: viser would clamp a typed -3 to 1 without a word (viewers.widgets.numbers)
            self.episodes = gui.add_number("Episodes", initial_value=20, step=1, hint=f"Episodes per checkpoint, {range_text(1, MAX_EPISODES)}.")
            self.seed = gui.add_number("Seed", initial_value=0, min=0, step=1, hint="Episode i uses seed + i, for every checkpoint.")
            self.max_steps = gui.add_number("Max steps", initial_value=0, min=0, step=1, hint="0 = the task's episode length.")
            self.baseline_boxes = {b: gui.add_checkbox(f"Baseline: {b}", initial_value=b == "none") for b in BASELINES}
            self.start_button = gui.add_button("Start evaluation")
        self.add_status("")
        # one progress line per queued or running evaluation (kind, %, episodes, ETA), gone when it ends
        self.job_lines = TabJobs(gui, lambda r: r.kind == "eval")
        watch(self.episodes, "Episodes", self.show_error, 1, MAX_EPISODES, on_ok=self._clear_field_error)
        self._running_shown: list[str] = []
        with gui.add_folder("Results"):
            self.table = gui.add_html(NO_RESULTS)
            self.bars = gui.add_html(bars_html([]))
        with gui.add_folder("Rollout playback"):
            self.rollout_pick = gui.add_dropdown("Episode", options=(NO_ROLLOUT,), initial_value=NO_ROLLOUT)
            self.frame_slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.play_button = gui.add_button("Play", disabled=True)
            self.rollout_text = gui.add_markdown("")

        # submitting spawns processes: off viser's callback thread
        self.start_button.on_click(lambda _: threading.Thread(target=self._start_clicked, name="studio-eval-submit", daemon=True).start())
        self.rollout_pick.on_update(lambda e: e.client is not None and self._pick_rollout(self.rollout_pick.value))

        @self.frame_slider.on_update
        def _(event) -> None:
            if event.client is not None and self.rollout is not None:
                self.submit(self.show_frame, int(self.frame_slider.value))

        self.play_button.on_click(lambda _: self.toggle_play())

    # --- life cycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="studio-eval", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.refresh()
            except Exception:  # noqa: BLE001
                log.exception("Evaluate: refresh failed")
            self._stop.wait(REFRESH_S)

    # --- evaluation jobs ----------------------------------------------------------------------------
    def _clear_field_error(self) -> None:
        """A corrected field: drop the error line it caused."""
        if self.status is not None and self.status.last_error and self.status.last_error.startswith("Episodes "):
            self.status.clear_error()
            self.set_status("")

    def selected_checkpoints(self) -> list[str]:
        picked = [path for path, box in self._ckpt_boxes.items() if box.value]
        picked += [p.strip() for p in self.typed_ckpts.value.split(",") if p.strip()]
        return picked

    def _start_clicked(self) -> None:
        try:
            episodes = checked_int(self.episodes.value, "Episodes", 1, MAX_EPISODES)
            self.start_evaluation(self.selected_checkpoints(), episodes, int(self.seed.value),
                                  [b for b, box in self.baseline_boxes.items() if box.value], int(self.max_steps.value) or None)
        except Exception as e:  # noqa: BLE001 - validation errors go to the status line
            self.show_error(e)

    def start_evaluation(self, checkpoints: list[str], episodes: int, seed: int, baselines: list[str],
                         max_steps: int | None = None) -> list[Any]:
        """Validate with EvalConfig's own checks and submit one eval job per baseline."""
        from fgo_studio.errors import ConfigError
        from trainers.evaluate.runner import EvalConfig

        if not baselines:
            raise ConfigError(f"tick at least one baseline; available: {list(BASELINES)}")
        from viewers.studio.paths import client_checkpoint

        # inside the workspace, relative to it or its runs/, files that look like checkpoints
        checkpoints = [str(client_checkpoint(self.ctx.workspace, c)) for c in checkpoints]
        stamp = time.strftime("%Y%m%d-%H%M%S")
        recs = []
        for b in baselines:
            name = f"eval-{stamp}-{b}"
            cfg = {"checkpoints": list(checkpoints), "episodes": int(episodes), "seed": int(seed), "baseline": b,
                   "out": str(self.ctx.runs_dir / name / "results.json"), "threads": 1, "max_steps": max_steps}
            EvalConfig.from_dict(cfg)  # the config's own checks (no checkpoint, episodes < 1, ...)
            recs.append(self.ctx.jobs.submit("eval", {"config": cfg}, name=name))
        self.set_status(f"Started {len(recs)} evaluation job(s): " + ", ".join(md_escape(r.id) for r in recs))
        return recs

    # --- refresh (studio-eval thread) ---------------------------------------------------------------
    def refresh(self) -> None:
        """New checkpoints into the form; finished evaluations into the table, bars and episode list."""
        from trainers.run_folder import read_json

        self._refresh_checkpoints()
        changed = False
        running = []
        recs = self.ctx.jobs.tick()  # settles ended jobs (whichever tabs are built)
        self.job_lines.update(recs)
        for r in recs:
            if r.kind != "eval":
                continue
            if r.state in ("queued", "running"):
                running.append(r.id)
            if r.state != "finished" or r.id in self.results:
                continue
            try:
                spec = read_json(Path(r.run_dir) / "spec.json", "job spec")
                self.results[r.id] = read_json(spec["config"]["out"], "evaluation results")
            except Exception as e:  # noqa: BLE001 - a broken results file: show why, keep going
                log.warning("Evaluate: cannot read the results of %s: %s", r.id, e)
                self.results[r.id] = {"checkpoints": [], "error": str(e)}
            changed = True
            for ci, c in enumerate(self.results[r.id].get("checkpoints", [])):
                for ep in c.get("episodes", []):
                    if "rollout" in ep:
                        label = f"{r.id} · {c['policy']} #{ci} · seed {ep['seed']} · {'success' if ep['success'] else 'fail'}"
                        self._rollouts[label] = (Path(r.run_dir) / ep["rollout"], ep)
        if changed:
            self.rows = [row for job, res in sorted(self.results.items(), reverse=True) for row in result_rows(job, res)]
            with self.server.atomic():
                self.table.content = results_html(self.rows)
                self.bars.content = bars_html(self.rows)
                options = (NO_ROLLOUT, *sorted(self._rollouts, reverse=True))
                current = self.rollout_pick.value
                self.rollout_pick.options = options
                self.rollout_pick.value = current if current in options else NO_ROLLOUT
        if running and not (self.status and self.status.last_error):
            self.set_status(f"Running: {', '.join(md_escape(j) for j in running)} (progress below).")
        elif self._running_shown and not running and self.status and self.status.content.startswith("Running:"):
            # the jobs ended: the line says so instead of "Running: ..." forever
            self.set_status(f"Finished: {', '.join(md_escape(j) for j in self._running_shown)} (results below).")
        self._running_shown = running
        self.refreshes += 1

    def _refresh_checkpoints(self) -> None:
        found = [str(p) for p in find_checkpoints(self.ctx.runs_dir) if p.name == "latest.pt"]
        new = [p for p in found if p not in self._ckpt_boxes]
        if not new:
            return
        gui = self.server.gui
        with self.ckpt_folder:
            for p in new:
                rel = Path(p).relative_to(self.ctx.runs_dir)
                self._ckpt_boxes[p] = gui.add_checkbox(run_label(rel.parts[0], compact=True), initial_value=False, hint=str(p))
        self.no_ckpt.visible = False

    # --- rollout playback ---------------------------------------------------------------------------
    def _pick_rollout(self, label: str) -> None:
        self.stop()
        if label in self._rollouts:
            self.compute(self.load_rollout, label)

    def load_rollout(self, label: str) -> None:
        """Read a stored episode (compute worker), then show its first frame (sim worker)."""
        from trainers.evaluate.runner import load_rollout

        path, ep = self._rollouts[label]
        arrays = load_rollout(path)
        self.submit(self._install, label, arrays, ep)

    def _install(self, label: str, arrays: dict[str, np.ndarray], ep: dict[str, Any]) -> None:
        expected = self.ctx.env.get_state().shape
        if arrays["states"].shape[1:] != expected:
            from fgo_studio.errors import ConfigError

            raise ConfigError(f"rollout {label!r} has states of shape {arrays['states'].shape[1:]}; the env needs {expected}")
        path = arrays["eef_pos"].astype(np.float32)
        scene = self.server.scene
        self._nodes["path"] = scene.add_line_segments("/evaluate/executed", np.stack([path[:-1], path[1:]], axis=1),
                                                      PATH_COLOR, thickness=0.003)
        n = arrays["chunks"].shape[1]
        self._nodes["chunk"] = scene.add_line_segments("/evaluate/planned", np.zeros((n - 1, 2, 3), np.float32),
                                                       CHUNK_COLOR, thickness=0.004)
        with self.server.atomic():
            self.frame_slider.max = max(1, len(arrays["states"]) - 1)
            self.frame_slider.disabled = False
            self.play_button.disabled = False
        self.rollout_text.content = (f"**{md_escape(label)}** · {len(arrays['actions'])} steps · "
                                     f"{len(arrays['chunks'])} planned chunks · JerkRMS {ep.get('jerk_rms', float('nan')):.2f}")
        self.rollout = arrays  # last: other threads that see a rollout also see its scene nodes
        self.show_frame(0)

    def chunk_at(self, k: int) -> int:
        """Index of the chunk planned last at or before control step ``k``."""
        steps = self.rollout["chunk_steps"]
        return int(max(0, np.searchsorted(steps, k, side="right") - 1))

    def show_frame(self, k: int) -> None:
        """Restore frame ``k`` of the rollout and draw the chunk planned for it (sim worker)."""
        r = self.rollout
        if r is None:
            return
        k = int(np.clip(k, 0, len(r["states"]) - 1))
        self.ctx.activate(self)
        self.ctx.env.set_state(r["states"][k])
        self.ctx.push_scene()
        pos = r["chunks"][self.chunk_at(k)][:, :3].astype(np.float32)
        self._nodes["chunk"].points = np.stack([pos[:-1], pos[1:]], axis=1)
        self.frame = k
        self.frame_slider.value = k

    def planned_points(self) -> np.ndarray:
        """The planned chunk's segments ``(N-1, 2, 3)`` as last sent to the browsers."""
        return np.asarray(self._nodes["chunk"].points, np.float64).copy()

    def play(self) -> None:
        """Play the loaded rollout from the current frame (from the start when at the last frame)."""
        if self.rollout is None:
            return
        self.ctx.activate(self)
        if self.frame >= len(self.rollout["states"]) - 1:
            self.submit(self.show_frame, 0)
        self._start_playing()

    def _tick(self) -> bool:
        if self.rollout is None or self.frame >= len(self.rollout["states"]) - 1:
            self._set_play_label("Play")
            return False
        self.show_frame(self.frame + 1)
        return True
