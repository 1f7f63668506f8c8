"""Studio-workflow figures for ``fgo-studio bench viewer --workflow``.

1. **Time to a usable page**: ``fgo-studio studio --port 0 --workspace W`` started as a process;
   seconds until it prints its URL, and until headless Chromium shows the page with its tabs
   (the Train tab's Quickstart button is there). Run ``runs`` times; the later runs are the warm
   machine (files in the page cache).
2. **Replay rate while two trainings run**: an in-process studio replays a scripted Lift episode
   (Play, at the 20 Hz control rate) with a browser connected, first alone, then while two
   cpu-small low-dim trainings run as background jobs (one of the baseline,
   ``registry.DEFAULT_BASELINE``, one of ``registry.DEFAULT_METHOD``, unless ``methods`` says otherwise); the figure is frames shown per second
   (sim worker → scene sent to the browser), and the ratio of the two.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _browser(pw, profile: str):
    return pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                                                 viewport={"width": 1100, "height": 800})


def time_to_usable_page(runs: int = 2, timeout_s: float = 300.0) -> list[dict[str, float]]:
    """Per run: seconds from the command's start to its URL line and to a usable page."""
    from playwright.sync_api import sync_playwright

    out = []
    for _ in range(runs):
        ws = tempfile.mkdtemp(prefix="fgo-bench-ws-")
        profile = tempfile.mkdtemp(prefix="fgo-bench-chromium-")
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONUNBUFFERED": "1"}
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "fgo_studio.cli", "studio", "--port", "0", "--workspace", ws],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        try:
            url = None
            for line in proc.stdout:
                if "is running at" in line:
                    url = line.split("running at ")[1].split(" ")[0].rstrip(".")
                    break
            if url is None:
                raise RuntimeError(f"the studio exited (code {proc.wait()}) without printing its URL")
            t_url = time.perf_counter() - t0
            with sync_playwright() as pw:
                ctx = _browser(pw, profile)
                try:
                    page = ctx.new_page()
                    page.set_default_timeout(timeout_s * 1000)
                    page.goto(url)
                    page.get_by_role("tab", name="Train", exact=True).click(force=True)
                    page.get_by_role("button", name="Start Quickstart").wait_for()
                    t_page = time.perf_counter() - t0
                finally:
                    ctx.close()
            out.append({"url_s": t_url, "usable_page_s": t_page})
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            shutil.rmtree(ws, ignore_errors=True)
            shutil.rmtree(profile, ignore_errors=True)
    return out


def _replay_rate(app: Any, seconds: float) -> float:
    rp = app.panel("Replay")
    rp.stop()
    rp.submit(rp.show_frame, 0).result(30)
    rp.play()
    t0, f0 = time.perf_counter(), rp.frame
    shown = 0
    while time.perf_counter() - t0 < seconds:
        time.sleep(0.05)
        if rp.frame >= len(rp.states) - 1:  # loop the episode
            shown += rp.frame - f0
            rp.stop()
            rp.submit(rp.show_frame, 0).result(30)
            f0 = 0
            rp.play()
    shown += rp.frame - f0
    elapsed = time.perf_counter() - t0
    rp.stop()
    return shown / elapsed


def replay_rate_under_training(seconds: float = 15.0, train_steps: int = 100_000,
                               methods: Sequence[str] | None = None) -> dict[str, Any]:
    """Replay frames per second alone and while trainings of ``methods`` run, one job each
    (default: the baseline and the default method, two trainings; browser connected)."""
    from playwright.sync_api import sync_playwright

    from fgo_studio.data.generate import generate_dataset
    from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, get_method
    from trainers.jobs.manager import JobManager
    from viewers.studio.app import StudioApp
    from viewers.panels.train import quickstart_train_config

    methods = tuple(dict.fromkeys((DEFAULT_BASELINE, DEFAULT_METHOD) if methods is None else methods))
    for m in methods:
        get_method(m)
    ws = Path(tempfile.mkdtemp(prefix="fgo-bench-ws-"))
    profile = tempfile.mkdtemp(prefix="fgo-bench-chromium-")
    data = ws / "data" / "lift.zarr"
    generate_dataset("lift", episodes=2, noise="human", seed=0, out=data, obs_mode="lowdim", progress=False)
    app = StudioApp(task="lift", port=0, verbose=False, workspace=ws)
    jm = JobManager(ws / "runs", max_concurrent=max(2, len(methods)))
    try:
        rp = app.panel("Replay")
        rp.submit(rp.open, str(data)).result(60)
        with sync_playwright() as pw:
            ctx = _browser(pw, profile)
            try:
                page = ctx.new_page()
                page.set_default_timeout(300_000)
                page.goto(app.url)
                page.get_by_role("tab", name="Replay", exact=True).click(force=True)
                alone = _replay_rate(app, seconds)
                for p in methods:
                    jm.submit("train", {"config": quickstart_train_config(p, str(data), train_steps)}, name=f"bench-{p}")
                deadline = time.monotonic() + 300
                while time.monotonic() < deadline:  # both trainings past their start-up (imports, data)
                    jm.tick()
                    if all(jm.progress(f"bench-{p}") for p in methods):
                        break
                    time.sleep(1.0)
                busy = _replay_rate(app, seconds)
                running = sum(r.state == "running" for r in jm.tick())
            finally:
                ctx.close()
    finally:
        for r in jm.list():
            if r.state in ("queued", "running"):
                jm.cancel(r.id)
        for r in jm.list(refresh=False):
            try:
                jm.wait(r.id, timeout=60)
            except Exception:  # noqa: BLE001
                pass
        app.close()
        shutil.rmtree(ws, ignore_errors=True)
        shutil.rmtree(profile, ignore_errors=True)
    return {"alone_fps": alone, "two_trainings_fps": busy, "ratio": busy / alone if alone else float("nan"),
            "trainings_running": running, "trained_methods": list(methods), "control_rate_hz": 20.0}
