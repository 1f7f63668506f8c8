"""The upgraded Replay tab: low-pass preview maths, then a real dataset replayed in Chromium."""

from __future__ import annotations


import numpy as np
import pytest

from tests._browser import chromium_page, needs_chromium, press, wait_until
from viewers.panels.replay_extras import PER_CHUNK, WHOLE, lowpass_preview, path_jerk_rms


def test_lowpass_preview_whole_and_per_chunk():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 40)[:, None]
    a = np.concatenate([np.sin(2 * np.pi * t), t, t**2], axis=1) + 0.01 * rng.standard_normal((40, 3))
    np.testing.assert_array_equal(lowpass_preview(a, 0, WHOLE), a)
    np.testing.assert_allclose(lowpass_preview(a, 16, PER_CHUNK), a, atol=1e-9)  # all 16 coefficients of each chunk
    whole, chunked = lowpass_preview(a, 4, WHOLE), lowpass_preview(a, 4, PER_CHUNK)
    assert path_jerk_rms(whole) < 0.2 * path_jerk_rms(a)
    # (per chunk, a trend makes jumps at the chunk joins: that is what the preview is for showing)
    assert np.abs(chunked - a).max() > 1e-3
    # per chunk, each 16-step block is filtered on its own: changing block 2 leaves block 1 as it was
    b = a.copy()
    b[20:] += 1.0
    np.testing.assert_allclose(lowpass_preview(b, 4, PER_CHUNK)[:16], chunked[:16])
    assert not np.allclose(lowpass_preview(b, 4, WHOLE)[:16], whole[:16])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from fgo_studio.data.generate import generate_dataset

    out = tmp_path_factory.mktemp("ws") / "data" / "lift.zarr"
    generate_dataset("lift", episodes=1, noise="human", seed=0, out=out, obs_mode="pointcloud", progress=False)
    return out


@pytest.mark.slow  # generates an episode with point clouds and replays it in software WebGL
@needs_chromium
def test_replay_clouds_trail_cursor_and_lowpass_in_the_browser(dataset):
    from fgo_studio.data.store import ReplayStore
    from viewers.studio.app import StudioApp
    from viewers.panels import ReplayPanel, SimulationPanel

    with ReplayStore.open(dataset, mode="r") as store:
        T, P = store.episode_lengths[0], store.read("point_cloud_frontview", 0, 1).shape[1]
    app = StudioApp(task="lift", port=0, verbose=False, workspace=dataset.parent.parent, panels=[SimulationPanel, ReplayPanel],
                    dataset=dataset)  # as `fgo-studio studio --dataset PATH` (typing paths is the studio test's part)
    try:
        rp = app.panel("Replay")
        x = rp.extras
        with chromium_page(app.url, (1100, 900), default_timeout_ms=90_000, server=app.server) as page:
            press(page, "Replay", role="tab")
            wait_until(lambda: rp.store is not None and x.actions is not None, timeout=60, what="the dataset to open")
            assert x.episode_list.options == (f"0 · {T} steps · scripted",)
            nodes = app.server.scene._handle_from_node_name
            for cam in ("point_cloud_frontview", "point_cloud_robot0_eye_in_hand"):
                assert nodes[f"/replay/clouds/{cam}"].points.shape == (P, 3)  # the stored number of points
            np.testing.assert_allclose(nodes["/replay/clouds/point_cloud_frontview"].points, x.clouds["point_cloud_frontview"][0], atol=2e-3)  # float16 on the wire
            raw = np.asarray(nodes["/replay/action_path"].points).copy()
            # play: frames advance, the trail grows, the plot cursor follows
            x.speed.value = 0.25  # slow enough that the pause lands before the episode ends
            press(page, "Play")
            wait_until(lambda: rp.frame >= 3, timeout=60, what="playback to advance")
            page.evaluate("document.activeElement && document.activeElement.blur()")  # Space must not click the button
            page.keyboard.press("Space")  # the play/pause hotkey
            wait_until(lambda: not rp.playing, timeout=30, what="the space key to pause")
            k = rp.frame
            wait_until(lambda: int(np.argmax(x.action_plot.data[7])) == k, timeout=5, what="the cursor at the frame")
            assert nodes["/replay/eef_trail"].points.shape[0] == k
            # the low-pass preview, typed into the slider's field
            cut = page.locator('xpath=//*[normalize-space(text())="Cutoff f"]/ancestor::div[.//input[@inputmode="decimal"]][1]'
                               '//input[@inputmode="decimal"]').first  # the slider's number field
            cut.fill("3", force=True)
            cut.press("Enter")
            wait_until(lambda: x.lp_f.value == 3 and x.metrics.get("path_jerk_filtered", 1e9) < x.metrics["path_jerk_raw"],
                       timeout=30, what="the filtered path")
            filtered = np.asarray(nodes["/replay/action_path_lowpass"].points)
            assert nodes["/replay/action_path_lowpass"].visible and np.abs(filtered - raw).max() > 1e-4
            wait_until(lambda: "→" in x.metrics_md.content, what="the JerkRMS before → after")
            assert not np.allclose(x.action_plot.data[4], x.action_plot.data[1])  # filtered x beside raw x
    finally:
        app.close()
