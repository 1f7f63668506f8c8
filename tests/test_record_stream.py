"""The VR pose stream for real: a WebSocket server on a free port, a real ``websockets`` client,
a real lift env and dataset. The session is stepped by the test, one step per accepted message,
so every expected target can be computed exactly."""

from __future__ import annotations

import json
import urllib.request

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from fgo_studio.data.store import ReplayStore
from fgo_studio.sim.actions import matrix_from_rot6d
from recorders.session import RecordingSession, SessionConfig
from recorders.sources.frames import axis_matrix
from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource
from tests._record_helpers import lift_env, pose_msg, wait_until


@pytest.fixture(scope="module")
def env():
    e = lift_env()
    yield e
    e.close()


def _source(**kw) -> PoseStreamSource:
    src = PoseStreamSource(PoseStreamConfig(port=0, **kw))
    src.start()
    return src


def _send_and_step(ws, src, session, text) -> None:
    """Send one message, wait until the server took it, then run one control step."""
    n = src.counts()["handled"]
    ws.send(text)
    wait_until(lambda: src.counts()["handled"] > n, what="the server to apply the message")
    session.step()


def test_streamed_trajectory_is_recorded_through_clutch_offset_and_scaling(env, tmp_path):
    out = str(tmp_path / "vr.zarr")
    src = _source(pos_scale=0.5, rot_scale=0.5)
    session = RecordingSession(env, src, SessionConfig(out=out, realtime=False))
    try:
        eef0, R0 = session.target[0], session.target[1]
        A = axis_matrix("-z,-x,y")
        c0 = np.array([0.1, 1.2, -0.3])  # where the operator's hand happens to be (WebXR frame)
        with connect(src.address) as ws:
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
            _send_and_step(ws, src, session, pose_msg(c0, grip=1.0))  # engage: the offset is captured here
            assert src.status()["engaged"]
            expected = []
            for k in range(1, 41):
                # forward (−z in WebXR), up (+y) and a turn about the up axis, within every step limit
                c = c0 + np.array([0.0, 0.002 * k, -0.004 * k])
                Rc = Rotation.from_rotvec([0.0, 0.01 * k, 0.0]).as_matrix()
                _send_and_step(ws, src, session, pose_msg(c, Rc, grip=1.0, trigger=min(1.0, k / 20)))
                pos = eef0 + 0.5 * A @ (c - c0)
                R = Rotation.from_rotvec(0.5 * A @ np.array([0.0, 0.01 * k, 0.0])).as_matrix() @ R0
                expected.append((pos, R, 2 * min(1.0, k / 20) - 1))
            _send_and_step(ws, src, session, json.dumps({"type": "event", "name": "save"}))
        assert [r.steps for r in session.saved] == [41]
    finally:
        session.close()
        src.close()
    store = ReplayStore.open(out)
    assert store.n_episodes == 1 and store.attrs["source"] == "teleop"
    assert store.attrs["teleop"]["episodes"][0]["source"] == "vr"
    act = store.get_episode(0)["action"]
    np.testing.assert_allclose(act[0, :3], eef0, atol=1e-6)  # engaging does not move the robot
    for a, (pos, R, g) in zip(act[1:], expected):
        np.testing.assert_allclose(a[:3], pos, atol=1e-5)
        np.testing.assert_allclose(matrix_from_rot6d(a[3:9]), R, atol=1e-5)
        assert a[9] == pytest.approx(g, abs=1e-6)
    assert act[-1, 2] - eef0[2] == pytest.approx(0.5 * 0.002 * 40, abs=1e-5)  # robot z from WebXR y, halved
    assert act[-1, 0] - eef0[0] == pytest.approx(0.5 * 0.004 * 40, abs=1e-5)  # robot x from WebXR −z

    # the dataset opens and trains: windows, stats and one loss step of a small policy
    import torch

    from fgo_studio.config import make_policy_config
    from fgo_studio.data.windows import WindowDataset, compute_stats
    from fgo_studio.policies import make_policy

    obs_keys = ["agent_pos", "object_state"]
    ds = WindowDataset(store, obs_keys, horizon=16, n_obs_steps=2, n_action_steps=8)
    shapes = {k: tuple(store.key_info(k)[0]) for k in obs_keys}
    policy = make_policy(make_policy_config("fgo", obs_shapes=shapes, action_dim=10, preset="cpu-small"))
    policy.set_normalizer_stats(compute_stats(store, ["action", *obs_keys]))
    batch = torch.utils.data.default_collate([ds[i] for i in range(4)])
    loss = policy.compute_loss(batch, generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss)


def test_stale_stream_holds_and_disengages_then_regrip_engages_without_a_jump(env, tmp_path):
    import time

    src = _source(stale_after=0.2)
    session = RecordingSession(env, src, SessionConfig(out=str(tmp_path / "s.zarr"), realtime=False))
    try:
        with connect(src.address) as ws:
            ws.recv(timeout=5)
            c = np.array([0.0, 1.0, 0.0])
            _send_and_step(ws, src, session, pose_msg(c, grip=1.0))
            for _ in range(5):
                c = c + [0.0, 0.0, -0.01]
                _send_and_step(ws, src, session, pose_msg(c, grip=1.0))
            held = session.target[0]
            time.sleep(0.3)  # the stream goes silent
            for _ in range(3):
                session.step()
            st = src.status()
            assert st["stream"] == "stale" and not st["engaged"] and st["stale_disengages"] == 1
            np.testing.assert_allclose(session.target[0], held, atol=1e-9)
            # the stream comes back 20 cm further on, grip still held: accepted, but no re-engage
            c = c + [0.0, 0.0, -0.2]
            _send_and_step(ws, src, session, pose_msg(c, grip=1.0))
            assert src.counts()["rejected"].get("jump", 0) == 0
            assert not src.status()["engaged"] and src.status()["need_regrip"]
            np.testing.assert_allclose(session.target[0], held, atol=1e-9)
            _send_and_step(ws, src, session, pose_msg(c, grip=0.0))  # release
            _send_and_step(ws, src, session, pose_msg(c, grip=1.0))  # grip again: offset captured here
            assert src.status()["engaged"] and src.counts()["engages"] == 2
            np.testing.assert_allclose(session.target[0], held, atol=1e-9)  # no jump
            _send_and_step(ws, src, session, pose_msg(c + [0.0, 0.0, -0.01], grip=1.0))
            np.testing.assert_allclose(session.target[0], held + [0.01, 0.0, 0.0], atol=1e-9)
    finally:
        session.close()
        src.close()


def test_a_jump_is_rejected_and_disengages(env, tmp_path):
    src = _source()
    session = RecordingSession(env, src, SessionConfig(out=str(tmp_path / "j.zarr"), realtime=False))
    try:
        with connect(src.address) as ws:
            ws.recv(timeout=5)
            c = np.array([0.0, 1.0, 0.0])
            _send_and_step(ws, src, session, pose_msg(c, grip=1.0))
            before = session.target[0]
            _send_and_step(ws, src, session, pose_msg(c + [0.0, 0.07, 0.0], grip=1.0))  # 7 cm in one message
            big_turn = Rotation.from_rotvec([0.0, np.radians(30), 0.0]).as_matrix()
            _send_and_step(ws, src, session, pose_msg(c, big_turn, grip=1.0))  # 30° in one message
            assert src.counts()["rejected"] == {"jump": 2}
            assert not src.status()["engaged"]
            np.testing.assert_allclose(session.target[0], before, atol=1e-9)
    finally:
        session.close()
        src.close()


def test_token_is_required_off_loopback():
    src = PoseStreamSource(PoseStreamConfig(host="0.0.0.0", port=0))
    assert src.token and len(src.token) >= 16  # generated, printed by the CLI
    src.start()
    try:
        base = f"ws://127.0.0.1:{src.port}/ws"
        for url in (base, base + "?token=wrong"):
            with pytest.raises(InvalidStatus) as e:
                connect(url, open_timeout=5)
            assert e.value.response.status_code == 401
        with connect(f"{base}?token={src.token}") as ws:
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
        assert src.counts()["unauthorized"] == 2
    finally:
        src.close()
    assert PoseStreamSource(PoseStreamConfig(host="127.0.0.1")).token is None  # loopback: none by default


def test_one_controller_others_observe_or_are_refused():
    src = _source()
    try:
        with connect(src.address) as a, connect(src.address) as b:
            assert json.loads(a.recv(timeout=5))["role"] == "controller"
            hello = json.loads(b.recv(timeout=5))
            assert hello["role"] == "observer" and "another controller" in hello["reason"]
            b.send(pose_msg([0, 1, 0]))
            wait_until(lambda: src.counts()["rejected"].get("not_controller") == 1, what="the observer's message to be refused")
            assert src.counts()["accepted"] == 0
        wait_until(lambda: not src.status()["connected"], what="the controller to go")
        with connect(src.address) as c:  # the slot is free again
            assert json.loads(c.recv(timeout=5))["role"] == "controller"
    finally:
        src.close()
    src = _source(extra_connections="refuse")
    try:
        with connect(src.address) as a:
            a.recv(timeout=5)
            with connect(src.address) as b:
                with pytest.raises(Exception):
                    while True:
                        b.recv(timeout=5)
                assert b.close_code == 1013 and "another controller" in b.close_reason
        assert src.counts()["refused"] == 1
    finally:
        src.close()


def test_the_webxr_page_is_served_at_root():
    src = _source()
    try:
        with urllib.request.urlopen(src.page_url, timeout=5) as r:
            assert r.headers["Content-Type"].startswith("text/html")
            html = r.read().decode()
        assert "navigator.xr" in html and 'const WS_PATH = "/ws"' in html
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"http://127.0.0.1:{src.port}/nope", timeout=5)
        assert e.value.code == 404
    finally:
        src.close()


def test_tls_serves_the_page_and_the_stream_with_the_users_certificate(tmp_path):
    """--certfile/--keyfile: https page and wss stream with a self-signed certificate made here."""
    import shutil
    import ssl
    import subprocess

    from fgo_studio.errors import ConfigError

    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed to make the test certificate (scripts/setup.sh installs it)")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=127.0.0.1",
                    "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True, timeout=60)
    src = _source(certfile=str(cert), keyfile=str(key))
    try:
        assert src.address.startswith("wss://127.0.0.1:") and src.page_url.startswith("https://127.0.0.1:")
        trust = ssl.create_default_context(cafile=str(cert))
        with urllib.request.urlopen(src.page_url, timeout=5, context=trust) as r:
            assert "navigator.xr" in r.read().decode()
        with pytest.raises(urllib.error.URLError):  # an untrusting client is turned away by TLS itself
            urllib.request.urlopen(src.page_url, timeout=5, context=ssl.create_default_context())
        with connect(src.address, ssl=trust) as ws:
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
            ws.send(pose_msg([0.1, 1.0, -0.2]))
            wait_until(lambda: src.counts()["accepted"] == 1, what="the pose to arrive over wss")
        with pytest.raises(Exception):  # plain ws:// to a TLS server does not get a session
            connect(src.address.replace("wss://", "ws://"), open_timeout=3)
    finally:
        src.close()
    with pytest.raises(ConfigError, match="cannot load TLS certificate"):
        _source(certfile=str(key), keyfile=str(key))


def test_hello_and_status_say_what_the_session_does(env, tmp_path):
    """A client that connects before the scene is built hears ``starting``; once a session owns
    the source it hears the session's own state (``recording``), in ``hello`` and in ``status``."""
    src = _source(status_period=0.2)
    try:
        with connect(src.address) as ws:
            hello = json.loads(ws.recv(timeout=5))
            assert hello["type"] == "hello" and hello["session"] == "starting"
            session = RecordingSession(env, src, SessionConfig(out=str(tmp_path / "d.zarr"), realtime=False))
            src.session_state = lambda: session.state
            try:
                seen = []
                wait_until(lambda: seen.append(json.loads(ws.recv(timeout=5))) or seen[-1].get("session") == "recording",
                           timeout=10, what="a status saying recording")
                assert seen[-1]["type"] == "status"
            finally:
                session.close()
    finally:
        src.close()


def test_http_garbage_is_logged_as_one_line(caplog):
    import logging
    import socket
    import time

    src = _source()
    try:
        with caplog.at_level(logging.DEBUG, logger="recorders.pose_stream.server"):
            with socket.create_connection(("127.0.0.1", src.port)) as s:
                s.sendall(b"GARBAGE \x00\x01 not http\r\n\r\n")
                time.sleep(0.3)
            wait_until(lambda: any("handshake failed" in r.getMessage() for r in caplog.records), timeout=10,
                       what="the failed handshake to be logged")
        failed = [r for r in caplog.records if "handshake failed" in r.getMessage()]
        assert failed and all(r.exc_info is None and "\n" not in r.getMessage() for r in failed)
        assert "did not receive a valid HTTP request" in failed[0].getMessage()
        with connect(src.address) as ws:  # and the server still serves
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
    finally:
        src.close()
