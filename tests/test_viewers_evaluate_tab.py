"""The Evaluate tab for real: tiny checkpoints in a workspace, an eval job started from the page,
its results table checked against ``results.json``, and a stored rollout played in the scene."""

from __future__ import annotations


import numpy as np
import pytest

from tests.test_eval_rollouts import make_ckpt
from tests._browser import chromium_page, needs_chromium, press, set_input, wait_until
from tests.test_viewers_studio import ARM_BODY

pytestmark = needs_chromium


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.studio.app import StudioApp
    from viewers.panels import EvaluatePanel, SimulationPanel

    ws = tmp_path_factory.mktemp("ws")
    for name, policy, seed in (("tiny-fgo", "fgo", 0), ("tiny-dp3", "dp3", 1)):
        (ws / "runs" / name / "checkpoints").mkdir(parents=True)
        make_ckpt(ws / "runs" / name / "checkpoints" / "latest.pt", policy, seed)
    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=ws,
                       panels=[SimulationPanel, EvaluatePanel])
    yield studio
    studio.close()


@pytest.fixture(scope="module")
def page(app):
    with chromium_page(app.url, (1100, 900), default_timeout_ms=90_000) as pg:
        pg.get_by_role("tab", name="Evaluate", exact=True).wait_for()
        wait_until(lambda: len(app.server.get_clients()) == 1, what="the browser to connect")
        press(pg, "Evaluate", role="tab")
        yield pg


def test_eval_from_the_page_table_matches_results_and_rollout_plays(app, page):
    from fgo_studio.metrics import format_mean_std
    from trainers.run_folder import read_json

    ev = app.panel("Evaluate")
    wait_until(lambda: len(ev._ckpt_boxes) == 2, what="both checkpoints in the form")
    for label in ("tiny-fgo", "tiny-dp3"):
        page.get_by_label(label, exact=True).check(force=True)
    wait_until(lambda: len(ev.selected_checkpoints()) == 2, what="the ticks to reach the server")
    set_input(page, ev.episodes, "Episodes", "2", 2)
    set_input(page, ev.max_steps, "Max steps", "10", 10)
    press(page, "Start evaluation")
    seen: list[str] = []  # the tab's own progress line while the job runs (viewers.studio.jobs_view.TabJobs)

    def finished() -> bool:
        seen.extend(ev.job_lines.lines[:1])
        return len(ev.results) == 1

    wait_until(finished, timeout=240, what="the evaluation to finish")
    [(job, res)] = ev.results.items()
    assert seen and seen[-1].startswith(f"**eval** `{job}`") and " %" in seen[-1], seen
    assert any("ETA" in s and " / 4" in s for s in seen), seen  # 2 episodes x 2 checkpoints
    assert ev.job_lines.lines == [] and not ev.job_lines.element.visible  # gone when the job ended
    on_disk = read_json(app.ctx.runs_dir / job / "results.json")
    assert on_disk["seeds"] == [0, 1] and len(on_disk["checkpoints"]) == 2
    # every number of the results file is in the page's table, with n
    page.get_by_text("JerkRMS (rad/s³)").first.wait_for()
    table = " ".join(page.locator("table").first.inner_text().replace("\xa0", " ").split())  # cells break before '±'
    for c in on_disk["checkpoints"]:
        a = c["aggregate"]
        for cell in (format_mean_std(a["success_rate"], 1, scale=100.0), format_mean_std(a["atv"], 4),
                     format_mean_std(a["jerk_rms"], 2), format_mean_std(a["latency_ms"], 1)):
            assert cell in table, (cell, table)
    assert [r["n"] for r in ev.rows] == [2, 2]
    # short checkpoint labels, the full path on hover, and a table as wide as the panel (no sideways scroll)
    cell = page.locator("table span[title]").first
    assert cell.inner_text() in ("tiny-fgo/latest", "tiny-dp3/latest") and "/checkpoints/latest.pt (step " in cell.get_attribute("title")
    widths = page.evaluate("() => { const t = document.querySelector('table'); return [t.scrollWidth, t.parentElement.clientWidth]; }")
    assert widths[0] <= widths[1], widths
    assert page.locator(".jerk-bar").count() == 2 and page.locator(".success-bar").count() == 2

    # rollout playback: the stored states move the robot; the planned chunk is drawn
    label = [o for o in ev.rollout_pick.options if "seed 1" in o][0]
    ev.rollout_pick.value = label
    ev._pick_rollout(label)  # what the dropdown's update does for a browser change
    wait_until(lambda: ev.rollout is not None, what="the rollout to load")
    arm0 = app.scene_position(ARM_BODY)
    chunk0 = ev.planned_points()
    press(page, "Play")
    wait_until(lambda: ev.frame >= 9, timeout=30, what="playback to reach the last frame")
    assert np.linalg.norm(app.scene_position(ARM_BODY) - arm0) > 1e-3
    assert np.abs(ev.planned_points() - chunk0).max() > 1e-4  # the chunk planned at step 8 replaced the first
    np.testing.assert_allclose(app.ctx.sim.submit(app.ctx.env.get_state).result(10), ev.rollout["states"][ev.frame])
