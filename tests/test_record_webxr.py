"""The WebXR page in headless Chromium, with a scripted stand-in for ``navigator.xr`` injected
before the page's own script: the page streams schema-valid pose messages over the real
WebSocket, and the robot follows them."""

from __future__ import annotations

import os
import shutil
import tempfile
import threading

import numpy as np
import pytest

from fgo_studio.data.store import ReplayStore
from recorders.session import RecordingSession, SessionConfig
from recorders.sources.pose_protocol import PoseSample, parse_message
from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource
from tests._record_helpers import lift_env, wait_until

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="Debian chromium is not installed (scripts/setup.sh)")

FRAMES_MOVING = 60
STEP_M = 0.002
FAKE_XR = """
(() => {
  // A scripted XR runtime: one right controller, squeeze held; still for 40 frames (the clutch
  // engages), then forward (−z) 2 mm per frame for 60 frames, then still; a frame every 14 ms
  // (~72 Hz) like a Quest.
  const state = {frames: 0, requested: null};
  window.__fakeXR = state;
  const button = (v) => ({value: v, pressed: v > 0.5, touched: v > 0});
  class FakeSession extends EventTarget {
    constructor() {
      super();
      this.inputSources = [{handedness: "right", targetRayMode: "tracked-pointer", gripSpace: {name: "grip-right"},
                            gamepad: {mapping: "xr-standard", buttons: [button(0.25), button(1.0), button(0), button(0), button(0), button(0)]}}];
    }
    requestReferenceSpace(type) { return Promise.resolve({type}); }
    updateRenderState(s) { this.renderState = s; return Promise.resolve(); }
    requestAnimationFrame(cb) {
      setTimeout(() => {
        state.frames++;
        const k = Math.max(0, Math.min(state.frames - 40, %(frames)d)), session = this;
        cb(performance.now(), {session, getPose: (space, ref) => (space && ref ? {transform: {
          position: {x: 0.05, y: 1.1, z: -0.3 - %(step)f * k}, orientation: {x: 0, y: 0, z: 0, w: 1}}} : null)});
      }, 14);
      return state.frames;
    }
    end() { this.dispatchEvent(new Event("end")); return Promise.resolve(); }
  }
  const xr = {isSessionSupported: () => Promise.resolve(true),
              requestSession: (mode, opts) => { state.requested = mode; return Promise.resolve(new FakeSession()); }};
  Object.defineProperty(navigator, "xr", {value: xr, configurable: true});
  window.XRWebGLLayer = function (session, gl) { this.framebuffer = null; };
})();
""" % {"frames": FRAMES_MOVING, "step": STEP_M}


def test_webxr_page_streams_valid_poses_that_move_the_robot(tmp_path):
    from playwright.sync_api import sync_playwright

    src = PoseStreamSource(PoseStreamConfig(port=0))
    src.start()
    env = lift_env()
    out = str(tmp_path / "xr.zarr")
    session = RecordingSession(env, src, SessionConfig(out=out, realtime=True))
    p0 = session.target[0]
    eef0 = env.eef_pose()[0]
    stop = threading.Event()
    loop = threading.Thread(target=session.run, args=(stop,), daemon=True)
    loop.start()
    frames_sent: list[str] = []
    profile = tempfile.mkdtemp(prefix="fgo-webxr-chromium-")
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            try:
                page = ctx.new_page()
                page.on("websocket", lambda ws: ws.on("framesent", lambda payload: frames_sent.append(payload)))
                page.add_init_script(FAKE_XR)
                page.goto(src.page_url)
                wait_until(lambda: src.status()["connected"], timeout=20, what="the page to connect")
                page.get_by_role("button", name="Start").click()
                wait_until(lambda: src.counts()["accepted"] >= FRAMES_MOVING + 60, timeout=20, what="the page to stream poses")
                assert page.evaluate("window.__fakeXR.requested") == "immersive-vr"
                wait_until(lambda: abs(session.target[0][0] - p0[0] - FRAMES_MOVING * STEP_M) < 1e-4, timeout=10,
                           what="the target to reach the controller's end point")
                wait_until(lambda: env.eef_pose()[0][0] - eef0[0] > 0.08, timeout=10, what="the robot to follow")
                page.get_by_role("button", name="Save").click()
                wait_until(lambda: session.saved, timeout=10, what="the page's Save to save the episode")
            finally:
                ctx.close()
    finally:
        stop.set()
        loop.join(timeout=10)
        session.close()
        src.close()
        env.close()
        shutil.rmtree(profile, ignore_errors=True)
    poses = [parse_message(f) for f in frames_sent if '"pose"' in f]  # raises on any invalid message
    assert len(poses) >= FRAMES_MOVING and all(isinstance(p, PoseSample) for p in poses)
    assert all(p.hand == "right" and p.grip == 1.0 and p.trigger == 0.25 and p.buttons == {"a": False, "b": False} for p in poses)
    c = src.counts()
    assert c["rejected"] == {} and c["engages"] == 1
    with ReplayStore.open(out) as store:
        act = store.get_episode(0)["action"]
        assert store.n_episodes == 1
        assert act[-1, 0] - act[0, 0] == pytest.approx(FRAMES_MOVING * STEP_M, abs=1e-4)
        np.testing.assert_allclose(act[:, 1:3], np.repeat(act[:1, 1:3], len(act), 0), atol=1e-6)  # forward only
        assert act[-1, 9] == pytest.approx(2 * 0.25 - 1)  # trigger 0.25 -> gripper −0.5
