"""The studio for real: an in-process viser server, the lift scene, and headless Chromium.

One app and one browser page are shared by the module (building the robosuite scene takes a few
seconds; a software-WebGL frame takes a fraction of one). Each test drives the page the way a
user does (type, click) and checks the result on the server's side: the env's state, the panel
counters and the scene node poses that were sent to the browser.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tests._browser import canvas_pixels, chromium_page, needs_chromium, press, set_input, wait_until
from tests._data_helpers import ATTRS

ARM_BODY = "robot0_link7"
CUBE_BODY = "cube_main"

pytestmark = needs_chromium


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path_factory.mktemp("workspace"))
    yield studio
    studio.close()


@pytest.fixture(scope="module")
def page(app):
    with chromium_page(app.url, (960, 640), server=app.server) as pg:
        pg.get_by_role("button", name="Reset").wait_for(timeout=30_000)
        yield pg


def on_worker(app, fn, *args):
    """Run ``fn(*args)`` on the studio's worker thread (the only thread that touches the env)."""
    return app.worker.submit(fn, *args).result(timeout=30)


# --- server side -----------------------------------------------------------------------------------
def test_scene_has_visual_meshes_only(app):
    for body in (ARM_BODY, CUBE_BODY, "gripper0_right_leftfinger"):
        assert app.scene_node(app.body_handle_name(body, 1)).visible, body
        assert not app.scene_node(app.body_handle_name(body, 0)).visible, f"{body} collision geoms are shown"
    assert not app.scene_node("/bodies/right_eef_target/group2").visible  # controller target marker
    with pytest.raises(KeyError, match="available"):
        app.scene_node("/bodies/nope/group1")
    # The scene shows the env's pose: the cube's node sits where MuJoCo has the body.
    cube = on_worker(app, lambda: app.env.raw.sim.data.body_xpos[app.env.raw.sim.model.body_name2id(CUBE_BODY)].copy())
    np.testing.assert_allclose(app.scene_position(CUBE_BODY), cube, atol=1e-6)


def test_worker_survives_a_failing_job_and_keeps_order(app):
    from viewers.studio.workers import Worker

    errors = []
    w = Worker(rate_hz=100.0, on_error=lambda label, e: errors.append((label, str(e))))
    try:
        out = []
        w.submit(out.append, 1)
        bad = w.submit(lambda: 1 / 0, label="divide")
        w.submit(out.append, 2).result(timeout=5)
        assert out == [1, 2]
        assert isinstance(bad.exception(timeout=5), ZeroDivisionError)
        assert errors == [("divide", "division by zero")]
        ticks = []
        w.set_ticker("count", lambda: ticks.append(1) or len(ticks) < 5)
        wait_until(lambda: not w.is_ticking("count"), timeout=5, what="the ticker to stop itself")
        assert len(ticks) == 5
    finally:
        w.close()
    assert isinstance(w.submit(out.append, 3).exception(timeout=1), RuntimeError)


# --- in the browser --------------------------------------------------------------------------------
def test_browser_shows_the_scene(app, page, tmp_path):
    time.sleep(1.0)  # let the meshes arrive and a few frames render
    img, png = canvas_pixels(page)
    (tmp_path / "studio.png").write_bytes(png)
    gray = img.mean(axis=2)
    assert img.shape[0] > 300 and img.shape[1] > 300
    assert gray.std() > 20.0, f"canvas looks blank (std {gray.std():.1f})"
    # The robot's dark mount and links: an empty viser scene (light floor and walls) has none.
    dark = float((gray < 80).mean())
    assert dark > 0.003, f"no robot visible: {dark:.4f} of the pixels are dark"


def test_reset_and_step_buttons_change_the_robot(app, page):
    sim = app.simulation
    on_worker(app, sim.reset, 0)
    cube0 = app.scene_position(CUBE_BODY)
    set_input(page, sim.seed_input, "Seed", "3", 3)
    press(page, "Reset")
    wait_until(lambda: sim.seed == 3 and sim.t == 0, what="reset with seed 3")
    on_worker(app, lambda: None)  # the reset job has pushed the scene
    cube3 = app.scene_position(CUBE_BODY)
    assert np.linalg.norm(cube3[:2] - cube0[:2]) > 1e-3, "a new seed must move the cube"

    state0 = on_worker(app, app.env.get_state)
    arm0 = app.scene_position(ARM_BODY)
    for k in (1, 2):
        press(page, "Step")
        wait_until(lambda: sim.t == k, what=f"step {k}")
    state2 = on_worker(app, app.env.get_state)
    assert np.abs(state2[1:] - state0[1:]).max() > 1e-4, "stepping must change the simulator state"
    assert np.linalg.norm(app.scene_position(ARM_BODY) - arm0) > 1e-4, "the arm's scene node must move"
    wait_until(lambda: page.get_by_text("Step 2 / 200").count() == 1, what="the step counter in the page")


@pytest.mark.slow
def test_play_pause_and_play_to_success(app, page):
    sim = app.simulation
    set_input(page, sim.seed_input, "Seed", "1", 1)
    press(page, "Reset")
    wait_until(lambda: sim.seed == 1 and sim.t == 0, what="reset with seed 1")
    # Lift's seed-1 episode ends after 43 steps, 2 s at 20 Hz: on a loaded CI machine a click can
    # take far longer to arrive (once more than 10 s, while software WebGL drew the moving arm). At
    # 1 Hz the Pause below has 43 s to reach the studio mid-episode, more than Playwright's 30 s.
    app.worker.period = 1.0
    try:
        press(page, "Play")
        wait_until(lambda: sim.t >= 1, what="the rollout to play")
        sent = time.monotonic()
        press(page, "Pause")
        wait_until(lambda: not sim.playing, timeout=60, what="pause")
        took = time.monotonic() - sent
    finally:
        app.worker.period = 1.0 / app.env.spec.control_freq
    t = sim.t
    assert t >= 1 and sim.success_steps < app.env.spec.success_hold, (
        f"paused at step {t}, not mid-episode (the Pause click took {took:.1f} s to land)")
    time.sleep(0.3)
    assert sim.t == t, "pause must stop stepping"
    press(page, "Play")
    wait_until(lambda: sim.t > t, what="Play to continue the episode")  # the click has arrived
    wait_until(lambda: not sim.playing, timeout=60, what="the rollout to finish")
    assert sim.success, f"the lift expert did not succeed in {sim.t} steps"
    wait_until(lambda: page.get_by_text("Success: yes").count() == 1, what="the success indicator")


def test_a_pause_click_arriving_after_the_episode_ended_is_not_read_as_play(app):
    sim = app.simulation
    on_worker(app, sim.reset, 1)
    sim.play()
    wait_until(lambda: not sim.playing, timeout=60, what="the rollout to end by itself")
    t_end = sim.t
    assert sim.success_steps >= app.env.spec.success_hold
    sim.toggle_play()  # the click the user sent while the button still read "Pause"
    on_worker(app, lambda: None)
    assert not sim.playing and sim.t == t_end, "a stale Pause click must not start a new episode"
    assert sim.play_button.label == "Play"
    time.sleep(sim.STALE_CLICK_S)
    sim.toggle_play()  # a real Play, later: a new episode
    on_worker(app, lambda: None)  # play() queued the reset before it started the ticker
    assert sim.playing and sim.play_button.label == "Pause"
    sim.stop()
    assert sim.seed == int(sim.seed_input.value) and sim.t < t_end, "Play after an ended episode starts a new one"


@pytest.fixture(scope="module")
def tiny_dataset(app, tmp_path_factory) -> tuple[Path, np.ndarray]:
    """One 25-step lift episode of the scripted expert (states only, nothing rendered)."""
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.sim import make_expert, record_episode

    ep, _ = on_worker(app, lambda: record_episode(app.env, make_expert("lift"), render=False, seed=5, max_steps=25))
    path = app.ctx.data_dir / "lift_tiny.zarr"  # the Replay tab opens typed paths inside the workspace only
    with ReplayStore.create(path, {**ATTRS, "source": "scripted"}) as store:
        store.append_episode(ep)
    return path, ep["sim_state"]


def test_replay_panel_restores_stored_states(app, tiny_dataset):
    path, states = tiny_dataset
    replay = app.replay
    replay.submit(replay.open, str(path)).result(timeout=30)
    assert replay.last_error is None and replay.store.n_episodes == 1
    np.testing.assert_array_equal(on_worker(app, app.env.get_state), states[0])
    arm0 = app.scene_position(ARM_BODY)
    replay.submit(replay.show_frame, len(states) - 1).result(timeout=30)
    np.testing.assert_array_equal(on_worker(app, app.env.get_state), states[-1])
    assert np.linalg.norm(app.scene_position(ARM_BODY) - arm0) > 1e-3, "replaying must move the arm's scene node"
    assert replay.frame_slider.value == len(states) - 1 and replay.frame_slider.max == len(states) - 1
    assert f"frame **{len(states) - 1}** / {len(states) - 1}" in replay.status.content


def test_replay_panel_shows_bad_datasets_and_keeps_serving(app, tmp_path):
    from fgo_studio.data.store import ReplayStore

    replay = app.replay
    other = tmp_path / "stack.zarr"
    with ReplayStore.create(other, {**ATTRS, "task": "stack"}):
        pass
    corrupt = tmp_path / "corrupt.zarr"
    corrupt.mkdir()
    (corrupt / ".zgroup").write_text('{"zarr_format": 2}')
    (corrupt / ".zattrs").write_text("{ not json")
    for path, words in [(tmp_path / "missing.zarr", "no dataset at"), (other, "--task stack"), (corrupt, "corrupt.zarr"), ("", "no dataset path")]:
        fut = replay.submit(replay.open, str(path))
        assert fut.exception(timeout=30) is not None
        assert words in replay.last_error, replay.last_error
        assert replay.status.content.startswith("**Error:**")
        assert replay.store is None and replay.play_button.disabled
    with urllib.request.urlopen(app.url, timeout=10) as r:
        assert r.status == 200
    t = app.simulation.t
    on_worker(app, app.simulation.step)
    assert app.simulation.t == t + 1


@pytest.mark.slow
def test_replay_moves_the_scene(app, page, tiny_dataset):
    path, states = tiny_dataset
    replay = app.replay
    press(page, "Replay", role="tab")
    set_input(page, replay.path_input, "Dataset", str(path), str(path))
    press(page, "Open")
    wait_until(lambda: replay.store is not None and replay.frame == 0 and len(replay.states) == len(states), what="the dataset to open")
    np.testing.assert_array_equal(on_worker(app, app.env.get_state), states[0])
    arm0 = app.scene_position(ARM_BODY)
    assert replay.last_error is None

    # A user clicks Play once the page shows it enabled (a bad dataset opened before disables it).
    wait_until(lambda: page.get_by_role("button", name="Play", exact=True).is_enabled(), what="Play to be enabled in the page")
    press(page, "Play")
    wait_until(lambda: replay.frame == len(states) - 1 and not replay.playing, timeout=30, what="the replay to reach the last frame")
    np.testing.assert_array_equal(on_worker(app, app.env.get_state), states[-1])
    assert np.linalg.norm(app.scene_position(ARM_BODY) - arm0) > 1e-3, "replaying must move the arm's scene node"
    assert replay.frame_slider.value == len(states) - 1
    wait_until(lambda: page.get_by_text(f"frame {len(states) - 1} / {len(states) - 1}").count() == 1, what="the frame in the page")


@pytest.mark.slow
def test_bad_datasets_show_an_error_and_the_server_keeps_serving(app, page):
    replay = app.replay
    tmp_path = app.ctx.workspace / "bad"  # typed paths stay inside the workspace (viewers.studio.paths)
    tmp_path.mkdir(exist_ok=True)
    press(page, "Replay", role="tab")
    before = replay.store  # the module's app may hold the dataset an earlier test opened
    missing = tmp_path / "missing.zarr"
    set_input(page, replay.path_input, "Dataset", str(missing), str(missing))
    press(page, "Open")
    wait_until(lambda: replay.last_error is not None and "no dataset at" in replay.last_error, what="the missing-path error")
    wait_until(lambda: page.get_by_text("no dataset at", exact=False).count() >= 1, what="the error in the page")
    assert replay.store is before  # a refused path leaves the open dataset as it was (tests/test_studio_paths.py)

    corrupt = tmp_path / "corrupt.zarr"
    corrupt.mkdir()
    (corrupt / ".zgroup").write_text('{"zarr_format": 2}')
    (corrupt / ".zattrs").write_text("{ not json")
    set_input(page, replay.path_input, "Dataset", str(corrupt), str(corrupt))
    replay.last_error = None
    press(page, "Open")
    wait_until(lambda: replay.last_error is not None, what="the corrupt-dataset error")
    assert "corrupt.zarr" in replay.last_error or "attrs" in replay.last_error.lower(), replay.last_error
    assert replay.store is None

    # Still serving: a fresh HTTP request, and the simulation still steps from the page.
    with urllib.request.urlopen(app.url, timeout=10) as r:
        assert r.status == 200
    press(page, "Simulation", role="tab")
    t = app.simulation.t
    press(page, "Step")
    wait_until(lambda: app.simulation.t == t + 1, what="a step after the errors")


# --- the command -----------------------------------------------------------------------------------
def test_studio_command_rejects_an_unknown_task(capsys):
    from viewers.studio.command import main

    with pytest.raises(SystemExit) as exc:
        main(["--task", "nope"], prog="fgo-studio studio")
    assert exc.value.code == 2
    err = capsys.readouterr()
    assert "unknown task 'nope'" in err.out + err.err and "lift" in err.out + err.err


@pytest.mark.slow
def test_studio_command_serves_until_ctrl_c(tmp_path):
    import signal

    exe = Path(sys.executable).with_name("fgo-studio")
    proc = subprocess.Popen(
        [str(exe), "studio", "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )
    try:
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if "is running at" in line:
                url = line.split("is running at ")[1].split()[0].rstrip(".")
        assert url and url.startswith("http://127.0.0.1:"), "the command must print its loopback URL"
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
