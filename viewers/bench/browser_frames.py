"""``fgo-studio bench viewer --browser``: the studio's frame time in headless Chromium, full and light scene.

One in-process studio (Lift, the Simulation and Inspect tabs, port 0) is opened in headless
Chromium (Debian's ``/usr/bin/chromium`` driven by Playwright, ``--disable-gpu``: software WebGL,
SwiftShader) at ``viewport`` (default 1400×900), once per variant of :data:`VARIANTS`: the full
scene, then the light scene of :mod:`viewers.studio.light_scene` (the same studio, switched with
:meth:`LightScene.apply`; the light page opens with ``?fixedDpr=`` as ``fgo-studio studio
--light-scene`` prints it). For each page:

1. **Simulation** (``sim_seconds`` of play at 20 Hz): the browser's frame intervals (a
   ``requestAnimationFrame`` counter injected with ``page.evaluate``; with viser's on-demand
   frame loop each frame is a render of the moving robot, so the drawn robot trails the
   simulator by about one frame interval) and the lag of the page's step text behind the
   server's step counter, in seconds (steps / 20 Hz), sampled every 0.2 s (or as often as the
   page answers: with 5 s frames, a few samples; the text is DOM, updated between frames, so it
   can be current while the canvas is seconds behind).
2. **Inspect scrub** (``scrubs`` presses): after the traces are computed, ArrowRight on the
   focused step slider, timed from the key press (Python side) until the page's visible
   ``Step N`` text shows the new step (polled every 20 ms).

Every figure is wall time on whatever machine runs it; the ratios light/full come from the same
run. The 3-D canvas is the page's; nothing is read back from the GPU (there is none).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
"""The browser tests' launch (``tests/_browser.py``): software WebGL."""
VARIANTS = ("full", "light")

_RAF_JS = """() => { if (window.__fgoRaf) return; window.__fgoRaf = [];
  const tick = (t) => { window.__fgoRaf.push(t); requestAnimationFrame(tick); }; requestAnimationFrame(tick); }"""
_STEP_JS = """() => { for (const s of document.querySelectorAll('strong')) {
    const t = s.previousSibling; if (!t || t.nodeType !== 3 || s.offsetParent === null) continue;
    if (t.textContent.endsWith('Step ') && /^\\d+$/.test(s.textContent)) return parseInt(s.textContent); }
  return null; }"""
"""The step shown in the visible tab's ``Step **N** / M`` line (Simulation and Inspect both write one)."""


def _say(msg: str) -> None:
    print(f"bench browser: {msg}", file=sys.stderr, flush=True)


def _pcts(x, scale: float = 1.0) -> dict[str, float]:
    a = np.asarray(x, dtype=np.float64) * scale
    if a.size == 0:
        return {"p50": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max()), "n": int(a.size)}


def _wait(cond, timeout: float, what: str, poll: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(poll)
    raise TimeoutError(f"bench browser: timed out after {timeout:.0f} s waiting for {what}")


def simulation_frames(app, page, seconds: float) -> dict:
    """Frame intervals [s] and step-text lag [s] while Simulation plays for ``seconds``."""
    sim = app.simulation
    rate = float(app.env.spec.control_freq)
    page.get_by_role("tab", name="Simulation", exact=True).click(force=True)
    sim.pause()
    sim.submit(sim.reset, 0).result(timeout=60)
    page.evaluate(_RAF_JS)
    n0 = page.evaluate("() => window.__fgoRaf.length")
    sim.play()
    lags, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        shown = page.evaluate(_STEP_JS)
        server_t = sim.t
        if shown is not None and server_t >= shown:  # a reset in between (episode over) is skipped
            lags.append((server_t - shown) / rate)
        if not sim.playing:
            sim.play()  # an episode ended (success held): the next one
        time.sleep(0.2)
    stamps = np.asarray(page.evaluate("() => window.__fgoRaf"), dtype=np.float64)[n0:] / 1e3
    sim.pause()
    iv = np.diff(stamps)
    return {"frame_s": _pcts(iv), "fps": float(len(iv) / max(seconds, 1e-9)), "step_lag_s": _pcts(lags)}


def inspect_scrubs(app, page, presses: int, timeout: float = 120.0) -> dict:
    """Seconds from an ArrowRight on Inspect's step slider until the page shows the new step."""
    ins = app.panel("Inspect")
    page.get_by_role("tab", name="Inspect", exact=True).click(force=True)
    ins.slider.value = 0
    _wait(lambda: page.evaluate(_STEP_JS) == 0, timeout, "Inspect's step 0 on the page", poll=0.1)
    thumb = page.get_by_role("slider").first
    thumb.focus()
    out = []
    n = int(ins.slider.max) + 1
    for i in range(presses):
        want = (int(ins.slider.value) + 1) % n
        key = "ArrowRight" if want else "Home"
        t0 = time.perf_counter()
        thumb.press(key)
        _wait(lambda: page.evaluate(_STEP_JS) == want, timeout, f"step {want} on the page", poll=0.02)
        out.append(time.perf_counter() - t0)
    return {"scrub_s": _pcts(out)}


def browser_frames(viewport: tuple[int, int] = (1400, 900), sim_seconds: float = 15.0, scrubs: int = 10,
                   variants: tuple[str, ...] = VARIANTS, light_dpr: float | None = None) -> dict:
    """Run the two measurements for each variant; returns ``{"viewport", variant: {...}, "ratio_light_full"}``.

    ``light_dpr``: the light page's ``?fixedDpr=`` (default the studio's ``LIGHT_DPR``; 0 = none)."""
    from playwright.sync_api import sync_playwright

    from viewers.panels.inspect import InspectPanel
    from viewers.panels.simulation import SimulationPanel
    from viewers.studio.app import StudioApp
    from viewers.studio.light_scene import LIGHT_DPR, light_url

    dpr = LIGHT_DPR if light_dpr is None else light_dpr
    out: dict = {"viewport": list(viewport), "light_dpr": dpr, "renderer": None}
    ws = tempfile.mkdtemp(prefix="fgo-bench-browser-")
    profile = tempfile.mkdtemp(prefix="fgo-bench-chromium-")
    app = StudioApp(task="lift", port=0, verbose=False, workspace=ws, panels=[SimulationPanel, InspectPanel])
    try:
        app.panel("Inspect").request().result(timeout=600)  # untrained cpu-small traces, as bench viewer's slider
        _say("traces computed; opening Chromium")
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                                                        viewport={"width": viewport[0], "height": viewport[1]})
            try:
                for v in variants:
                    light = v == "light"
                    app.light.apply(light)
                    url = light_url(app.url, dpr) if light and dpr else app.url
                    page = ctx.new_page()
                    page.set_default_timeout(300_000)
                    t0 = time.perf_counter()
                    page.goto(url)
                    page.get_by_role("button", name="Reset").wait_for()
                    page.evaluate(_RAF_JS)
                    _wait(lambda: page.evaluate("() => window.__fgoRaf.length") >= 3, 300, "the first frames")
                    r: dict = {"url": url, "first_frames_s": time.perf_counter() - t0}
                    _say(f"{v} scene: first frames after {r['first_frames_s']:.1f} s; timing Simulation")
                    out["renderer"] = page.evaluate("() => window.__fgoRenderer || null")
                    r.update(simulation_frames(app, page, sim_seconds))
                    _say(f"{v} scene: timing Inspect scrubs")
                    r.update(inspect_scrubs(app, page, scrubs))
                    r["software_reports"] = app.light.software_reports
                    out[v] = r
                    page.close()
            finally:
                ctx.close()
    finally:
        app.close()
        shutil.rmtree(profile, ignore_errors=True)
        shutil.rmtree(ws, ignore_errors=True)
    if "full" in out and "light" in out:
        f, lt = out["full"], out["light"]
        out["ratio_light_full"] = {
            "frame_p50": lt["frame_s"]["p50"] / f["frame_s"]["p50"],
            "step_lag_p50": lt["step_lag_s"]["p50"] / f["step_lag_s"]["p50"] if f["step_lag_s"]["p50"] > 0 else None,
            "scrub_p50": lt["scrub_s"]["p50"] / f["scrub_s"]["p50"],
            "scrub_p95": lt["scrub_s"]["p95"] / f["scrub_s"]["p95"],
        }
    return out


def report_lines(b: dict) -> list[str]:
    """Human-readable lines of :func:`browser_frames`' result."""
    w, h = b["viewport"]
    lines = [f"browser (headless Chromium, {b.get('renderer') or 'renderer unknown'}) at {w}x{h}; light page fixedDpr={b['light_dpr']:g}"]
    for v in VARIANTS:
        if v not in b:
            continue
        r = b[v]
        lines.append(f"  {v:<5} first frames {r['first_frames_s']:.1f} s · Simulation frame p50 {r['frame_s']['p50']:.2f} s "
                     f"p95 {r['frame_s']['p95']:.2f} s ({r['fps']:.2f} fps) · step text lag p50 {r['step_lag_s']['p50']:.2f} s "
                     f"p95 {r['step_lag_s']['p95']:.2f} s · Inspect scrub p50 {r['scrub_s']['p50']:.2f} s "
                     f"p95 {r['scrub_s']['p95']:.2f} s (n={r['scrub_s']['n']})")
    if "ratio_light_full" in b:
        q = b["ratio_light_full"]
        lag = "n/a" if q["step_lag_p50"] is None else f"{q['step_lag_p50']:.2f}"
        lines.append(f"  light/full: frame {q['frame_p50']:.2f} · step lag {lag} · scrub p50 "
                     f"{q['scrub_p50']:.2f} p95 {q['scrub_p95']:.2f} (targets: lag and scrub <= 1 s)")
    return lines
