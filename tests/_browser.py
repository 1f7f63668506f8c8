"""Headless Chromium for the studio's browser tests: Debian's chromium driven by Playwright.

One place for the browser (:func:`chromium_page`), the page helpers the tests share (:func:`press`,
:func:`field`, :func:`set_input`, :func:`canvas_pixels`) and the skip marker
(:data:`needs_chromium`).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
from typing import Iterator

import time

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
needs_chromium = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="Debian chromium is not installed (scripts/setup.sh)")



def wait_until(cond, timeout: float = 30.0, what: str = "condition") -> None:
    """Poll ``cond`` every 50 ms until it is true; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "canvas_pixels", "chromium_page", "field", "needs_chromium", "press",
           "record_tab_page", "set_input", "wait_until"]


@contextlib.contextmanager
def chromium_page(url: str, viewport: tuple[int, int] = (960, 640), default_timeout_ms: float | None = None,
                  server=None) -> Iterator:
    """A page of headless Chromium (a fresh profile, removed afterwards) open on ``url`` once its
    canvas exists; with ``server`` (a viser server) also once that page is its one client.

    ``default_timeout_ms`` sets Playwright's default wait (its own default is 30 s): software
    WebGL on a loaded 2-core machine can take far longer to draw the first frames.
    """
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="fgo-studio-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                                                        viewport={"width": viewport[0], "height": viewport[1]})
            try:
                page = ctx.new_page()
                if default_timeout_ms is not None:
                    page.set_default_timeout(default_timeout_ms)
                page.goto(url)
                page.wait_for_selector("canvas", timeout=max(30_000, default_timeout_ms or 0))
                if server is not None:
                    wait_until(lambda: len(server.get_clients()) == 1, timeout=30, what="the browser to connect")
                yield page
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def press(page, name: str, role: str = "button") -> None:
    """Click the visible button (or tab) ``name`` with a real mouse click.

    ``force`` skips Playwright's wait for two identical animation frames: software WebGL on a
    shared 2-core machine renders a frame in about a second, which makes that wait take many.
    """
    page.get_by_role(role, name=name, exact=True).click(force=True)


def field(page, label: str):
    """The input of the viser widget labelled ``label`` (text inputs carry no ``<label for>``)."""
    by_label = page.get_by_label(label, exact=True)
    if by_label.count() == 1:
        return by_label
    return page.locator(f'xpath=//*[normalize-space(text())="{label}"]/ancestor::div[.//input][1]//input').first


def set_input(page, handle, label: str, text: str, expected) -> None:
    """Type into the browser field ``label`` and wait for the value to reach the server."""
    box = field(page, label)
    box.fill(text, force=True)
    box.press("Tab")
    wait_until(lambda: handle.value == expected, timeout=20, what=f"{label!r} to become {expected!r} on the server")


def canvas_pixels(page) -> tuple[np.ndarray, bytes]:
    """The canvas as ``(H, W, 3)`` float64 RGB, and the PNG bytes.

    A page screenshot clipped to the canvas: an element screenshot waits for two equal animation
    frames, which software WebGL on a loaded 2-core machine may not deliver within its timeout.
    """
    from PIL import Image

    box = page.locator("canvas").first.bounding_box(timeout=30_000)
    png = page.screenshot(clip=box, timeout=60_000, animations="disabled")
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64), png


@contextlib.contextmanager
def record_tab_page(tmp_path, viewport: tuple[int, int] = (640, 480), connect_timeout: float = 30,
                    max_steps: int | None = 1_000_000) -> Iterator[tuple]:
    """An in-process studio with the Simulation and Record tabs, open in headless Chromium on the
    Record tab: yields ``(app, record_panel, page)``; closes the browser, its profile and the app.

    ``max_steps`` is the sessions' episode step limit. The default keeps every episode from ending
    by itself while a test types: on a loaded 2-core machine the page answers so slowly that
    Lift's own limit (600 steps, 30 s) was reached before "Save episode", which then saved a
    second episode (this failed both tests of ``test_record_studio.py`` in CI)."""
    from viewers.studio.app import StudioApp
    from viewers.panels.record import RecordPanel
    from viewers.panels.simulation import SimulationPanel

    app = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path / "ws",
                    panels=[SimulationPanel, RecordPanel])
    try:
        # the first frames parse the scene's meshes: ~30 s on a loaded 2-core CPU
        with chromium_page(app.url, viewport, default_timeout_ms=120_000) as page:
            page.get_by_role("button", name="Reset").wait_for()
            wait_until(lambda: len(app.server.get_clients()) == 1, timeout=connect_timeout, what="the browser to connect")
            press(page, "Record", role="tab")
            page.get_by_role("button", name="Start recording").wait_for()
            panel = app.ctx.panel(RecordPanel)
            panel.max_steps = max_steps
            yield app, panel, page
    finally:
        app.close()
