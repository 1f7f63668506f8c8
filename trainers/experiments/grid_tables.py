"""The paper's table layouts from a grid's cell files (``fgo-studio grid``, ``fgo-studio results``).

Input: a grid folder (``OUT`` of ``fgo-studio grid``, or a copy under ``results/<name>/`` made by
``--publish``) holding ``grid.json`` and ``cells/<task>/<spec>/seed_<s>/results.json``. Every
number of the output is computed from those files alone, in a fixed order with fixed formats,
so the output is byte-identical for the same files.

Tables (mean ± sample standard deviation over training seeds of each seed's number; n = seeds):

- success (%) per task and the average over tasks (the paper's Tables 1–2, S1–S3), and the paper's
  own figures for the same rows and tasks beside it (:data:`PAPER_SUCCESS`);
- ATV and JerkRMS per task (Tables 3, S4), of the reported checkpoint;
- cost (Table 4): training wall time (summed over the attempts of a resumed training), inference
  latency per chunk, evaluation wall time;
- per seed: the reported step and its success;
- success against training step (every periodic evaluation), and the last validation loss.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fgo_studio.errors import ConfigError

PAPER_SUCCESS: dict[tuple[str, str], tuple[float, float, str]] = {
    **{(t, m): v for m, row in {
        "dp3": ((88.7, 4.2), (72.0, 2.0), (64.7, 1.2), (36.7, 1.2)),
        "dit": ((90.7, 4.2), (68.7, 7.6), (64.7, 3.1), (34.7, 2.3)),
        "freqpolicy": ((89.3, 1.2), (71.3, 1.2), (63.3, 2.3), (36.0, 3.5)),
        "fgo": ((92.7, 3.1), (79.3, 3.1), (66.0, 0.0), (36.7, 3.1)),
    }.items() for t, v in zip(("lift", "stack", "can", "square"), [(*x, "Table 1") for x in row])},
    **{(t, m): v for m, row in {
        "dp3+lowpass4": ((86.0, 5.3), (66.0, 4.0), (62.7, 4.6), (20.7, 4.2)),
        "dp3+lowpass8": ((88.0, 3.5), (69.3, 5.0), (61.3, 2.3), (20.7, 3.1)),
        "dp3+ensemble": ((85.3, 4.6), (69.3, 1.2), (62.0, 2.0), (10.7, 6.4)),
    }.items() for t, v in zip(("lift", "stack", "can", "square"), [(*x, "Table S3") for x in row])},
}
"""``{(task, method spec): (success mean %, std %, table)}`` as printed in the paper (3 seeds, 50
episodes, best checkpoint; RTX 4090, 3000 epochs)."""


@dataclass(frozen=True)
class Grid:
    name: str
    doc: dict[str, Any]
    """grid.json."""
    cells: tuple[dict[str, Any], ...]
    """Every cell's results.json, sorted by (task, method, seed)."""
    files: tuple[str, ...]
    """The files read, relative to the grid folder."""

    @property
    def tasks(self) -> list[str]:
        found = {c["task"] for c in self.cells}
        return [t for t in self.doc.get("tasks", []) if t in found] + sorted(found - set(self.doc.get("tasks", [])))

    @property
    def methods(self) -> list[str]:
        found = {c["method"] for c in self.cells}
        return [m for m in self.doc.get("methods", []) if m in found] + sorted(found - set(self.doc.get("methods", [])))


def is_grid(folder: Path) -> bool:
    return (folder / "grid.json").is_file()


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path.as_posix()}: cannot read it as JSON ({e})") from e


CELL_KEYS = {"task": str, "method": str, "label": str, "seed": int, "protocol": str, "selected_step": int, "aggregate": dict,
             "evals": list, "wall_s": dict, "train_steps": int}


def read_grid(folder: Path) -> Grid:
    """Read ``grid.json`` and every cell's ``results.json`` under ``folder``; bad files raise ConfigError naming them."""
    from trainers.experiments.cell import CELL_KIND

    folder = Path(folder)
    doc = _read(folder / "grid.json")
    if not isinstance(doc, dict) or doc.get("kind") != "fgo-studio grid":
        raise ConfigError(f"{(folder / 'grid.json').as_posix()}: expected the grid.json of `fgo-studio grid`")
    cells, files = [], ["grid.json"]
    for p in sorted(folder.glob("cells/*/*/seed_*/results.json")):
        c = _read(p)
        if not isinstance(c, dict) or c.get("kind") != CELL_KIND:
            raise ConfigError(f"{p.as_posix()}: expected a grid cell's results.json (kind {CELL_KIND!r})")
        for k, t in CELL_KEYS.items():
            if not isinstance(c.get(k), t) or (t is int and isinstance(c.get(k), bool)):
                raise ConfigError(f"{p.as_posix()}: expected {k!r} to be {t.__name__}, found {type(c.get(k)).__name__}")
        if c["protocol"] != doc.get("protocol"):
            raise ConfigError(f"{p.as_posix()}: protocol {c['protocol']!r} differs from the grid's {doc.get('protocol')!r}")
        cells.append(c)
        files.append(p.relative_to(folder).as_posix())
    cells.sort(key=lambda c: (c["task"], c["method"], c["seed"]))
    return Grid(folder.name, doc, tuple(cells), tuple(files))


# ----------------------------------------------------------------------------------------------


def over_seeds(xs: list[float]) -> dict[str, float]:
    """Mean and sample std (ddof 1; 0 for one seed) and n."""
    from trainers.experiments.results import _over_seeds

    return _over_seeds(xs) if xs else {"mean": math.nan, "std": math.nan, "n": 0}


def _of(grid: Grid, task: str, method: str) -> list[dict[str, Any]]:
    return [c for c in grid.cells if c["task"] == task and c["method"] == method]


def _agg(c: dict[str, Any], key: str) -> float:
    v = c["aggregate"].get(key, {}).get("mean")
    return math.nan if v is None else float(v)


def stat(grid: Grid, task: str, method: str, key: str, scale: float = 1.0) -> dict[str, float]:
    """Mean ± std over seeds of each cell's reported aggregate ``key`` mean, times ``scale``."""
    return over_seeds([scale * _agg(c, key) for c in _of(grid, task, method)])


def success_table(grid: Grid) -> dict[str, dict[str, Any]]:
    """``{method: {task: stat, ..., "average": mean over tasks or NaN}}`` of success in %."""
    out = {}
    for m in grid.methods:
        row: dict[str, Any] = {t: stat(grid, t, m, "success_rate", 100.0) for t in grid.tasks}
        means = [row[t]["mean"] for t in grid.tasks]
        row["average"] = sum(means) / len(means) if means and all(math.isfinite(x) for x in means) else math.nan
        out[m] = row
    return out


def _label(grid: Grid, method: str) -> str:
    return next((c["label"] for c in grid.cells if c["method"] == method), method)


def grid_markdown(grid: Grid, title: str | None = None, rel: str | None = None, meta: dict[str, str] | None = None) -> str:
    """The tables of one grid as Markdown (no marker line; ``fgo-studio results`` adds it)."""
    from trainers.experiments.results import NA, _cell, _f, _ms

    meta = meta or {}
    doc, tasks, methods = grid.doc, grid.tasks, grid.methods
    p = doc.get("protocol_settings", {})
    lines = [f"# {meta.get('title') or title or grid.name}", ""]
    if meta.get("command"):
        lines += ["```bash", meta["command"], "```", ""]
    lines += [f"- Protocol: **{doc.get('protocol')}**: {p.get('description', '')}",
              "- Protocol settings: " + ", ".join(f"{k} {json.dumps(p[k])}" for k in sorted(p) if k not in ("name", "description")),
              f"- Code: `{meta.get('code') or doc.get('code', 'unknown')}`",
              f"- Machine: {meta.get('machine') or 'not recorded'}",
              f"- Cells: {len(grid.cells)} (tasks {', '.join(tasks) or 'none'}; methods {', '.join(methods) or 'none'}; "
              f"seeds {', '.join(str(s) for s in sorted({c['seed'] for c in grid.cells})) or 'none'})"]
    if rel is not None:
        lines.append(f"- Results: [`grid.json`]({rel}/grid.json) and {len(grid.files) - 1} cell files under [`cells/`]({rel}/cells)")
    lines.append("")
    if not grid.cells:
        return "\n".join([*lines, "No finished cells yet.", ""])

    succ = success_table(grid)
    head = ["method", *tasks, "average"]
    lines += ["## Success (%)", "",
              "Mean ± standard deviation over training seeds of the reported checkpoint's success rate "
              f"({p.get('select', '?')} of the periodic evaluations, {p.get('episodes', '?')} episodes each); n = seeds.", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells = [_cell(_label(grid, m))]
        cells += [f"{_ms(succ[m][t], 1)} (n={succ[m][t]['n']})" if succ[m][t]["n"] else "—" for t in tasks]
        cells.append(_f(succ[m]["average"], 1))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "The paper's figures for the same rows (3 seeds, 50 episodes, 3000 epochs on an RTX 4090; "
              "Table 1 and Table S3):", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        vals = [PAPER_SUCCESS.get((t, m)) for t in tasks]
        cells = [_cell(_label(grid, m)), *(f"{v[0]:.1f} ± {v[1]:.1f}" if v else NA for v in vals)]
        cells.append(f"{sum(v[0] for v in vals) / len(vals):.1f}" if vals and all(vals) else NA)
        lines.append("| " + " | ".join(cells) + " |")

    head = ["method", *(f"{t}: ATV / JerkRMS" for t in tasks)]
    lines += ["", "## Smoothness", "",
              "ATV (action units per control step, first 32 commands) and JerkRMS (rad/s³, joint positions over the first 32 "
              "control steps) of the reported checkpoint; mean ± std over seeds.", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        cells = [_cell(_label(grid, m))]
        cells += [f"{_ms(stat(grid, t, m, 'atv'), 4)} / {_ms(stat(grid, t, m, 'jerk_rms'), 2)}" if _of(grid, t, m) else "—"
                  for t in tasks]
        lines.append("| " + " | ".join(cells) + " |")

    head = ["task", "method", "training steps", "training (min)", "latency (ms/chunk)", "evaluation (min)", "per seed: step / success (%)"]
    lines += ["", "## Cost and per seed", "",
              "Training time is the wall time of the training (all attempts of a resumed run), mean over seeds; cells that "
              "share a training (a method and its post-hoc smoothers) show the same one. Latency is the mean time of one "
              "controller call (one chunk) in the evaluation, mean over seeds"
              + (f" (episodes evaluated at once: {', '.join(map(str, batches))}; above 1 the latency is that of one batched "
                 "call for all of them)" if (batches := sorted({int(c.get('eval_batch', 1)) for c in grid.cells})) != [1] else "")
              + ".", "",
              "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in tasks:
        for m in methods:
            cs = _of(grid, t, m)
            if not cs:
                continue
            tr = over_seeds([float(c["wall_s"].get("train", math.nan)) / 60.0 for c in cs])
            ev = over_seeds([float(c["wall_s"].get("eval", math.nan)) / 60.0 for c in cs])
            steps = ", ".join(sorted({str(c["train_steps"]) for c in cs}))
            each = "; ".join(f"s{c['seed']}: {c['selected_step']} / {_f(100.0 * _agg(c, 'success_rate'), 1)}" for c in cs)
            lines.append(f"| {t} | {_cell(_label(grid, m))} | {steps} | {_ms(tr, 1)} | {_ms(stat(grid, t, m, 'latency_ms'), 1)} "
                         f"| {_ms(ev, 1)} | {each} |")

    lines += ["", "## Success against training step", "",
              "Every periodic evaluation (mean success over seeds, %), and the last validation loss of the training (mean over "
              "seeds), to judge convergence.", ""]
    for t in tasks:
        steps = sorted({e["step"] for c in grid.cells if c["task"] == t for e in c["evals"]})
        head = ["method", *(f"step {s}" for s in steps), "last val loss"]
        lines += [f"**{t}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for m in methods:
            cs = _of(grid, t, m)
            if not cs:
                continue
            row = [_cell(_label(grid, m))]
            for s in steps:
                xs = [100.0 * float(e["aggregate"]["success_rate"]["mean"]) for c in cs for e in c["evals"] if e["step"] == s]
                row.append(_f(sum(xs) / len(xs), 1) if xs else "—")
            vals = [float(c["val_loss"][-1][1]) for c in cs if c.get("val_loss")]
            row.append(_f(sum(vals) / len(vals), 4) if vals else NA)
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    if meta.get("notes"):
        lines += ["## Notes", "", meta["notes"].strip(), ""]
    return "\n".join(lines)


def index_row(grid: Grid, meta: dict[str, str]) -> str:
    """One line of docs/results/index.md's grid table."""
    from trainers.experiments.results import _cell, _f

    succ = success_table(grid) if grid.cells else {}
    best = ", ".join(f"{_label(grid, m)} {_f(r['average'], 1)}" for m, r in succ.items())
    return (f"| [{_cell(meta.get('title') or grid.name)}]({grid.name}.md) | {grid.doc.get('protocol')} | "
            f"{', '.join(grid.tasks)} | {len(grid.cells)} | {_cell(best) or 'none'} |")


INDEX_HEAD = ["| grid | protocol | tasks | cells | average success (%) |", "|---|---|---|---|---|"]


def grid_figures(grid: Grid, folder: Path) -> list[Path]:
    """Per task: ``success_vs_jerk_<task>.png`` (the trade-off, mean ± std over seeds),
    ``success_vs_step_<task>.png`` (every periodic evaluation) and ``val_loss_<task>.png`` (one line
    per training, mean over seeds) into ``folder``; returns the files written."""
    from trainers.experiments.plots import plot_success_vs_step, plot_tradeoff, plot_val_loss

    written = []
    title = f"grid {grid.name}, protocol {grid.doc.get('protocol')}"
    for t in grid.tasks:
        methods = [m for m in grid.methods if _of(grid, t, m)]
        points = []
        for m in methods:
            s, j = stat(grid, t, m, "success_rate"), stat(grid, t, m, "jerk_rms")
            points.append({"method": _label(grid, m), "success_mean": s["mean"], "success_std": s["std"], "jerk_mean": j["mean"],
                           "jerk_std": j["std"]})
        written.append(plot_tradeoff(points, folder / f"success_vs_jerk_{t}.png", f"{t}, {title} (mean ± std over seeds)"))
        curve = {}
        for m in methods:
            cs = _of(grid, t, m)
            pts = []
            for s in sorted({e["step"] for c in cs for e in c["evals"]}):
                es = [e["aggregate"] for c in cs for e in c["evals"] if e["step"] == s]
                sc, jr = over_seeds([a["success_rate"]["mean"] for a in es]), over_seeds([a["jerk_rms"]["mean"] for a in es])
                pts.append({"step": s, "episodes": int(es[0]["success_rate"]["n"]), "success_mean": sc["mean"], "success_err": sc["std"],
                            "jerk_mean": jr["mean"], "jerk_std": jr["std"], "jerk_err": jr["std"]})
            curve[_label(grid, m)] = pts
        written.append(plot_success_vs_step(curve, folder / f"success_vs_step_{t}.png", f"{t}, {title} (± std over seeds)"))
        losses = {}
        for m in methods:
            by_step: dict[int, list[float]] = {}
            for c in _of(grid, t, m):
                for step, v in c.get("val_loss", []):
                    by_step.setdefault(int(step), []).append(float(v))
            steps = sorted(by_step)
            losses[_label(grid, m)] = (steps, [sum(by_step[s]) / len(by_step[s]) for s in steps])
        written.append(plot_val_loss(losses, folder / f"val_loss_{t}.png", f"{t}, {title} (mean over seeds)"))
    return written
