"""Pose-stream message validation, axis conventions, the safety filter and the CLI's bad input
(pure functions and a subprocess; no env)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError
from recorders.safety import SafetyLimits
from recorders.sources.frames import axis_matrix, to_robot
from recorders.sources.pose_protocol import EventMessage, PoseSample, Rejected, parse_message

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOOD = {"type": "pose", "t": 1.5, "hand": "right", "pos": [0.1, 1.2, -0.3], "quat": [1.0, 0.0, 0.0, 0.0],
        "trigger": 0.2, "grip": 1.0, "buttons": {"a": True, "b": False}}


def _reason(msg) -> str:
    with pytest.raises(Rejected) as e:
        parse_message(msg if isinstance(msg, (str, bytes)) else json.dumps(msg))
    return e.value.reason


def test_good_messages_parse():
    p = parse_message(json.dumps(GOOD))
    assert isinstance(p, PoseSample) and p.buttons == {"a": True, "b": False} and p.trigger == 0.2
    np.testing.assert_allclose(p.pos, GOOD["pos"])
    np.testing.assert_allclose(p.R, np.eye(3))
    # a 4x4 row-major matrix may replace pos + quat; nested rows are accepted too
    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, [1.0, 2.0, 3.0]
    for m in (M.flatten().tolist(), M.tolist()):
        p = parse_message(json.dumps({"type": "pose", "matrix": m}))
        np.testing.assert_allclose(p.R, R, atol=1e-12)
        np.testing.assert_allclose(p.pos, [1.0, 2.0, 3.0])
    assert parse_message('{"type": "event", "name": "discard"}') == EventMessage("discard")


def test_near_unit_quaternions_are_normalised_and_far_ones_rejected():
    q = Rotation.from_rotvec([0.0, 0.5, 0.0]).as_quat()  # xyzw
    wxyz = [q[3], q[0], q[1], q[2]]
    p = parse_message(json.dumps({**GOOD, "quat": [1.05 * v for v in wxyz]}))
    np.testing.assert_allclose(p.R, Rotation.from_rotvec([0.0, 0.5, 0.0]).as_matrix(), atol=1e-12)
    for bad in ([0, 0, 0, 0], [1e-8, 0, 0, 0], [1.2, 0, 0, 0]):
        assert _reason({**GOOD, "quat": bad}) == "bad_quaternion"


def test_oculus_reader_dictionary_is_accepted_as_it_is():
    M = np.eye(4)
    M[:3, 3] = [0.2, 0.9, -0.1]
    msg = {"type": "oculus", "transforms": {"r": M.flatten().tolist(), "l": np.eye(4).flatten().tolist()},
           "buttons": {"A": True, "B": False, "RG": True, "RTr": False, "rightGrip": [0.8], "rightTrig": [0.4],
                       "X": False, "Y": True, "LG": False, "LTr": False, "leftGrip": [0.0], "leftTrig": [0.0]}}
    p = parse_message(json.dumps(msg))
    assert p.hand == "right" and p.grip == 0.8 and p.trigger == 0.4 and p.buttons == {"a": True, "b": False}
    np.testing.assert_allclose(p.pos, [0.2, 0.9, -0.1])
    left = parse_message(json.dumps(msg), hand="left")
    assert left.buttons == {"a": False, "b": True} and left.grip == 0.0
    del msg["buttons"]["rightGrip"]  # the boolean RG stands in for a missing analog value
    assert parse_message(json.dumps(msg)).grip == 1.0


@pytest.mark.parametrize("msg, reason", [
    ("{not json", "malformed_json"),
    (b"\x00\x01", "not_text"),
    ("[1, 2]", "not_object"),
    ({"type": "teleport"}, "unknown_type"),
    ({k: v for k, v in GOOD.items() if k != "quat"}, "missing_field"),
    ({**GOOD, "pos": "1,2,3"}, "wrong_type"),
    ({**GOOD, "grip": True}, "wrong_type"),
    ({**GOOD, "buttons": {"a": 1}}, "wrong_type"),
    ({**GOOD, "pos": [1.0, 2.0]}, "wrong_length"),
    ({**GOOD, "pos": [float("nan"), 0.0, 0.0]}, "non_finite"),
    ({**GOOD, "trigger": float("-inf")}, "non_finite"),
    ({"type": "pose", "matrix": (np.eye(4) * 2).flatten().tolist()}, "non_rigid_matrix"),
    ({"type": "pose", "matrix": np.diag([1.0, 1.0, -1.0, 1.0]).flatten().tolist()}, "non_rigid_matrix"),
    ({**GOOD, "trigger": 1.2}, "out_of_range"),
    ({**GOOD, "pos": [0.0, 50.0, 0.0]}, "out_of_range"),
    ({**GOOD, "hand": "both"}, "out_of_range"),
    ({"type": "event", "name": "quit"}, "unknown_event"),
    ({**GOOD, "pad": "x" * 5000}, "too_large"),
    # a 400-digit integer is valid JSON but no float: out_of_range, not an OverflowError (issue 26)
    ({**GOOD, "pos": [10 ** 400, 0.0, 0.0]}, "out_of_range"),
    ({**GOOD, "grip": 10 ** 400}, "out_of_range"),
    ({**GOOD, "trigger": -(10 ** 400)}, "out_of_range"),
    ({**GOOD, "t": 10 ** 400}, "out_of_range"),
    ({"type": "pose", "matrix": [10 ** 400] + [0.0] * 15}, "out_of_range"),
    ({"type": "oculus", "transforms": {"r": [10 ** 400] + [0.0] * 15}}, "out_of_range"),
])
def test_bad_messages_are_rejected_with_their_reason(msg, reason):
    assert _reason(msg) == reason


def test_axis_convention_maps_webxr_to_robot():
    A = axis_matrix("-z,-x,y")
    np.testing.assert_allclose(A @ [0, 0, -1], [1, 0, 0])  # WebXR forward -> robot +x
    np.testing.assert_allclose(A @ [0, 1, 0], [0, 0, 1])  # WebXR up -> robot +z
    np.testing.assert_allclose(A @ [-1, 0, 0], [0, 1, 0])  # WebXR left -> robot +y
    yaw = Rotation.from_rotvec([0, 0.3, 0]).as_matrix()  # turning about WebXR up
    _, R = to_robot(A, np.zeros(3), yaw)
    np.testing.assert_allclose(Rotation.from_matrix(R).as_rotvec(), [0, 0, 0.3], atol=1e-12)  # = yaw about robot z
    for bad in ("x,y", "x,x,z", "x,y,-z", "a,b,c"):
        with pytest.raises(ConfigError):
            axis_matrix(bad)


def test_safety_limits_step_and_clamp():
    lim = SafetyLimits((-0.3, -0.3, 0.8), (0.3, 0.3, 1.2), max_step_pos=0.03, max_step_rot=0.2)
    p, R, limited = lim.apply(np.zeros(3) + [0, 0, 1.0], np.eye(3), np.array([0.1, 0.0, 1.0]), Rotation.from_rotvec([0, 0, 1.0]).as_matrix())
    assert limited
    np.testing.assert_allclose(p, [0.03, 0.0, 1.0])
    np.testing.assert_allclose(Rotation.from_matrix(R).as_rotvec(), [0, 0, 0.2], atol=1e-12)
    p, _, limited = lim.apply(np.array([0.29, 0.0, 1.0]), np.eye(3), np.array([0.31, 0.0, 1.0]), np.eye(3))
    assert limited and p[0] == 0.3
    p, R, limited = lim.apply(np.array([0.0, 0.0, 1.0]), np.eye(3), np.array([np.nan, 0, 0]), np.eye(3))
    assert limited and np.all(np.isfinite(p))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fgo_studio.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_an_empty_token_is_a_configuration_error_not_an_open_door():
    from fgo_studio.errors import ConfigError
    from recorders.sources.pose_stream import PoseStreamConfig

    for token in ("", "   "):
        with pytest.raises(ConfigError, match="token must not be empty"):
            PoseStreamConfig(host="0.0.0.0", token=token)
    assert PoseStreamConfig(host="0.0.0.0", token="s3cret").token == "s3cret"


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path):
    r = _cli("record", "--input", "vr", "--axes", "x,x,z", "--out", str(tmp_path / "a.zarr"))
    assert r.returncode == 2 and "axis spec" in r.stderr and "Traceback" not in r.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _cli("record", "--input", "vr", "--port", str(port), "--out", str(tmp_path / "b.zarr"))
    assert r.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in r.stderr and "Traceback" not in r.stderr
    r = _cli("record", "--task", "nope", "--out", str(tmp_path / "c.zarr"))
    assert r.returncode == 2 and "unknown task 'nope'" in r.stderr
    r = _cli("record", "--input", "vr", "--host", "0.0.0.0", "--token", "", "--out", str(tmp_path / "d.zarr"))
    assert r.returncode == 2 and "token must not be empty" in r.stderr and "Traceback" not in r.stderr
