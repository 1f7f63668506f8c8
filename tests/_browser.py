"""Headless Chromium for the studio's browser tests: Debian's chromium driven by Playwright."""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from typing import Iterator

from tests._record_helpers import wait_until

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def press(page, name: str, role: str = "button") -> None:
    """A real mouse click on ``name`` (``force``: software WebGL makes Playwright's wait for two
    identical animation frames take long on a shared 2-core machine)."""
    page.get_by_role(role, name=name, exact=True).click(force=True)


@contextlib.contextmanager
def record_tab_page(tmp_path, viewport: tuple[int, int] = (640, 480), connect_timeout: float = 30) -> Iterator[tuple]:
    """An in-process studio with the Simulation and Record tabs, open in headless Chromium on the
    Record tab: yields ``(app, record_panel, page)``; closes the browser, its profile and the app."""
    from playwright.sync_api import sync_playwright

    from viewers.app import StudioApp
    from viewers.panels.record import RecordPanel
    from viewers.panels.simulation import SimulationPanel

    app = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path / "ws",
                    panels=[SimulationPanel, RecordPanel])
    profile = tempfile.mkdtemp(prefix="fgo-record-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                                                        viewport={"width": viewport[0], "height": viewport[1]})
            try:
                page = ctx.new_page()
                page.set_default_timeout(120_000)  # the first frames parse the scene's meshes: ~30 s on a loaded 2-core CPU
                page.goto(app.url)
                page.wait_for_selector("canvas")
                page.get_by_role("button", name="Reset").wait_for()
                wait_until(lambda: len(app.server.get_clients()) == 1, timeout=connect_timeout, what="the browser to connect")
                press(page, "Record", role="tab")
                page.get_by_role("button", name="Start recording").wait_for()
                yield app, app.ctx.panel(RecordPanel), page
            finally:
                ctx.close()
    finally:
        app.close()
        shutil.rmtree(profile, ignore_errors=True)
