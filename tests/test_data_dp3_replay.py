"""Replay without the simulator: a DP3-layout zarr (no sim_state) opens in the studio's Replay
panel on a real viser server and shows each frame's point cloud; the simulator is not touched."""

from __future__ import annotations

import time

import numpy as np
import pytest

from _dp3_helpers import dp3_episode, write_dp3_zarr


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from viewers.studio.app import StudioApp

    studio = StudioApp(task="lift", host="127.0.0.1", port=0, verbose=False, workspace=tmp_path_factory.mktemp("workspace"))
    yield studio
    studio.close()


def test_dp3_zarr_replays_its_point_clouds(app, tmp_path):
    eps = [dp3_episode(i, T, points=32) for i, T in enumerate((12, 9))]
    path = tmp_path / "dp3.zarr"
    write_dp3_zarr(path, eps)
    replay = app.replay
    state0 = app.worker.submit(app.env.get_state).result(timeout=30)
    replay.submit(replay.open, str(path)).result(timeout=30)
    assert replay.last_error is None and replay.store.n_episodes == 2 and replay.cloud_key == "point_cloud"
    node = replay._cloud_node
    np.testing.assert_allclose(node.points, eps[0]["point_cloud"][0, :, :3], atol=2e-3)  # viser sends float16
    # DP3's colour channels (0..1 here) are shown as 0..255 colours
    np.testing.assert_array_equal(node.colors, (eps[0]["point_cloud"][0, :, 3:] * 255).astype(np.uint8))
    replay.submit(replay.load_episode, 1).result(timeout=30)
    replay.submit(replay.show_frame, 8).result(timeout=30)
    np.testing.assert_allclose(replay._cloud_node.points, eps[1]["point_cloud"][8, :, :3], atol=2e-3)
    assert replay.frame == 8 and replay.frame_slider.max == 8
    assert "without the simulator (no simulator state)" in replay.status.content
    np.testing.assert_array_equal(app.worker.submit(app.env.get_state).result(timeout=30), state0)  # sim untouched
    # playing runs to the last frame through the same ticker as a simulator replay
    replay.submit(replay.show_frame, 0).result(timeout=30)
    replay.play()
    deadline = time.monotonic() + 30
    while (replay.frame != 8 or replay.playing) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert replay.frame == 8 and not replay.playing
    replay.submit(replay.open, "").exception(timeout=30)  # close: the cloud node goes away
    assert replay._cloud_node is None
