"""The Record tab's end-effector gizmo dragged with a real mouse in headless Chromium.

tests/test_record_studio.py moves the gizmo by calling viser's update callbacks; here the browser
does it: the test points the viser camera at the gizmo, projects one of drei's PivotControls
arrows to pixels with that camera (pinhole model, the canvas size the client reports), presses
the arrow's shaft, drags along its screen direction and releases. The recording session's target,
and the actions of the saved episode, move along that arrow; before the press (the pointer
resting on the arrow) and after a drag of the same length on empty canvas (which orbits the
camera instead) they do not move at all.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest

from fgo_studio.data.store import ReplayStore
from tests._record_helpers import wait_until
from tests._browser import CHROMIUM, press, record_tab_page

VIEWPORT = (640, 480)
ARROW = 0.15
"""Length of the gizmo's arrows [m]: its ``scale`` (drei draws them ``scale`` long, not ``fixed``)."""
GRAB = 0.8
"""Where on the arrow the mouse presses, as a fraction of its length: on the shaft near the cone,
clear of the centre's plane sliders and of the rotation arcs (radius 0.65 of the scale)."""
DRAG = 0.07
"""How far the drag takes the grabbed point along the arrow [m]."""
GIZMO_PIXEL = (110, 320)
"""Where the camera puts the gizmo's centre on the 640x480 canvas: left of the control panel,
below the "software WebGL" notification."""
VIEW_DIR = np.array([1.0, -0.45, 0.65]) / np.linalg.norm([1.0, -0.45, 0.65])
"""From the gizmo to the camera (world frame): in front of the robot, to its right, above."""
VIEW_DIST = 0.7
FOV = np.deg2rad(45.0)
UP = np.array([0.0, 0.0, 1.0])  # the studio's (viser's default) up direction

# slow: software WebGL on a loaded 2-core machine takes seconds per frame, and every mouse event
# waits for the renderer; the studio itself needs ~30 s to show the scene
pytestmark = [pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="Debian chromium is not installed (scripts/setup.sh)"),
              pytest.mark.slow]


def _basis(pos: np.ndarray, look_at: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up and forward unit vectors of a camera at ``pos`` looking at ``look_at``."""
    f = (look_at - pos) / np.linalg.norm(look_at - pos)
    r = np.cross(f, UP)
    r /= np.linalg.norm(r)
    return r, np.cross(r, f), f


def _project(pos, look_at, fov, width, height, points) -> np.ndarray:
    """World ``points`` ``(n, 3)`` -> canvas pixels ``(n, 2)`` for a pinhole camera with vertical ``fov``."""
    r, u, f = _basis(pos, look_at)
    d = np.atleast_2d(points) - pos
    t = np.tan(fov / 2)
    nx = (d @ r) / (d @ f) / (t * width / height)
    ny = (d @ u) / (d @ f) / t
    return np.stack([(nx + 1) / 2 * width, (1 - ny) / 2 * height], axis=1)


def _aim(pos, point, pixel, fov, width, height) -> np.ndarray:
    """A look-at point for a camera at ``pos`` that shows world ``point`` at canvas ``pixel``."""
    look = np.asarray(point, np.float64).copy()
    for _ in range(30):
        p = _project(pos, look, fov, width, height, point)[0]
        r, u, _ = _basis(pos, look)
        m = np.linalg.norm(look - pos) * np.tan(fov / 2) / (height / 2)  # metres per pixel at the look-at depth
        look = look + (p[0] - pixel[0]) * m * r - (p[1] - pixel[1]) * m * u
    np.testing.assert_allclose(_project(pos, look, fov, width, height, point)[0], pixel, atol=0.5)
    return look


@pytest.fixture
def studio(tmp_path):
    with record_tab_page(tmp_path, viewport=VIEWPORT, connect_timeout=60) as studio:
        yield studio


def _set_camera(cam, pos, look_at, fov) -> None:
    """Move the browser's camera and wait until the client reports that it shows that view."""
    seen = []
    cam.on_update(lambda c: seen.append((np.asarray(c.position, np.float64).copy(), np.asarray(c.look_at, np.float64).copy(), float(c.fov))))
    cam.fov, cam.position, cam.look_at = fov, pos, look_at
    wait_until(lambda: any(np.allclose(p, pos, atol=1e-4) and np.allclose(la, look_at, atol=1e-4) and abs(f - fov) < 1e-4
                           for p, la, f in list(seen)),
               timeout=60, what="the browser to report the camera it was given")


@contextlib.contextmanager
def _screenshot_on_failure(page, path):
    """On an assertion error, save what the browser shows to ``path`` and name it in the error."""
    try:
        yield
    except AssertionError as e:
        page.screenshot(path=str(path))
        raise AssertionError(f"{e} (the page: {path})") from e


def _steps(panel) -> int:
    return panel.session.status()["episode_steps"]


def _wait_steps(panel, n: int, what: str) -> None:
    n0 = _steps(panel)
    wait_until(lambda: _steps(panel) >= n0 + n, timeout=30, what=what)


@pytest.mark.timeout(600)  # 70 s measured on a loaded 2-core CPU, where each mouse event takes seconds
def test_a_real_mouse_drag_on_the_gizmo_arrow_moves_the_target(studio, tmp_path):
    from recorders.sources.gizmo import matrix_from_wxyz

    app, panel, page = studio
    out = panel.out.value
    panel.render_after.value = False
    panel.input.value = "gizmo"
    press(page, "Start recording")
    wait_until(lambda: panel.session is not None and panel.session.recording and _steps(panel) >= 1, timeout=60,
               what="the gizmo session to start")
    # The episode's step limit (600 steps, 30 s at 20 Hz) would save the episode mid-test when
    # software WebGL makes each mouse event take seconds: lift it for this session.
    panel.session.max_steps = 10**9
    assert panel.session.source.name == "gizmo" and panel.gizmo.visible
    g0 = np.asarray(panel.gizmo.position, np.float64).copy()
    R0 = matrix_from_wxyz(panel.gizmo.wxyz)
    np.testing.assert_allclose(g0, panel.session.target[0], atol=1e-6)
    arrow = R0[:, 0]  # the red arrow (the gizmo's local x); at the lift robot's start pose it points along world +y
    assert arrow[1] > 0.95, f"the gizmo's x arrow should point along world +y at the start pose, got {arrow}"

    client = next(iter(app.server.get_clients().values()))
    width, height = client.camera.image_width, client.camera.image_height
    assert (width, height) == VIEWPORT
    cam_pos = g0 + VIEW_DIST * VIEW_DIR
    look_at = _aim(cam_pos, g0, GIZMO_PIXEL, FOV, width, height)
    _set_camera(client.camera, cam_pos, look_at, FOV)
    offset = np.array(page.evaluate("() => { const r = document.querySelector('canvas').getBoundingClientRect(); return [r.x, r.y]; }"))
    grab, end = _project(cam_pos, look_at, FOV, width, height,
                         [g0 + GRAB * ARROW * arrow, g0 + (GRAB * ARROW + DRAG) * arrow]) + offset
    assert 0 < grab[0] < 300 and 170 < grab[1] < height and 0 < end[0] < 300 and 170 < end[1] < height, (grab, end)

    # Control 1: the pointer rests on the arrow (hover, no button): nothing moves.
    page.mouse.move(*grab)
    _wait_steps(panel, 10, "ten steps with the pointer on the arrow")
    np.testing.assert_array_equal(panel.session.target[0], g0)
    np.testing.assert_array_equal(panel.gizmo.position, g0)
    steps_before = _steps(panel)  # these steps all recorded the start target

    # The drag: press the shaft, move along the arrow's screen direction, release.
    page.mouse.down()
    page.mouse.move(*end, steps=2)
    page.mouse.up()
    with _screenshot_on_failure(page, tmp_path / "gizmo_drag.png"):
        wait_until(lambda: np.linalg.norm(np.asarray(panel.gizmo.position) - g0) > 0.01, timeout=60,
                   what=f"the browser to report the gizmo dragged from pixel {grab.round(1)} to {end.round(1)}")
    wait_until(lambda: np.linalg.norm(np.asarray(panel.gizmo.position) - g0) > DRAG / 2
               and np.allclose(panel.session.target[0], panel.gizmo.position, atol=1e-6), timeout=60,
               what="the target to follow the gizmo (at the step limit)")
    _wait_steps(panel, 3, "steps after the drag")
    g1 = np.asarray(panel.gizmo.position, np.float64).copy()
    p1, R1, _ = panel.session.target
    d = p1 - g0
    along = float(d @ arrow)
    assert d[1] > 0.03, f"the target should move > 3 cm along +y (the dragged arrow), moved {d}"
    assert abs(d[0]) < 0.2 * d[1] and abs(d[2]) < 0.2 * d[1], f"the drag should move the target along y only, moved {d}"
    assert DRAG / 2 < along < 2 * DRAG and np.linalg.norm(d - along * arrow) < 0.005, (d, arrow)
    np.testing.assert_allclose(R1, R0, atol=1e-3)  # a translation arrow does not rotate the target
    np.testing.assert_allclose(p1, g1, atol=1e-6)

    # Control 2: the same drag on empty canvas orbits the camera and leaves the target alone.
    moved = []
    client.camera.on_update(lambda c: moved.append(not np.allclose(c.position, cam_pos, atol=1e-3)))
    centre = _project(cam_pos, look_at, FOV, width, height, g0)[0] + offset
    start = centre - (70, 70)  # left of and above the gizmo's arcs, on the scene
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*(start + (end - grab)), steps=2)
    page.mouse.up()
    wait_until(lambda: any(moved), timeout=60, what="the drag on empty canvas to orbit the camera")
    _wait_steps(panel, 10, "ten steps after the drag on empty canvas")
    np.testing.assert_array_equal(panel.gizmo.position, g1)
    np.testing.assert_allclose(panel.session.target[0], p1, atol=1e-9)

    # Save and stop as the tab's buttons do (tests/test_record_studio.py clicks them; each click
    # costs seconds of software rendering here).
    panel.command("save")
    wait_until(lambda: len(panel.session.saved) == 1, timeout=30, what="the save")
    panel.pause()
    app.ctx.sim.submit(panel.finish).result(timeout=30)
    assert panel.session is None
    with ReplayStore.open(out) as store:
        assert store.n_episodes == 1 and store.attrs["teleop"]["episodes"][0]["source"] == "gizmo"
        act = store.get_episode(0)["action"][:, :3]
    assert len(act) > steps_before
    np.testing.assert_allclose(act[:steps_before], np.broadcast_to(g0, (steps_before, 3)), atol=1e-6)  # no motion before the press
    np.testing.assert_allclose(act[-1], p1, atol=1e-6)  # the episode ends at the dragged target
    assert np.all(np.diff(act[:, 1]) >= -1e-9)  # y only grows: the drag went one way
