"""The studio's Record tab for real: an in-process viser studio, headless Chromium pressing the
tab's buttons and the keyboard hotkeys, the lift scene stepping on the sim worker, a dataset on
disk and the render job that the end of a session queues."""

from __future__ import annotations

import os

import numpy as np
import pytest

from fgo_studio.data.store import ReplayStore
from tests._browser import CHROMIUM, press, record_tab_page
from tests._record_helpers import wait_until

# slow: a studio page with software WebGL takes minutes on a loaded 2-core machine (2.5 min measured)
pytestmark = [pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="Debian chromium is not installed (scripts/setup.sh)"),
              pytest.mark.slow]


@pytest.fixture
def studio(tmp_path):
    with record_tab_page(tmp_path) as studio:
        yield studio


def _wait_recording(panel, what: str) -> None:
    """Wait until the session records and has stepped once: ``open`` (which ends by starting the
    ticker, on the same sim worker) is then over, so nothing it sets up can land after the test's
    own moves."""
    wait_until(lambda: panel.session is not None and panel.session.recording and panel.session.status()["episode_steps"] >= 1,
               timeout=30, what=what)


def _keyboard_episode(panel, page) -> None:
    """Start with keyboard input, press I I U in the page, save: 2 cm forward, 1 cm up."""
    panel.input.value = "keyboard"
    press(page, "Start recording")
    _wait_recording(panel, "the session to start")
    p0 = panel.session.target[0]
    page.mouse.click(5, 5)  # focus the page, not a text field (hotkeys ignore inputs)
    for key in ("i", "i", "u"):
        n = panel.source.presses
        page.keyboard.press(key)
        wait_until(lambda: panel.source.presses == n + 1, timeout=30, what=f"the hotkey {key!r} to reach the server")
    wait_until(lambda: np.allclose(panel.session.target[0], p0 + [0.02, 0.0, 0.01], atol=1e-9), timeout=10,
               what="the target to move 2 cm forward and 1 cm up")
    wait_until(lambda: page.get_by_text("Loop jitter", exact=False).count() >= 1, timeout=30, what="the jitter line")
    press(page, "Save episode")
    wait_until(lambda: panel.session is not None and len(panel.session.saved) == 1, timeout=10, what="the save")
    press(page, "Stop session")
    wait_until(lambda: panel.session is None, timeout=20, what="the session to stop")


def test_record_tab_keyboard_hotkeys_buttons_and_gizmo(studio):
    app, panel, page = studio
    out = panel.out.value
    panel.render_after.value = False
    _keyboard_episode(panel, page)
    # the gizmo: it starts at the robot; moving it (what viser runs on a drag) moves the target
    panel.input.value = "gizmo"
    press(page, "Start recording")
    _wait_recording(panel, "the gizmo session")
    assert panel.session.source.name == "gizmo" and panel.gizmo.visible
    g0 = np.asarray(panel.gizmo.position).copy()
    np.testing.assert_allclose(g0, panel.session.target[0], atol=1e-6)
    panel.gizmo.position = g0 + [0.0, 0.05, 0.0]
    for cb in panel.gizmo._impl_aux.update_cb:  # viser's drag callbacks (a real drag needs WebGL hit tests)
        cb(None)
    wait_until(lambda: np.allclose(panel.session.target[0], g0 + [0.0, 0.05, 0.0], atol=1e-6), timeout=10,
               what="the target to reach the gizmo (at the step limit)")
    press(page, "Mark success")
    press(page, "Save episode")
    wait_until(lambda: panel.session is not None and len(panel.session.saved) == 1, timeout=10, what="the gizmo save")
    press(page, "Stop session")
    wait_until(lambda: panel.session is None, timeout=20, what="the second stop")
    assert not [r for r in app.ctx.jobs.list() if r.kind == "render"]  # rendering was switched off
    with ReplayStore.open(out) as store:
        assert store.n_episodes == 2
        recs = store.attrs["teleop"]["episodes"]
        assert [r["source"] for r in recs] == ["keyboard", "gizmo"] and recs[1]["user_mark"] and not recs[0]["user_mark"]
        act = store.get_episode(0)["action"]
        np.testing.assert_allclose(act[-1, :3] - act[0, :3], [0.02, 0.0, 0.01], atol=1e-6)
        act = store.get_episode(1)["action"]
        np.testing.assert_allclose(act[-1, :3] - act[0, :3], [0.0, 0.05, 0.0], atol=1e-6)


def test_stopping_a_session_queues_the_render_job(studio):
    app, panel, page = studio
    _keyboard_episode(panel, page)
    jobs = [r for r in app.ctx.jobs.list() if r.kind == "render"]
    assert len(jobs) == 1
    assert app.ctx.jobs.wait(jobs[0].id, timeout=400).state == "finished"
    with ReplayStore.open(panel.out.value) as store:
        assert store.n_episodes == 1
        assert any(k.startswith("point_cloud_") for k in store.keys()) and not store.partial_keys()
