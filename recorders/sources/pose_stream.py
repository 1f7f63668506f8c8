"""VR pose stream: a WebSocket server (default ``ws://127.0.0.1:8765/ws``) that turns controller
poses into end-effector targets, and serves the WebXR page at ``/`` (:mod:`recorders.sources.webxr`).

Safety, in the order a message meets it (docs/pose_stream.md):
1. connection: a token (query ``?token=``) is required off loopback; one controlling connection
   at a time, others observe (their messages are counted ``not_controller``) or are refused;
2. per message: size limit, per-connection token-bucket rate limit, full validation
   (:mod:`recorders.sources.pose_protocol`), then jump rejection (a move larger than
   ``jump_pos`` / ``jump_rot_deg`` from the last accepted pose, while that pose is younger than
   ``stale_after``, is rejected and disengages: a one-message tracking glitch costs only that
   message, a real relocation is accepted once the old pose is stale);
3. per control step (:meth:`PoseStreamSource.poll`): a stream silent for ``stale_after`` holds
   the pose and disengages, and re-engaging needs the grip pressed again; on engage the
   controller-to-target offset is captured, so the target starts where the robot is.
Rejections are counted per reason; nothing a client sends can stop the server.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import secrets
import ssl
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError
from recorders.sources.base import EVENTS, Source, SourceCommand
from recorders.sources.frames import WEBXR_TO_ROBOT, axis_matrix, to_robot
from recorders.sources.pose_protocol import EventMessage, PoseSample, Rejected, parse_message


class _OneLine(logging.Filter):
    """Fold a record's exception into its one line: a client that sends HTTP garbage (a port
    scanner, a browser speaking TLS to a plain socket) logs one line, not a handshake traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.exc_info[1] is not None:
            e = record.exc_info[1]
            cause = e.__cause__ or e.__context__
            record.msg = f"{record.getMessage()}: {type(e).__name__}: {e}" + (f" ({cause})" if cause else "")
            record.args, record.exc_info, record.exc_text = (), None, None
        return True


SERVER_LOG = logging.getLogger("recorders.pose_stream.server")
"""The WebSocket server's own log (handshakes, connections); every record is one line."""
SERVER_LOG.addFilter(_OneLine())


@dataclass(frozen=True)
class PoseStreamConfig:
    """Settings of the pose-stream server and of the controller-to-robot mapping."""

    host: str = "127.0.0.1"
    """Address to bind. Anything but loopback requires a token."""
    port: int = 8765
    """TCP port (0 picks a free one)."""
    path: str = "/ws"
    """WebSocket path; the WebXR page is served at ``/``."""
    token: str | None = None
    """Token clients must pass as ``?token=``. None: none on loopback, generated otherwise."""
    hand: Literal["right", "left"] = "right"
    """Controller that drives the robot; the other hand's messages are ignored."""
    axes: str = WEBXR_TO_ROBOT
    """Robot x, y, z from signed stream axes (see :mod:`recorders.sources.frames`)."""
    pos_scale: float = 1.0
    """Robot motion per metre of controller motion."""
    rot_scale: float = 1.0
    """Robot rotation per radian of controller rotation."""
    grip_threshold: float = 0.5
    """Squeeze value at or above which the clutch is held."""
    stale_after: float = 0.2
    """Seconds without an accepted pose after which the robot holds and disengages."""
    jump_pos: float = 0.06
    """Largest controller move between two messages [m]; more is rejected as a jump."""
    jump_rot_deg: float = 25.0
    """Largest controller rotation between two messages [deg]."""
    max_message_bytes: int = 4096
    """Per-message size limit; longer messages are rejected (``too_large``)."""
    hard_max_bytes: int = 65536
    """Messages longer than this close the connection (WebSocket code 1009)."""
    rate_hz: float = 200.0
    """Per-connection sustained message rate (token bucket); excess is ``rate_limited``."""
    rate_burst: int = 40
    """Token-bucket capacity (messages)."""
    extra_connections: Literal["observe", "refuse"] = "observe"
    """What a second connection gets while a controller is connected."""
    button_events: tuple[tuple[str, tuple[str, ...]], ...] = (("a", ("success", "save")), ("b", ("discard",)))
    """Button -> events fired when it is pressed (A marks success and saves, B discards)."""
    status_period: float = 0.25
    """Seconds between status messages the server sends to each client."""
    certfile: str | None = None
    """TLS certificate (PEM); with ``keyfile`` the server speaks https/wss."""
    keyfile: str | None = None

    def __post_init__(self) -> None:
        axis_matrix(self.axes)
        if self.token is not None and not self.token.strip():
            raise ConfigError("token must not be empty (an empty token would let any client in); "
                              "leave --token out to get a generated one")
        if not self.path.startswith("/") or self.path == "/":
            raise ConfigError(f"path must start with '/' and not be '/', got {self.path!r}")
        for name in ("pos_scale", "rot_scale", "stale_after", "jump_pos", "jump_rot_deg", "rate_hz"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.grip_threshold <= 1:
            raise ConfigError(f"grip_threshold must be in (0, 1], got {self.grip_threshold!r}")
        if self.rate_burst < 1 or self.max_message_bytes < 64 or self.hard_max_bytes < self.max_message_bytes:
            raise ConfigError(f"need rate_burst >= 1 and 64 <= max_message_bytes <= hard_max_bytes, got "
                              f"{self.rate_burst=} {self.max_message_bytes=} {self.hard_max_bytes=}")
        if (self.certfile is None) != (self.keyfile is None):
            raise ConfigError("certfile and keyfile go together; give both or neither")
        for _, evs in self.button_events:
            bad = [e for e in evs if e not in EVENTS]
            if bad:
                raise ConfigError(f"button events must be in {EVENTS}, got {bad}")


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback name or address."""
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class TokenBucket:
    """``rate`` tokens per second, at most ``burst`` banked; :meth:`take` spends one."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.t = float(burst), time.monotonic()

    def take(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


@dataclass
class _Latest:
    pos: np.ndarray
    R: np.ndarray
    trigger: float
    grip: float
    t_recv: float
    t_sent: float


@dataclass
class _Stats:
    received: int = 0
    handled: int = 0
    accepted: int = 0
    events: int = 0
    ignored_hand: int = 0
    rejected: Counter = field(default_factory=Counter)
    unauthorized: int = 0
    refused: int = 0
    connections: int = 0
    engages: int = 0
    stale_disengages: int = 0


class PoseStreamSource(Source):
    """The VR source: a WebSocket server in background threads, polled by the session."""

    name = "vr"

    def __init__(self, config: PoseStreamConfig = PoseStreamConfig()) -> None:
        super().__init__()
        self.config = config
        self._A = axis_matrix(config.axes)
        self.token = config.token
        if self.token is None and not is_loopback(config.host):
            self.token = secrets.token_urlsafe(16)
        self._lock = threading.Lock()
        self._stats = _Stats()
        self._latest: _Latest | None = None
        self._ref: tuple[np.ndarray, np.ndarray, float] | None = None  # last accepted pose (jump reference)
        self._buttons: dict[str, bool] = {}
        self._need_regrip = False
        self._engaged = False
        self._gripper = -1.0
        self._c0: tuple[np.ndarray, np.ndarray] | None = None
        self._e0: tuple[np.ndarray, np.ndarray] | None = None
        self._controller = None
        self._controller_peer: str | None = None
        self.session_state: Callable[[], str] = lambda: "starting"
        """What the recording session is doing (``starting`` until its owner points this at the
        session: ``idle``, ``recording``, ...; ``closed`` after it). Sent in ``hello`` and every
        ``status`` message as ``session``, so a client that connects while the scene is still
        being built knows its poses drive nothing yet."""
        self._observers = 0
        self._server = None
        self._thread: threading.Thread | None = None
        self.port = config.port

    # --- server lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        from websockets.sync.server import serve

        if self._server is not None:
            return
        ctx = None
        if self.config.certfile:
            ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            try:
                ctx.load_cert_chain(self.config.certfile, self.config.keyfile)
            except (OSError, ssl.SSLError) as e:
                raise ConfigError(f"cannot load TLS certificate {self.config.certfile!r} / key {self.config.keyfile!r}: {e}") from None
        try:
            self._server = serve(
                self._handler, self.config.host, self.config.port, ssl=ctx,
                process_request=self._process_request, max_size=self.config.hard_max_bytes,
                compression=None, max_queue=64, open_timeout=5, ping_interval=5, ping_timeout=10,
                logger=SERVER_LOG,
            )
        except OSError as e:
            raise ConfigError(f"cannot listen on {self.config.host}:{self.config.port} ({e.strerror or e}); "
                              f"choose another --port or stop the program using it") from None
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, name="pose-stream", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._server = None

    @property
    def _scheme(self) -> str:
        return "s" if self.config.certfile else ""

    def _url_host(self) -> str:
        h = self.config.host
        return f"[{h}]" if ":" in h else h

    @property
    def address(self) -> str:
        """The WebSocket URL clients connect to (with the token, if one is required)."""
        q = f"?token={self.token}" if self.token else ""
        return f"ws{self._scheme}://{self._url_host()}:{self.port}{self.config.path}{q}"

    @property
    def page_url(self) -> str:
        """URL of the WebXR page."""
        q = f"?token={self.token}" if self.token else ""
        return f"http{self._scheme}://{self._url_host()}:{self.port}/{q}"

    # --- HTTP: the page, the token ---------------------------------------------------------------
    def _process_request(self, connection, request):
        from urllib.parse import parse_qs, urlsplit

        from recorders.sources.webxr import page_html

        url = urlsplit(request.path)
        if url.path in ("/", "/index.html"):
            resp = connection.respond(200, page_html(self.config.path))
            del resp.headers["Content-Type"]
            resp.headers["Content-Type"] = "text/html; charset=utf-8"
            resp.headers["Cache-Control"] = "no-store"
            return resp
        if url.path != self.config.path:
            return connection.respond(404, f"not found: {url.path}; the pose stream is at {self.config.path} and the WebXR page at /\n")
        if self.token is not None:
            given = parse_qs(url.query).get("token", [""])[0]
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                with self._lock:
                    self._stats.unauthorized += 1
                return connection.respond(401, "a valid token is required: connect to ?token=<the token the recorder printed>\n")
        return None

    # --- per connection --------------------------------------------------------------------------
    def _handler(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        peer = str(ws.remote_address[0]) if ws.remote_address else "?"
        with self._lock:
            self._stats.connections += 1
            if self._controller is None:
                self._controller, self._controller_peer, role = ws, peer, "controller"
            elif self.config.extra_connections == "observe":
                self._observers += 1
                role = "observer"
            else:
                self._stats.refused += 1
                role = "refused"
        try:
            if role == "refused":
                ws.close(1013, "another controller is connected; try again when it disconnects")
                return
            ws.send(json.dumps({"type": "hello", "role": role, "hand": self.config.hand, "session": self._session_state(),
                                **({"reason": "another controller is connected; you observe only"} if role == "observer" else {})}))
            bucket = TokenBucket(self.config.rate_hz, self.config.rate_burst)
            last_status = 0.0
            while True:
                try:
                    msg = ws.recv(timeout=self.config.status_period)
                except TimeoutError:
                    msg = None
                if msg is not None:
                    self._handle(msg, role, bucket)
                now = time.monotonic()
                if now - last_status >= self.config.status_period:
                    last_status = now
                    ws.send(json.dumps({"type": "status", "role": role, **self._brief()}))
        except ConnectionClosed as e:
            if e.rcvd is not None and e.rcvd.code == 1009 or (e.sent is not None and e.sent.code == 1009):
                with self._lock:
                    self._stats.received += 1
                    self._stats.handled += 1
                    self._stats.rejected["too_large"] += 1
        finally:
            with self._lock:
                if role == "controller":
                    self._controller = self._controller_peer = None
                    self._need_regrip = True
                    self._buttons = {}
                elif role == "observer":
                    self._observers -= 1

    def _reject(self, reason: str) -> None:
        with self._lock:
            self._stats.rejected[reason] += 1

    def _handle(self, msg, role: str, bucket: TokenBucket) -> None:
        """Validate and apply one message (called on the connection's thread)."""
        try:
            self._handle_one(msg, role, bucket)
        finally:
            with self._lock:
                self._stats.handled += 1

    def _handle_one(self, msg, role: str, bucket: TokenBucket) -> None:
        now = time.monotonic()
        with self._lock:
            self._stats.received += 1
        n = len(msg)
        if n > self.config.max_message_bytes:
            return self._reject("too_large")
        if not bucket.take(now):
            return self._reject("rate_limited")
        if role != "controller":
            return self._reject("not_controller")
        try:
            parsed = parse_message(msg, hand=self.config.hand, max_bytes=self.config.max_message_bytes)
        except Rejected as e:
            return self._reject(e.reason)
        if isinstance(parsed, EventMessage):
            with self._lock:
                self._stats.events += 1
            self.emit(parsed.name)
            return
        self._apply_pose(parsed, now)

    def _apply_pose(self, s: PoseSample, now: float) -> None:
        if s.hand != self.config.hand:
            with self._lock:
                self._stats.ignored_hand += 1
            return
        pos, R = to_robot(self._A, s.pos, s.R)
        fire: list[str] = []
        with self._lock:
            ref = self._ref  # the last accepted pose; after stale_after it no longer vouches for anything
            if ref is not None and now - ref[2] <= self.config.stale_after:
                dp = float(np.linalg.norm(pos - ref[0]))
                # rotation angle from the trace (scipy's Rotation costs ~0.5 ms a message on this path)
                da = float(np.degrees(np.arccos(np.clip((np.trace(R @ ref[1].T) - 1.0) / 2.0, -1.0, 1.0))))
                if dp > self.config.jump_pos or da > self.config.jump_rot_deg:
                    self._stats.rejected["jump"] += 1
                    self._need_regrip = True  # a tracking glitch: hold until the grip is pressed again
                    return
            self._stats.accepted += 1
            self._ref = (pos, R, now)
            self._latest = _Latest(pos, R, s.trigger, s.grip, now, s.t)
            if s.grip < self.config.grip_threshold:
                self._need_regrip = False
            for button, evs in self.config.button_events:
                pressed = s.buttons.get(button, False)
                if pressed and not self._buttons.get(button, False):
                    fire += list(evs)
                self._buttons[button] = pressed
            self._stats.events += len(fire)
        for e in fire:
            self.emit(e)

    # --- per control step ------------------------------------------------------------------------
    def reset(self, env, target_pos, target_R) -> None:
        with self._lock:  # a reset moves the robot: capture a fresh offset on the next engage
            if self._engaged:
                self._need_regrip = True
            self._engaged = False

    def poll(self, env, now, target_pos, target_R) -> SourceCommand:
        events = self.take_events()
        cfg = self.config
        with self._lock:
            s = self._latest
            if s is None or now - s.t_recv > cfg.stale_after:
                if self._engaged:
                    self._stats.stale_disengages += 1
                if s is not None:
                    self._need_regrip = True
                self._engaged = False
                return SourceCommand(None, None, self._gripper, False, events, None)
            self._gripper = 2.0 * s.trigger - 1.0
            want = s.grip >= cfg.grip_threshold and not self._need_regrip
            if want and not self._engaged:
                self._c0 = (s.pos.copy(), s.R.copy())
                self._e0 = (np.array(target_pos, np.float64), np.array(target_R, np.float64))
                self._stats.engages += 1
            self._engaged = want
            if not want:
                return SourceCommand(None, None, self._gripper, False, events, s.t_recv)
            (c0p, c0R), (e0p, e0R) = self._c0, self._e0
            pos = e0p + cfg.pos_scale * (s.pos - c0p)
            rel = Rotation.from_matrix(s.R @ c0R.T).as_rotvec() * cfg.rot_scale
            R = Rotation.from_rotvec(rel).as_matrix() @ e0R
            return SourceCommand(pos, R, self._gripper, True, events, s.t_recv, s.t_sent)

    # --- for the user ----------------------------------------------------------------------------
    def _brief(self) -> dict:
        with self._lock:
            brief = {"accepted": self._stats.accepted, "rejected": int(sum(self._stats.rejected.values())),
                     "engaged": self._engaged}
        return {**brief, "session": self._session_state()}

    def _session_state(self) -> str:
        try:
            return str(self.session_state())
        except Exception:  # noqa: BLE001 - a status line must never drop the connection
            return "unknown"

    def counts(self) -> dict:
        """Message counts: ``received``, ``handled`` (fully applied), ``accepted``, ``events``, ``ignored_hand``,
        ``rejected`` (per reason), ``unauthorized``, ``refused``, ``connections``, ``engages``, ``stale_disengages``."""
        with self._lock:
            st = self._stats
            return {"received": st.received, "handled": st.handled, "accepted": st.accepted, "events": st.events,
                    "ignored_hand": st.ignored_hand, "rejected": dict(st.rejected), "unauthorized": st.unauthorized,
                    "refused": st.refused, "connections": st.connections, "engages": st.engages,
                    "stale_disengages": st.stale_disengages}

    def status(self) -> dict:
        now = time.monotonic()
        with self._lock:
            s = self._latest
            stream = "none" if s is None else ("live" if now - s.t_recv <= self.config.stale_after else "stale")
            conn = {"connected": self._controller is not None, "controller": self._controller_peer,
                    "observers": self._observers, "stream": stream, "engaged": self._engaged,
                    "need_regrip": self._need_regrip}
        return {"source": self.name, "address": self.address, "page": self.page_url, **conn, **self.counts()}
