"""Each studio tab owns a scene layer: entering a tab shows its drawings and hides the others'.

One in-process studio (Simulation, Replay, Evaluate tabs) serves the module; the browser test
clicks the tabs in headless Chromium and checks the layers on the server (the tab bridge of
``viewers.studio.tab_layers`` is the only way the server learns the open tab).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests._browser import chromium_page, needs_chromium, press, wait_until


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.panels import EvaluatePanel, ReplayPanel, SimulationPanel
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path_factory.mktemp("ws"),
                       panels=[SimulationPanel, ReplayPanel, EvaluatePanel])
    yield studio
    studio.close()


def _draw(app, root: str) -> dict:
    """A point cloud and a path under ``root`` (what a panel draws), returned by name."""
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, (50, 3)).astype(np.float32) + np.float32([0, 0, 1.0])
    cloud = app.server.scene.add_point_cloud(f"{root}/test_cloud", points=pts, colors=(255, 0, 0), point_size=0.01)
    path = app.server.scene.add_line_segments(f"{root}/test_path", np.stack([pts[:-1], pts[1:]], 1), (0, 0, 255), thickness=0.005)
    return {"cloud": cloud, "path": path}


def test_layers_switch_and_restore_and_clear(app):
    from viewers.studio.tab_layers import layer_root

    layers = app.layers
    assert list(layers.frames) == ["Simulation", "Replay", "Evaluate"]
    assert layers.active == "Simulation" and layers.shown("Simulation")
    assert not layers.shown("Replay") and not layers.shown("Evaluate")
    replay, evaluate = _draw(app, layer_root("Replay")), _draw(app, layer_root("Evaluate"))
    replay["path"].visible = False  # the user had hidden Replay's path: it must stay hidden
    layers.show("Replay")
    assert layers.shown("Replay") and not layers.shown("Evaluate") and not layers.shown("Simulation")
    layers.show("Evaluate")
    assert layers.shown("Evaluate") and not layers.shown("Replay")
    layers.show("Replay")  # back: its own nodes as they were (children's flags untouched)
    assert replay["cloud"].visible and not replay["path"].visible
    assert evaluate["cloud"].visible and evaluate["path"].visible
    assert set(layers.nodes("Evaluate")) >= {"/evaluate/test_cloud", "/evaluate/test_path"}
    assert not any(n.startswith("/replay/") for n in layers.nodes("Evaluate"))

    # Clear: the tab's drawings are hidden, the other tab's are not; a tab without drawings has no button
    assert set(layers.clear_buttons) == {"Simulation", "Replay", "Evaluate"} - {"Simulation"}
    assert layers.clear("Evaluate") == 2
    assert not evaluate["cloud"].visible and not evaluate["path"].visible and replay["cloud"].visible
    layers.show("nonexistent tab")  # ignored
    assert layers.active == "Replay"
    for h in (*replay.values(), *evaluate.values()):
        h.remove()


@needs_chromium
@pytest.mark.slow  # software WebGL parses the scene's meshes: about 60-100 s on a loaded 2-core machine
def test_clicking_a_tab_in_the_browser_switches_the_layers(app):
    from viewers.studio.tab_layers import layer_root

    layers = app.layers
    layers.show("Simulation")
    nodes = _draw(app, layer_root("Replay"))
    try:
        with chromium_page(app.url, (960, 640), server=app.server, default_timeout_ms=120_000) as page:
            page.get_by_role("button", name="Reset").wait_for()
            assert page.get_by_role("button", name="tab:Replay").count() == 0, "the bridge buttons must be hidden"
            n0 = layers.switches
            press(page, "Replay", role="tab")
            wait_until(lambda: layers.active == "Replay", timeout=30, what="the Replay tab to reach the server")
            assert layers.shown("Replay") and not layers.shown("Simulation") and not layers.shown("Evaluate")
            assert nodes["cloud"].visible  # the node itself untouched: it shows through its layer
            press(page, "Evaluate", role="tab")
            wait_until(lambda: layers.active == "Evaluate", timeout=30, what="the Evaluate tab to reach the server")
            assert not layers.shown("Replay"), "Replay's drawings must be hidden on the Evaluate tab"
            press(page, "Simulation", role="tab")
            wait_until(lambda: layers.active == "Simulation", what="the Simulation tab")
            assert not layers.shown("Replay") and not layers.shown("Evaluate")
            assert layers.switches >= n0 + 3
            assert nodes["cloud"].visible
    finally:
        for h in nodes.values():
            h.remove()


def test_evaluate_refuses_negative_episodes_instead_of_clamping(app):
    from viewers.panels import EvaluatePanel

    ev = app.ctx.panel(EvaluatePanel)
    assert ev.episodes.min is None and ev.episodes.max is None  # nothing for the browser to clamp to
    n_jobs = len(app.ctx.jobs.list())
    ev.episodes.value = -3
    wait_until(lambda: ev.last_error is not None, timeout=10, what="the field's check")
    assert ev.last_error == "Episodes must be a whole number from 1 to 1000, got -3"
    ev._start_clicked()
    assert "got -3" in ev.status.content and ev.episodes.value == -3
    assert len(app.ctx.jobs.list()) == n_jobs, "no evaluation may start with a refused value"
    ev.episodes.value = 5  # corrected: the field's error goes
    wait_until(lambda: ev.last_error is None, timeout=10, what="the error to clear")
