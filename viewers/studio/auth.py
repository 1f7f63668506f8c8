"""A login for the studio off loopback: an authenticating front in the studio's own process.

viser (1.1) has no hook to refuse a connection: its websockets server answers every HTTP request
and accepts every upgrade that names its subprotocol, on whatever address it binds. So when the
studio must check a token (any non-loopback address, or a ``--token`` given) or speak TLS, viser
binds ``127.0.0.1`` on a free port and :class:`AuthFront` binds the address the user asked for.
For each TCP connection the front reads the HTTP request head, **before viser sees a byte**:

1. no complete head within :data:`HEAD_TIMEOUT_S` (a slowloris socket) or one over
   :data:`MAX_HEAD_BYTES`: the connection is closed;
2. no valid token (query ``?token=`` or the studio's cookie): ``401`` and close; viser never
   hears of the client;
3. a valid ``?token=`` on a page load (GET, not an upgrade): ``303`` to the same URL without the
   token, setting an ``HttpOnly; SameSite=Strict`` cookie named for the port, so the page's own
   requests and its WebSocket (which carry the cookie, not the query) pass too;
4. otherwise the head is forwarded to viser and the bytes are relayed both ways until either
   side closes.

Tokens are compared with :func:`hmac.compare_digest`. Like the recorder's pose stream
(:mod:`recorders.sources.pose_stream`): no token is needed on loopback unless one is given, one
is generated (``secrets.token_urlsafe(16)``) off loopback, and an empty token is a
``ConfigError``. TLS (``certfile`` + ``keyfile``, PEM) is served by the front, so the studio
speaks ``https``/``wss``. Loopback itself stays trusted: a local user who finds viser's own
port reaches it without a token, as with the recorder.
"""

from __future__ import annotations

import asyncio
import hmac
import http.cookies
import logging
import secrets
import ssl
import threading
from dataclasses import dataclass
from urllib.parse import parse_qsl, urlencode, urlsplit

from fgo_studio.errors import ConfigError
from recorders.sources.pose_stream import is_loopback

log = logging.getLogger(__name__)

HEAD_TIMEOUT_S = 10.0
"""Seconds a client has to send its complete HTTP request head."""
MAX_HEAD_BYTES = 16384
"""Largest HTTP request head accepted [bytes]."""
COOKIE_PREFIX = "fgo_studio_token_"
"""The login cookie is ``COOKIE_PREFIX + port``: browsers share cookies across the ports of a
host, so two studios on one machine keep theirs apart."""


def studio_token(host: str, token: str | None) -> str | None:
    """The token the studio requires: ``token`` when given, generated off loopback, else ``None``.

    Raises ``ConfigError`` for an empty (or blank) token: it would let any client in.
    """
    if token is not None and not token.strip():
        raise ConfigError("token must not be empty (an empty token would let any client in); "
                          "leave --token out to get a generated one")
    if token is None and not is_loopback(host):
        return secrets.token_urlsafe(16)
    return token


def tls_context(certfile: str | None, keyfile: str | None) -> ssl.SSLContext | None:
    """A server TLS context from a PEM certificate and key, or ``None`` when neither is given.

    Raises ``ConfigError`` when only one is given or they cannot be loaded.
    """
    if (certfile is None) != (keyfile is None):
        raise ConfigError("certfile and keyfile go together; give both or neither")
    if certfile is None:
        return None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        ctx.load_cert_chain(certfile, keyfile)
    except (OSError, ssl.SSLError) as e:
        raise ConfigError(f"cannot load TLS certificate {certfile!r} / key {keyfile!r}: {e}") from None
    return ctx


@dataclass
class FrontStats:
    """What the front saw: connections relayed to viser, refused for the token, or dropped."""

    relayed: int = 0
    unauthorized: int = 0
    redirected: int = 0
    dropped: int = 0
    """Heads that never completed in time, were too large or were not HTTP."""


def _response(status: str, body: str = "", headers: tuple[tuple[str, str], ...] = ()) -> bytes:
    data = body.encode()
    lines = [f"HTTP/1.1 {status}", "Content-Type: text/plain; charset=utf-8", f"Content-Length: {len(data)}",
             "Cache-Control: no-store", "Connection: close", *(f"{k}: {v}" for k, v in headers)]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + data


class AuthFront:
    """The authenticating front: binds ``host:port`` and relays authenticated connections to viser.

    Args:
        backend_port: the port viser listens on at ``127.0.0.1``.
        host: interface to bind (``0.0.0.0``: every interface).
        port: port to bind; 0 picks a free one; when busy the next ones are tried (as viser does).
        token: the token clients must present, or ``None`` to relay everyone (TLS on loopback).
        ssl_context: serve TLS with it (see :func:`tls_context`), or plain TCP.
        head_timeout_s: seconds a client has to send its request head.

    Use :meth:`start` / :meth:`stop`; :attr:`port` is the bound port, :attr:`stats` the counters.
    """

    def __init__(self, backend_port: int, host: str, port: int, token: str | None,
                 ssl_context: ssl.SSLContext | None = None, head_timeout_s: float = HEAD_TIMEOUT_S) -> None:
        self.backend_port = int(backend_port)
        self.host = host
        self.port = int(port)
        self.token = token
        self.ssl_context = ssl_context
        self.head_timeout_s = float(head_timeout_s)
        self.stats = FrontStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.base_events.Server | None = None
        self._thread: threading.Thread | None = None
        self._tasks: set[asyncio.Task] = set()

    @property
    def cookie_name(self) -> str:
        return f"{COOKIE_PREFIX}{self.port}"

    # --- life cycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Bind and serve in a daemon thread; ``ConfigError`` when no port can be bound."""
        loop = asyncio.new_event_loop()
        started: list[BaseException | None] = []
        ready = threading.Event()

        def run() -> None:
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self._bind())
                started.append(None)
            except BaseException as e:  # noqa: BLE001 - handed to the starting thread
                started.append(e)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        self._loop = loop
        self._thread = threading.Thread(target=run, name="studio-auth-front", daemon=True)
        self._thread.start()
        ready.wait()
        if started[0] is not None:
            self._thread.join()
            self._loop = None
            e = started[0]
            if isinstance(e, OSError):
                raise ConfigError(f"cannot listen on {self.host}:{self.port} ({e.strerror or e}); "
                                  f"choose another --port or stop the program using it") from None
            raise e

    async def _bind(self) -> None:
        last: OSError | None = None
        for attempt in range(1 if self.port == 0 else 100):
            try:
                self._server = await asyncio.start_server(
                    self._serve, self.host, self.port + attempt, ssl=self.ssl_context, limit=MAX_HEAD_BYTES,
                    ssl_handshake_timeout=self.head_timeout_s if self.ssl_context else None)
                self.port = self._server.sockets[0].getsockname()[1]
                return
            except OSError as e:
                last = e
        assert last is not None
        raise last

    def stop(self) -> None:
        """Stop listening and close every relayed connection (idempotent)."""
        loop, self._loop = self._loop, None
        if loop is None:
            return

        async def shutdown() -> None:
            if self._server is not None:
                self._server.close()
            for t in list(self._tasks):
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)

        try:
            asyncio.run_coroutine_threadsafe(shutdown(), loop).result(timeout=5)
        except Exception:  # noqa: BLE001 - a loop already gone
            log.debug("auth front shutdown", exc_info=True)
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=5)

    # --- per connection ----------------------------------------------------------------------
    def _authorized(self, query: str, headers: dict[str, str]) -> tuple[bool, bool]:
        """(token valid, valid token came in the query)."""
        if self.token is None:
            return True, False
        want = self.token.encode()
        given = dict(parse_qsl(query, keep_blank_values=True)).get("token")
        if given is not None and hmac.compare_digest(given.encode(), want):
            return True, True
        cookie = http.cookies.SimpleCookie()
        try:
            cookie.load(headers.get("cookie", ""))
        except http.cookies.CookieError:
            return False, False
        morsel = cookie.get(self.cookie_name)
        return (morsel is not None and hmac.compare_digest(morsel.value.encode(), want)), False

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        peer = writer.get_extra_info("peername")
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), self.head_timeout_s)
                request_line, *header_lines = head.decode("latin-1").split("\r\n")
                method, target, _version = request_line.split(" ", 2)
            except (asyncio.TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError,
                    ConnectionError, ssl.SSLError):
                self.stats.dropped += 1
                return
            headers = {}
            for line in header_lines:
                k, sep, v = line.partition(":")
                if sep:
                    headers[k.strip().lower()] = v.strip()
            url = urlsplit(target)
            ok, in_query = self._authorized(url.query, headers)
            if not ok:
                self.stats.unauthorized += 1
                log.info("studio: refused a connection from %s without a valid token (%s %s)", peer and peer[0], method, url.path)
                writer.write(_response("401 Unauthorized", "FGO Studio: a valid token is required; open the URL the studio "
                                                           "printed (it ends in ?token=...)\n"))
                await writer.drain()
                return
            upgrade = headers.get("upgrade", "").lower() == "websocket"
            if in_query and not upgrade and method == "GET":
                self.stats.redirected += 1
                rest = urlencode([(k, v) for k, v in parse_qsl(url.query, keep_blank_values=True) if k != "token"])
                location = (url.path or "/") + (f"?{rest}" if rest else "")
                cookie = f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict" + ("; Secure" if self.ssl_context else "")
                writer.write(_response("303 See Other", "", (("Location", location), ("Set-Cookie", cookie))))
                await writer.drain()
                return
            await self._relay(head, reader, writer)
        except (ConnectionError, OSError, ssl.SSLError):
            pass
        finally:
            writer.close()
            if task is not None:
                self._tasks.discard(task)

    async def _relay(self, head: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.backend_port)
        except OSError:
            writer.write(_response("502 Bad Gateway", "FGO Studio: the viewer is not answering\n"))
            return
        self.stats.relayed += 1
        up_writer.write(head)

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            try:
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            except (ConnectionError, OSError, ssl.SSLError):
                pass
            finally:
                dst.close()

        try:
            await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))
        finally:
            up_writer.close()
