"""Parse and validate pose-stream messages (docs/pose_stream.md); pure functions, no I/O.

Every message is JSON text. :func:`parse_message` returns a :class:`PoseSample` or an
:class:`EventMessage`, or raises :class:`Rejected` with one reason from :data:`REASONS`, so the
server can count rejections per reason and never act on a bad message. Poses come back in the
stream's own frame (WebXR: Y up, −Z forward); the axis convention is applied by the source.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from recorders.sources.base import EVENTS

REASONS = (
    "too_large",        # longer than the per-message limit
    "not_text",         # a binary frame
    "malformed_json",   # not JSON
    "not_object",       # JSON, but not an object
    "unknown_type",     # "type" missing or not pose / oculus / event
    "missing_field",    # a required field is absent
    "wrong_type",       # a field of the wrong JSON type (a bool where a number is needed, ...)
    "wrong_length",     # pos not 3, quat not 4, matrix not 16 numbers
    "non_finite",       # NaN or inf (JSON has neither, but Python's json accepts them)
    "bad_quaternion",   # norm outside [0.9, 1.1] (near zero included); closer ones are normalised
    "non_rigid_matrix", # rotation block not orthonormal with det +1, or last row not [0 0 0 1]
    "out_of_range",     # trigger/grip outside [0, 1], a position beyond MAX_POSITION, a bad hand
    "unknown_event",    # an event name outside EVENTS
    "rate_limited",     # faster than the per-connection rate limit
    "jump",             # moved more than the jump threshold since the previous message
    "not_controller",   # sent by a connection that only observes
)
"""Why a message was rejected; the server counts each."""

MAX_POSITION = 10.0
"""Largest accepted controller position norm [m]; tracking never reports more."""
QUAT_NORM_TOL = 0.1
"""Quaternions with ``|‖q‖ − 1| <= QUAT_NORM_TOL`` are normalised; others are rejected."""
RIGID_TOL = 1e-3
"""Largest entry of ``RᵀR − I`` (and of ``det R − 1``) in an accepted 4×4 matrix."""
HANDS = ("right", "left")


class Rejected(ValueError):
    """A message failed validation; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class PoseSample:
    """One controller pose in the stream's frame.

    Attributes:
        t: sender's timestamp [s] (informational).
        hand: ``"right"`` or ``"left"``.
        pos: ``(3,)`` position [m].
        R: ``(3, 3)`` rotation (orthonormal, det +1).
        trigger: analog trigger in [0, 1] (drives the gripper).
        grip: analog squeeze in [0, 1] (the clutch).
        buttons: lower-case button name -> pressed (``a``, ``b``; others passed through).
    """

    t: float
    hand: str
    pos: np.ndarray
    R: np.ndarray
    trigger: float
    grip: float
    buttons: dict[str, bool] = field(default_factory=dict)


@dataclass(frozen=True)
class EventMessage:
    name: str


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_float(x, key: str) -> float:
    """``float(x)`` of a JSON number; an integer too large for a float (JSON allows any number of
    digits) is ``out_of_range``, never an ``OverflowError`` that would drop the connection."""
    try:
        return float(x)
    except OverflowError:
        raise Rejected("out_of_range", f"{key!r} holds a number too large for a float ({len(str(abs(x)))} digits)") from None


def _numbers(obj: dict, key: str, n: int | tuple[int, ...]) -> np.ndarray:
    if key not in obj:
        raise Rejected("missing_field", f"{key!r} is required")
    v = obj[key]
    if isinstance(v, list) and v and all(isinstance(r, list) for r in v):  # nested 4x4 rows
        v = [x for r in v for x in r]
    if not isinstance(v, list):
        raise Rejected("wrong_type", f"{key!r} must be a list of numbers, got {type(v).__name__}")
    sizes = (n,) if isinstance(n, int) else n
    if len(v) not in sizes:
        raise Rejected("wrong_length", f"{key!r} must hold {' or '.join(map(str, sizes))} numbers, got {len(v)}")
    if not all(_is_number(x) for x in v):
        raise Rejected("wrong_type", f"{key!r} must hold numbers only")
    a = np.asarray([_as_float(x, key) for x in v], dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise Rejected("non_finite", f"{key!r} holds NaN or inf")
    return a


def _scalar(obj: dict, key: str, default: float | None = None, lo: float = 0.0, hi: float = 1.0) -> float:
    if key not in obj:
        if default is None:
            raise Rejected("missing_field", f"{key!r} is required")
        return default
    v = obj[key]
    if isinstance(v, list) and len(v) == 1:  # oculus_reader's 1-tuples, e.g. "rightTrig": [0.3]
        v = v[0]
    if not _is_number(v):
        raise Rejected("wrong_type", f"{key!r} must be a number, got {type(v).__name__}")
    v = _as_float(v, key)
    if not math.isfinite(v):
        raise Rejected("non_finite", f"{key!r} is {v}")
    if not lo - 1e-6 <= v <= hi + 1e-6:
        raise Rejected("out_of_range", f"{key!r} must be in [{lo}, {hi}], got {v}")
    return float(min(max(v, lo), hi))


def rotation_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """``(4,)`` quaternion ``[w, x, y, z]`` -> ``(3, 3)``; normalised when close to unit, else ``Rejected``."""
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise Rejected("bad_quaternion", f"quaternion norm must be about 1, got {n:.4g}")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rigid_from_matrix(m16: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-major 4×4 (16 numbers) -> ``(pos (3,), R (3, 3))``; ``Rejected`` unless rigid."""
    M = m16.reshape(4, 4)
    R = M[:3, :3]
    if np.max(np.abs(M[3] - [0.0, 0.0, 0.0, 1.0])) > RIGID_TOL:
        raise Rejected("non_rigid_matrix", f"last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if err > RIGID_TOL or abs(det - 1.0) > RIGID_TOL:
        raise Rejected("non_rigid_matrix", f"rotation block must be orthonormal with det +1 (max |RᵀR−I| {err:.2g}, det {det:.4g})")
    U, _, Vt = np.linalg.svd(R)  # remove the last rounding error
    return M[:3, 3].copy(), U @ Vt


def _check_pos(pos: np.ndarray) -> np.ndarray:
    if float(np.linalg.norm(pos)) > MAX_POSITION:
        raise Rejected("out_of_range", f"position must be within {MAX_POSITION} m of the origin, got {np.linalg.norm(pos):.3g} m")
    return pos


def _buttons(obj: dict) -> dict[str, bool]:
    b = obj.get("buttons", {})
    if not isinstance(b, dict):
        raise Rejected("wrong_type", f"'buttons' must be an object, got {type(b).__name__}")
    out = {}
    for k, v in b.items():
        if not isinstance(v, bool):
            raise Rejected("wrong_type", f"button {k!r} must be true or false, got {v!r}")
        out[str(k).lower()] = v
    return out


def _parse_pose(obj: dict) -> PoseSample:
    t = _scalar(obj, "t", default=0.0, lo=-1e12, hi=1e12)
    hand = obj.get("hand", "right")
    if hand not in HANDS:
        raise Rejected("out_of_range", f"'hand' must be one of {HANDS}, got {hand!r}")
    if "matrix" in obj:
        pos, R = rigid_from_matrix(_numbers(obj, "matrix", 16))
    else:
        pos = _numbers(obj, "pos", 3)
        R = rotation_from_quat_wxyz(_numbers(obj, "quat", 4))
    return PoseSample(t, hand, _check_pos(pos), R, _scalar(obj, "trigger", 0.0), _scalar(obj, "grip", 0.0), _buttons(obj))


_OCULUS_KEYS = {  # hand -> (transform key, button a, button b, grip bool, grip analog, trigger bool, trigger analog)
    "right": ("r", "A", "B", "RG", "rightGrip", "RTr", "rightTrig"),
    "left": ("l", "X", "Y", "LG", "leftGrip", "LTr", "leftTrig"),
}


def _parse_oculus(obj: dict, hand: str) -> PoseSample:
    tr = obj.get("transforms")
    if not isinstance(tr, dict):
        raise Rejected("missing_field" if tr is None else "wrong_type", "'transforms' must be an object {'r': [16 numbers], 'l': [...]}")
    key, a, b, gb, ga, tb, ta = _OCULUS_KEYS[hand]
    pos, R = rigid_from_matrix(_numbers(tr, key, 16))
    btn = obj.get("buttons", {})
    if not isinstance(btn, dict):
        raise Rejected("wrong_type", f"'buttons' must be an object, got {type(btn).__name__}")

    def flag(name: str) -> bool:
        v = btn.get(name, False)
        if not isinstance(v, bool):
            raise Rejected("wrong_type", f"button {name!r} must be true or false, got {v!r}")
        return v

    grip = _scalar(btn, ga, default=float(flag(gb)))
    trigger = _scalar(btn, ta, default=float(flag(tb)))
    return PoseSample(0.0, hand, _check_pos(pos), R, trigger, grip, {"a": flag(a), "b": flag(b)})


def parse_message(text, hand: str = "right", max_bytes: int = 4096) -> PoseSample | EventMessage:
    """Validate one message; raises :class:`Rejected`.

    Args:
        text: the WebSocket message (``str``; ``bytes`` is rejected as ``not_text``).
        hand: which controller of an ``oculus`` message to read.
        max_bytes: per-message size limit (UTF-8 bytes).
    """
    if not isinstance(text, str):
        raise Rejected("not_text", "messages must be JSON text frames, got a binary frame")
    if len(text) > max_bytes or len(text.encode("utf-8", "surrogatepass")) > max_bytes:
        raise Rejected("too_large", f"message is longer than {max_bytes} bytes")
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise Rejected("malformed_json", f"not JSON ({str(e)[:60]})") from None
    if not isinstance(obj, dict):
        raise Rejected("not_object", f"a message must be a JSON object, got {type(obj).__name__}")
    kind = obj.get("type")
    if kind == "pose":
        return _parse_pose(obj)
    if kind == "oculus":
        return _parse_oculus(obj, hand)
    if kind == "event":
        name = obj.get("name")
        if name not in EVENTS:
            raise Rejected("unknown_event", f"event name must be one of {EVENTS}, got {name!r}")
        return EventMessage(name)
    raise Rejected("unknown_type", f"'type' must be 'pose', 'oculus' or 'event', got {kind!r}")
