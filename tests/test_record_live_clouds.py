"""Live point clouds while recording in the studio: drawn from the current state on the compute
worker, at a low rate, while the recording keeps its control rate (real viser server, real env)."""

import time

import numpy as np


def test_live_clouds_follow_the_state_and_never_slow_the_recording(tmp_path):
    from viewers.studio.app import StudioApp
    from viewers.panels.record import RecordPanel
    from viewers.panels.simulation import SimulationPanel

    app = StudioApp(task="lift", port=0, verbose=False, workspace=tmp_path / "ws", panels=[SimulationPanel, RecordPanel])
    try:
        rec = app.panel("Record")
        rec.live_clouds.value = True
        app.worker.submit(rec.open, "gizmo", str(tmp_path / "ws" / "data" / "mine.zarr"), 0).result(timeout=60)
        deadline = time.monotonic() + 120
        while rec.live_cloud_frames < 1:  # the first frame builds the render env (a few seconds)
            assert time.monotonic() < deadline, "no live cloud was drawn"
            time.sleep(0.1)
        steps0, frames0, t0 = rec.session.status()["episode_steps"], rec.live_cloud_frames, time.monotonic()
        time.sleep(3.0)
        dt = time.monotonic() - t0
        steps = rec.session.status()["episode_steps"] - steps0
        frames = rec.live_cloud_frames - frames0
        nodes = {n: h for n, h in app.server.scene._handle_from_node_name.items() if n.startswith("/record/live_cloud/")}
        assert set(nodes) == {"/record/live_cloud/point_cloud_frontview", "/record/live_cloud/point_cloud_robot0_eye_in_hand"}
        for h in nodes.values():
            pts = np.asarray(h.points)
            assert pts.shape[1] == 3 and len(pts) >= 100
            assert 0.5 < np.median(pts[:, 2]) < 1.5  # world frame: around the table top, not camera frame
        assert 1 <= frames <= 3.0 * dt, f"{frames} cloud frames in {dt:.1f} s (expected about 2 Hz)"
        assert steps >= 0.5 * 20 * dt, f"recording made {steps} steps in {dt:.1f} s while clouds rendered"
        # display only: the saved episode holds states, no clouds
        rec.render_after.value = False
        rec.command("save")
        deadline = time.monotonic() + 30
        while rec.session.status()["saved"] < 1:
            assert time.monotonic() < deadline, "the episode was not saved"
            time.sleep(0.05)
        app.worker.submit(rec.finish).result(timeout=30)
        from fgo_studio.data.store import ReplayStore

        with ReplayStore.open(tmp_path / "ws" / "data" / "mine.zarr", mode="r") as store:
            assert store.n_episodes == 1 and "sim_state" in store.keys()
            assert not [k for k in store.keys() if k.startswith("point_cloud")]
        rec.live_clouds.value = False
        app.compute.submit(rec._hide_live_clouds).result(timeout=30)
        assert not any(n.startswith("/record/live_cloud/") for n in app.server.scene._handle_from_node_name)
    finally:
        app.close()
