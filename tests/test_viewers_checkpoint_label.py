"""Short checkpoint labels (viewers.widgets.checkpoint_label), the checkpoint picker's labels, and a
tab's per-job progress lines (viewers.studio.jobs_view.TabJobs) on real event files."""

from __future__ import annotations

import time

import pytest

from viewers.widgets.checkpoint_label import checkpoint_cell, checkpoint_label, file_label, run_label

QS = "/ws/runs/qs-20261218-134501-fgo/checkpoints"


def test_label_rule():
    assert file_label("latest.pt") == "latest" and file_label("step_0000800.pt") == "step 800"
    assert file_label("best.weights.pt") == "best (weights)" and file_label("step_0000800.weights.pt") == "step 800 (weights)"
    assert checkpoint_label(f"{QS}/best.pt") == "qs-20261218-134501-fgo/best"  # dropdowns: the whole run name
    assert checkpoint_label(f"{QS}/best.pt", compact=True) == "qs-1345-fgo/best"  # tables: stamp -> HHMM
    assert checkpoint_label(f"{QS}/step_0000800.pt", compact=True) == "qs-1345-fgo/step 800"
    assert checkpoint_label("/x/tiny-dp3/checkpoints/latest.pt", compact=True) == "tiny-dp3/latest"
    assert checkpoint_label("runs/smooth/latest.pt") == "smooth/latest"  # a .pt straight in a run folder
    assert checkpoint_label("best.weights.pt") == "best (weights)"  # no run folder
    long = run_label("a-very-long-experiment-name-fgo", compact=True)
    assert long == "a-very-l…ame-fgo" and len(long) == 16  # head and tail (the method) kept
    assert run_label("eval-20261218-134501-none", compact=True) == "eval-1345-none"
    assert run_label("r-2026121-134501", compact=True) == "r-2026121-134501"  # not a stamp: untouched
    assert len(checkpoint_label(f"{QS}/latest.pt", compact=True)) < len("qs-20261218-134501-fgo/latest.pt") - 10


def test_cell_has_the_full_path_on_hover():
    cell = checkpoint_cell('/ws/runs/a"<b>/checkpoints/best.pt', step=800)
    assert cell == '<span title="/ws/runs/a&quot;&lt;b&gt;/checkpoints/best.pt (step 800)">a&quot;&lt;b&gt;/best</span>'


def test_evaluate_rows_use_the_label_and_keep_the_path():
    from viewers.panels.evaluate import result_rows, results_html

    stat = {"mean": 0.5, "std": 0.1, "n": 3}
    res = {"baseline": "lowpass4", "checkpoints": [{"checkpoint": f"{QS}/latest.pt", "policy": "fgo", "step": 800,
                                                    "aggregate": {k: stat for k in ("success_rate", "atv", "jerk_rms", "latency_ms")}}]}
    [row] = result_rows("eval-x", res)
    assert row["checkpoint"] == "qs-1345-fgo/latest" and row["checkpoint_path"] == f"{QS}/latest.pt" and row["step"] == 800
    table = results_html([row])
    assert f'title="{QS}/latest.pt (step 800)">qs-1345-fgo/latest</span>' in table and "<b>fgo + lowpass4</b>" in table
    assert table.count("<td") == 6 and table.count("<th>") == 6  # method · checkpoint, 4 metrics, n
    assert f"<td class='num'>{row['atv'].replace('± ', '±&nbsp;')}</td>" in table  # breaks before '±' only
    assert "No finished evaluations yet." in results_html([])


@pytest.fixture()
def gui():
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server.gui
    server.stop()


def test_checkpoint_picker_lists_short_labels_and_returns_full_paths(gui, tmp_path):
    from viewers.widgets.path_picker import PathPicker

    for run in ("qs-20261218-134501-fgo", "a/b", "c/b"):
        (tmp_path / run / "checkpoints").mkdir(parents=True)
        for n in ("latest.pt", "best.pt"):
            (tmp_path / run / "checkpoints" / n).write_bytes(b"x")
    pk = PathPicker(gui, "FGO checkpoint", tmp_path, kind="checkpoint")
    opts = pk.dropdown.options
    assert "qs-20261218-134501-fgo/best" in opts and "qs-20261218-134501-fgo/latest" in opts
    assert "a/b/checkpoints/best.pt" in opts and "c/b/checkpoints/best.pt" in opts  # same short label: the path
    pk.dropdown.value = "qs-20261218-134501-fgo/best"
    assert pk.value == str(tmp_path / "qs-20261218-134501-fgo" / "checkpoints" / "best.pt")
    pk.select(tmp_path / "qs-20261218-134501-fgo" / "checkpoints" / "latest.pt")
    assert pk.dropdown.value == "qs-20261218-134501-fgo/latest" and pk.dropdown.hint.endswith("fgo/checkpoints/latest.pt")
    pk.select("c/b/checkpoints/best.pt")  # relative to the folder searched
    assert pk.value == str(tmp_path / "c" / "b" / "checkpoints" / "best.pt")


def test_tab_jobs_show_a_line_per_live_job_and_clear_it_when_it_ends(gui, tmp_path):
    from trainers.jobs.manager import JobRecord
    from trainers.run_folder import EventLog, write_json_atomic
    from viewers.studio.jobs_view import TabJobs

    run = tmp_path / "eval-20261218-134501-none"
    run.mkdir()
    write_json_atomic(run / "spec.json", {"kind": "eval", "config": {"episodes": 10, "checkpoints": ["a.pt", "b.pt"]}})
    t0 = time.time() - 30.0
    log = EventLog(run / "events.jsonl")
    log.write("eval", 2, progress=0.1)  # what trainers.evaluate.runner writes per finished episode
    rec = JobRecord(id=run.name, kind="eval", state="running", started=t0 - 5.0, run_dir=str(run))
    other = JobRecord(id="train-x", kind="train", state="running", started=t0, run_dir=str(tmp_path / "nope"))
    jobs = TabJobs(gui, lambda r: r.kind == "eval")
    assert jobs.update([other]) == [] and not jobs.element.visible  # not this tab's job
    [line] = jobs.update([rec, other])
    assert line.startswith("**eval** `eval-20261218-134501-none`") and "10 %" in line and "2 / 20" in line
    assert "running " in line and "ETA" in line and jobs.element.visible and jobs.element.content == line
    log.write("eval", 10, progress=0.5)
    [line] = jobs.update([rec])
    assert "50 %" in line and "10 / 20" in line and "ETA –" not in line  # two points: a rate, so an ETA
    queued = JobRecord(id="eval-q", kind="eval", state="queued", run_dir=str(tmp_path / "q"))
    assert len(jobs.update([rec, queued])) == 2 and "queued" in jobs.element.content
    rec.state = "finished"
    assert jobs.update([rec]) == [] and jobs.element.content == "" and not jobs.element.visible and not jobs.tracks
