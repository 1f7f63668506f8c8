"""Fuzzing the pose stream over a real WebSocket while a real session records at 20 Hz.

More than 10,000 messages (malformed, wrongly typed, wrong lengths, NaN/inf, bad quaternions,
non-rigid matrices, out of range, oversized, binary, jumps, an observer's) mixed with a good
controller trajectory. The server must stay up, count every message under the reason it was
built for, and the recorded episode must hold zero bad steps: finite, inside the workspace box,
and within the per-step motion limits.
"""

from __future__ import annotations

import json
import random
import threading

import numpy as np
from scipy.spatial.transform import Rotation
from websockets.sync.client import connect

from fgo_studio.data.store import ReplayStore
from fgo_studio.sim.actions import matrix_from_rot6d
from recorders.session import RecordingSession, SessionConfig
from recorders.sources.pose_stream import PoseStreamConfig, PoseStreamSource
from tests._record_helpers import lift_env, pose_msg, wait_until

N_MESSAGES = 10_500


def _path(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth controller path (WebXR frame): a 15 cm loop with a slow wrist turn; ``(n, 3)``, ``(n, 3, 3)``."""
    a = 2 * np.pi * np.arange(n) / 1500
    pos = np.stack([0.15 * np.sin(a), 1.1 + 0.1 * np.sin(2 * a), -0.45 + 0.15 * np.cos(a)], axis=1)
    rv = np.stack([np.zeros(n), 0.4 * np.sin(a), 0.2 * np.sin(3 * a)], axis=1)
    return pos, Rotation.from_rotvec(rv).as_matrix()


PATH_POS, PATH_R = _path(N_MESSAGES + 1)


def _good(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Point k of the path."""
    return PATH_POS[k], PATH_R[k]


def _bad(rng: random.Random, pos: np.ndarray, R: np.ndarray) -> tuple[str | bytes, str]:
    """One bad message and the reason the server must give."""
    good = json.loads(pose_msg(pos, R))
    mat = np.eye(4)
    mat[:3, :3], mat[:3, 3] = R, pos
    kind = rng.randrange(16)
    if kind == 0:
        text = pose_msg(pos, R)
        return text[: rng.randrange(1, len(text) - 1)], "malformed_json"
    if kind == 1:
        return rng.choice(["[1, 2, 3]", "3.5", "null", '"pose"', "true"]), "not_object"
    if kind == 2:
        return json.dumps(rng.choice([{}, {"type": "posse"}, {"type": 3}, {"pos": [0, 0, 0]}])), "unknown_type"
    if kind == 3:
        m = dict(good)
        m.pop(rng.choice(["pos", "quat"]))
        return json.dumps(m), "missing_field"
    if kind == 4:
        m = dict(good)
        key, val = rng.choice([("pos", "0,0,0"), ("pos", [True, 0.0, 0.0]), ("trigger", "0.5"), ("buttons", [1]),
                               ("buttons", {"a": 1}), ("quat", {"w": 1})])
        m[key] = val
        return json.dumps(m), "wrong_type"
    if kind == 5:
        m = dict(good)
        key, n = rng.choice([("pos", 2), ("pos", 4), ("quat", 3), ("quat", 5)])
        m[key] = [0.1] * n
        return json.dumps(m), "wrong_length"
    if kind == 6:
        m = dict(good)
        if rng.random() < 0.5:
            m["pos"] = [float("nan"), 0.0, 0.0]
        else:
            m["trigger"] = float("inf")
        return json.dumps(m), "non_finite"
    if kind == 7:
        m = dict(good)
        m["quat"] = rng.choice([[0.0, 0.0, 0.0, 0.0], [1e-9, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.5, 0.1, 0.0, 0.0]])
        return json.dumps(m), "bad_quaternion"
    if kind == 8:
        m = {k: v for k, v in good.items() if k not in ("pos", "quat")}
        bad = mat.copy()
        choice = rng.randrange(4)
        if choice == 0:
            bad[:3, :3] *= 1.5  # scaled
        elif choice == 1:
            bad[0, 1] += 0.3  # sheared
        elif choice == 2:
            bad[3] = [0.0, 0.1, 0.0, 1.0]  # projective row
        else:
            bad[:3, 0] *= -1  # a reflection (det −1)
        m["matrix"] = bad.flatten().tolist()
        return json.dumps(m), "non_rigid_matrix"
    if kind == 9:
        m = dict(good)
        key, val = rng.choice([("trigger", 1.5), ("grip", -0.2), ("pos", [20.0, 0.0, 0.0]), ("hand", "middle"),
                               # valid JSON, no float: once an OverflowError that closed the connection
                               ("pos", [10 ** 400, 0.0, 0.0]), ("grip", 10 ** 400), ("t", -(10 ** 400))])
        m[key] = val
        return json.dumps(m), "out_of_range"
    if kind == 10:
        return json.dumps({"type": "event", "name": rng.choice(["explode", "SAVE", None, 3])}), "unknown_event"
    if kind == 11:
        m = dict(good)
        m["pad"] = "x" * (4200 + rng.randrange(800))
        return json.dumps(m), "too_large"
    if kind == 12:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))), "not_text"
    if kind == 13:  # a well-formed pose 30–60 cm away: a tracking glitch
        d = np.array([rng.uniform(-1, 1) for _ in range(3)])
        return pose_msg(pos + rng.uniform(0.3, 0.6) * d / np.linalg.norm(d), R), "jump"
    if kind == 14:
        return json.dumps({"type": "oculus", "transforms": {"r": [1.0] * 16}, "buttons": {}}), "non_rigid_matrix"
    return json.dumps({"type": "oculus", "transforms": {"l": mat.flatten().tolist()}, "buttons": {}}), "missing_field"


def test_fuzzed_stream_never_writes_a_bad_step(tmp_path):
    rng = random.Random(20261214)
    # stale_after is long here so that a busy 2-core machine never turns a glitch into a stale stream
    src = PoseStreamSource(PoseStreamConfig(port=0, rate_hz=1e7, rate_burst=10**7, stale_after=5.0))
    src.start()
    env = lift_env()
    out = str(tmp_path / "fuzz.zarr")
    session = RecordingSession(env, src, SessionConfig(out=out, realtime=True, max_steps=100_000))
    stop = threading.Event()
    loop = threading.Thread(target=session.run, args=(stop,), daemon=True)
    loop.start()
    expect: dict[str, int] = {}
    sent = accepted = ignored = events = 0
    k = 0
    try:
        # max_queue=None: these clients never read the server's status messages, and a full
        # receive queue would stall their closing handshake
        with connect(src.address, max_size=None, max_queue=None) as ws, connect(src.address, max_queue=None) as observer:
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
            for i in range(N_MESSAGES):
                pos, R = _good(k)
                r = rng.random()
                if r < 0.45:
                    k += 1
                    pos, R = _good(k)
                    grip = 0.0 if k % 10 == 0 else 1.0  # released now and then, so a glitch's hold ends with a re-grip
                    if rng.random() < 0.1:
                        mat = np.eye(4)
                        mat[:3, :3], mat[:3, 3] = R, pos
                        msg = json.dumps({"type": "oculus", "transforms": {"r": mat.flatten().tolist()},
                                          "buttons": {"A": False, "B": False, "rightGrip": [grip], "rightTrig": [0.3]}})
                    else:
                        msg = pose_msg(pos, R, grip=grip, trigger=rng.random(), t=i * 0.01)
                    accepted += 1
                elif r < 0.47:
                    msg = pose_msg(pos + [0.0, 5.0, 0.0], R, hand="left")  # the other hand: ignored, never a jump
                    ignored += 1
                elif r < 0.48:
                    msg = json.dumps({"type": "event", "name": "success"})
                    events += 1
                elif r < 0.49:
                    observer.send(pose_msg(pos, R))
                    expect["not_controller"] = expect.get("not_controller", 0) + 1
                    sent += 1
                    continue
                else:
                    msg, reason = _bad(rng, pos, R)
                    expect[reason] = expect.get(reason, 0) + 1
                ws.send(msg)
                sent += 1
            wait_until(lambda: src.counts()["handled"] == sent, timeout=60, what="the server to take every message")
        # a message past the hard limit closes that connection; the server stays up
        with connect(src.address, max_size=None, max_queue=None) as ws:
            ws.recv(timeout=5)
            ws.send("x" * 100_000)
            try:
                while True:
                    ws.recv(timeout=5)
            except Exception:
                pass
            assert ws.close_code == 1009
        expect["too_large"] += 1
        sent += 1
        wait_until(lambda: src.counts()["handled"] == sent, timeout=10, what="the oversized message to be counted")
        with connect(src.address) as ws:  # still serving, and the controller slot is free again
            assert json.loads(ws.recv(timeout=5))["role"] == "controller"
            # on a fast machine the whole stream takes under a second (11 steps were seen): let
            # the episode grow long enough to check its steps before saving it
            wait_until(lambda: session.episode_steps > 40, timeout=30, what="the episode to reach 40 steps")
            ws.send(json.dumps({"type": "event", "name": "save"}))
            wait_until(lambda: session.saved, timeout=10, what="the episode to be saved")
    finally:
        stop.set()
        loop.join(timeout=10)
        session.close()
        src.close()
        env.close()
    c = src.counts()
    assert sent >= 10_000
    assert c["rejected"] == expect, (c["rejected"], expect)
    assert c["accepted"] == accepted and c["ignored_hand"] == ignored and c["events"] == events + 1
    assert sent == accepted + ignored + events + sum(expect.values())
    assert c["received"] == sent + 1  # and the final save
    assert c["engages"] >= 2  # the trajectory drove the robot, re-gripped after glitches

    # zero bad steps: every recorded action is finite, inside the box, and one small step from the last
    store = ReplayStore.open(out)
    assert store.n_episodes == 1
    act = store.get_episode(0)["action"].astype(np.float64)
    assert len(act) > 20
    lo, hi = np.array(session.spec.crop_min), np.array(session.spec.crop_max)
    assert np.all(np.isfinite(act))
    assert np.all(act[:, :3] >= lo - 1e-6) and np.all(act[:, :3] <= hi + 1e-6)
    assert np.all(np.abs(act[:, 9]) <= 1.0)
    assert np.max(np.linalg.norm(np.diff(act[:, :3], axis=0), axis=1)) <= session.limits.max_step_pos + 1e-5
    Rs = matrix_from_rot6d(act[:, 3:9])
    ang = [np.linalg.norm(Rotation.from_matrix(b @ a.T).as_rotvec()) for a, b in zip(Rs[:-1], Rs[1:])]
    assert max(ang) <= session.limits.max_step_rot + 1e-4
    assert np.ptp(act[:, :3], axis=0).max() > 0.02  # the robot did move with the good messages


def test_too_fast_messages_are_rate_limited_per_connection():
    src = PoseStreamSource(PoseStreamConfig(port=0, rate_hz=50.0, rate_burst=10))
    src.start()
    try:
        with connect(src.address) as ws:
            ws.recv(timeout=5)
            n = 600
            for i in range(n):
                ws.send(pose_msg(_good(0)[0], grip=0.0, t=i))
            wait_until(lambda: src.counts()["handled"] == n, timeout=30, what="the burst to be taken")
        c = src.counts()
        limited = c["rejected"].get("rate_limited", 0)
        assert c["accepted"] + limited == n
        assert limited > n // 2 and c["accepted"] >= 10  # the burst passed, the flood did not
    finally:
        src.close()
