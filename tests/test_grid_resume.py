"""`fgo-studio grid` end to end (smoke protocol, Lift low-dim): a 2-cell grid is killed mid-way
(SIGKILL of a cell's process during its training) and resumes without redoing the finished cell;
the generated tables' numbers are the cells' files'. Real generation, training and evaluation."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # two real trainings, four evaluations and a resume: about a minute on an idle core


def _grid(out: Path) -> list[str]:
    return [sys.executable, "-m", "fgo_studio.cli", "grid", "--protocol", "smoke", "--tasks", "lift", "--methods", "dp3", "fgo",
            "--seeds", "0", "--parallel", "1", "--device", "cpu", "--out", str(out)]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _events(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def test_grid_killed_mid_way_resumes_without_redoing_finished_cells(tmp_path):
    out = tmp_path / "grid"
    fgo_run = out / "runs" / "lift" / "fgo" / "seed_0"
    pid_file = out / "jobs" / "groups" / "lift-fgo-s0.pid"
    driver = subprocess.Popen(_grid(out), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killed_at = None
    deadline = time.monotonic() + 240
    while driver.poll() is None and time.monotonic() < deadline:
        ck = [e for e in _events(fgo_run / "events.jsonl") if e["event"] == "checkpoint"]
        if ck and pid_file.exists():  # FGO's training wrote its first periodic checkpoint (step 20 of 40): kill it now
            pid = int(pid_file.read_text())
            os.kill(pid, signal.SIGSTOP)
            killed_at = max(e["step"] for e in _events(fgo_run / "events.jsonl") if e["event"] == "checkpoint")
            os.kill(pid, signal.SIGKILL)
            break
        time.sleep(0.005)
    log1, _ = driver.communicate(timeout=120)
    assert killed_at is not None, log1
    assert killed_at < 40, log1
    assert driver.returncode == 1, log1
    assert "run the same command again to resume" in log1 and "lift-fgo-s0" in log1

    dp3_cell = out / "cells" / "lift" / "dp3" / "seed_0"
    fgo_cell = out / "cells" / "lift" / "fgo" / "seed_0"
    assert (dp3_cell / "results.json").is_file() and not (fgo_cell / "results.json").exists()
    stamps = {p: p.stat().st_mtime_ns for p in dp3_cell.rglob("*.json")}
    jobs_before = sorted(p.name for p in (out / "jobs").iterdir() if (p / "job.json").exists())
    assert len(jobs_before) == 2

    again = subprocess.run(_grid(out), env=_env(), capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 cells, 1 already done" in again.stdout
    # the finished cell was not redone: no job for it, its files untouched
    jobs_after = sorted(p.name for p in (out / "jobs").iterdir() if (p / "job.json").exists())
    new_jobs = sorted(set(jobs_after) - set(jobs_before))
    assert len(new_jobs) == 1 and new_jobs[0].startswith("lift-fgo-s0-")
    assert {p: p.stat().st_mtime_ns for p in dp3_cell.rglob("*.json")} == stamps
    # the half-trained cell resumed from its checkpoint instead of starting over
    status = [e for e in _events(fgo_run / "events.jsonl") if e["event"] == "status"]
    assert [e["state"] for e in status] == ["started", "resumed", "finished"]
    assert status[1]["step"] == killed_at and status[2]["step"] == 40
    assert len(list((out / "data").glob("*.zarr"))) == 1  # one dataset, shared by both cells

    cells = {m: json.loads((out / "cells" / "lift" / m / "seed_0" / "results.json").read_text()) for m in ("dp3", "fgo")}
    for m, c in cells.items():
        assert c["protocol"] == "smoke" and c["task"] == "lift" and c["seed"] == 0 and c["train_steps"] == 40
        assert [e["step"] for e in c["evals"]] == [20, 40] and c["episode_seeds"] == [0, 1]
        assert [e["seed"] for e in c["episodes"]] == [0, 1]
        best = max(c["evals"], key=lambda e: (e["aggregate"]["success_rate"]["mean"], e["step"]))
        assert c["selected_step"] == best["step"] and c["aggregate"] == best["aggregate"]
        assert c["wall_s"]["train"] > 0 and c["wall_s"]["eval"] > 0

    # The tables, through `fgo-studio results`: published JSON files -> docs page; its numbers are the cells'.
    results_root, docs = tmp_path / "results", tmp_path / "docs"
    pub = subprocess.run([*_grid(out), "--tables-only", "--publish", str(results_root / "smoke-grid")], env=_env(),
                         capture_output=True, text=True, timeout=120)
    assert pub.returncode == 0, pub.stderr
    gen = subprocess.run([sys.executable, "-m", "fgo_studio.cli", "results", "--root", str(results_root), "--out", str(docs)],
                         env=_env(), capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    page = (docs / "smoke-grid.md").read_text()
    assert (out / "tables.md").read_text().split("## Success (%)")[1] == page.split("## Success (%)")[1]
    for m, label in (("dp3", "DP3"), ("fgo", "FGO")):
        a = cells[m]["aggregate"]
        s = 100 * a["success_rate"]["mean"]
        assert f"| {label} | {s:.1f} ± 0.0 (n=1) | {s:.1f} |" in page
        assert f"| {label} | {a['atv']['mean']:.4f} ± 0.0000 / {a['jerk_rms']['mean']:.2f} ± 0.00 |" in page
        assert f"| lift | {label} | 40 | {cells[m]['wall_s']['train'] / 60:.1f} ± 0.0 | {a['latency_ms']['mean']:.1f} ± 0.0 |" in page
    assert "| [smoke-grid](smoke-grid.md) | smoke | lift | 2 |" in (docs / "index.md").read_text()
