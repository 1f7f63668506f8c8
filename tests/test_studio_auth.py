"""The studio's login off loopback (viewers.studio.auth): bound to 0.0.0.0, reached over 127.0.0.1
only, with no token, a wrong one and the right one, by a real WebSocket client, plain HTTP and
(once) headless Chromium through viser's own client. No traffic leaves this machine."""

from __future__ import annotations

import http.client
import shutil
import socket
import ssl
import subprocess
import time

import pytest

from fgo_studio.errors import ConfigError

from _browser import chromium_page, needs_chromium

TOKEN = "s3cret-token"


def _get(port: int, path: str, headers: dict | None = None, tls: bool = False):
    if tls:
        ctx = ssl.create_default_context()
        ctx.check_hostname, ctx.verify_mode = False, ssl.CERT_NONE
        c = http.client.HTTPSConnection("127.0.0.1", port, timeout=10, context=ctx)
    else:
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        c.request("GET", path, headers=headers or {})
        r = c.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        c.close()


def _ws(url: str, headers: dict | None = None, tls: bool = False) -> bytes:
    """Open a viser WebSocket at ``url`` and return the first message the server sends."""
    import viser
    from websockets.sync.client import connect

    kw = {}
    if tls:
        ctx = ssl.create_default_context()
        ctx.check_hostname, ctx.verify_mode = False, ssl.CERT_NONE
        kw["ssl"] = ctx
    with connect(url, subprotocols=["viser-v" + viser.__version__], additional_headers=headers, open_timeout=10, max_size=None, **kw) as ws:
        return ws.recv(timeout=10)


def _status_of_refused_ws(url: str) -> int:
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as exc:
        _ws(url)
    return exc.value.response.status_code


@pytest.fixture()
def fronted(request):
    """A bare viser server on loopback behind an AuthFront bound to 0.0.0.0 (kwargs via indirect param)."""
    import viser

    from viewers.studio.auth import AuthFront

    kw = getattr(request, "param", {})
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    front = AuthFront(server.get_port(), "0.0.0.0", 0, TOKEN, **kw)
    front.start()
    try:
        yield front
    finally:
        front.stop()
        server.stop()


def test_http_needs_the_token_and_viser_never_sees_a_refused_client(fronted):
    port = fronted.port
    for path in ("/", "/?token=", "/?token=wrong", f"/?token={TOKEN}x", "/index.html"):
        status, _, body = _get(port, path)
        assert status == 401, path
        assert b"valid token is required" in body
    assert fronted.stats.relayed == 0 and fronted.stats.unauthorized == 5
    # a wrong cookie, and the right token under another studio's (port's) cookie name
    assert _get(port, "/", {"Cookie": f"{fronted.cookie_name}=wrong"})[0] == 401
    assert _get(port, "/", {"Cookie": f"fgo_studio_token_{port + 1}={TOKEN}"})[0] == 401
    assert fronted.stats.relayed == 0
    # the right token: a redirect that drops it from the URL and sets the cookie ...
    status, headers, _ = _get(port, f"/?token={TOKEN}&x=1")
    assert status == 303 and headers["location"] == "/?x=1"
    cookie = headers["set-cookie"]
    assert cookie.startswith(f"{fronted.cookie_name}={TOKEN};") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    # ... with which viser's page is served
    status, headers, body = _get(port, "/", {"Cookie": cookie.split(";")[0]})
    assert status == 200 and body.lstrip().lower().startswith(b"<!doctype html>")
    assert fronted.stats.relayed == 1


def test_websocket_needs_the_token(fronted):
    base = f"ws://127.0.0.1:{fronted.port}/"
    assert _status_of_refused_ws(base) == 401
    assert _status_of_refused_ws(base + "?token=wrong") == 401
    assert fronted.stats.relayed == 0
    assert len(_ws(base + f"?token={TOKEN}")) > 0  # viser speaks: its first message arrives
    assert len(_ws(base, {"Cookie": f"{fronted.cookie_name}={TOKEN}"})) > 0
    assert fronted.stats.relayed == 2


@pytest.mark.parametrize("fronted", [{"head_timeout_s": 0.3}], indirect=True)
def test_a_silent_or_garbage_socket_is_dropped_before_viser(fronted):
    with socket.create_connection(("127.0.0.1", fronted.port), timeout=5) as s:
        t0 = time.monotonic()
        assert s.recv(100) == b""  # closed by the front
        assert time.monotonic() - t0 < 3
    with socket.create_connection(("127.0.0.1", fronted.port), timeout=5) as s:
        s.sendall(b"\x16\x03\x01garbage-not-http\r\n\r\n")
        assert s.recv(100) == b""
    assert fronted.stats.dropped == 2 and fronted.stats.relayed == 0


def test_tls_front(tmp_path):
    import viser

    from viewers.studio.auth import AuthFront, tls_context

    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed to make the test certificate (scripts/setup.sh installs it)")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    front = AuthFront(server.get_port(), "0.0.0.0", 0, TOKEN, tls_context(str(cert), str(key)))
    front.start()
    try:
        assert _get(front.port, "/", tls=True)[0] == 401
        status, headers, _ = _get(front.port, f"/?token={TOKEN}", tls=True)
        assert status == 303 and "Secure" in headers["set-cookie"]
        assert len(_ws(f"wss://127.0.0.1:{front.port}/?token={TOKEN}", tls=True)) > 0
        with socket.create_connection(("127.0.0.1", front.port), timeout=5) as s:  # plain HTTP to a TLS port
            s.sendall(b"GET / HTTP/1.1\r\n\r\n")
            assert s.recv(100) == b""
    finally:
        front.stop()
        server.stop()
    with pytest.raises(ConfigError, match="go together"):
        tls_context(str(cert), None)
    with pytest.raises(ConfigError, match="cannot load TLS certificate"):
        tls_context(str(key), str(key))


def test_token_rules_and_the_command_refuses_an_empty_token():
    from recorders.net import reachable_hosts
    from viewers.studio.auth import studio_token
    from viewers.studio.command import main

    assert studio_token("127.0.0.1", None) is None and studio_token("localhost", None) is None
    assert studio_token("127.0.0.1", "given") == "given"
    a, b = studio_token("0.0.0.0", None), studio_token("192.168.1.5", None)
    assert len(a) >= 20 and a != b
    for empty in ("", "  "):
        with pytest.raises(ConfigError, match="must not be empty"):
            studio_token("0.0.0.0", empty)
        with pytest.raises(ConfigError, match="must not be empty"):
            main(["--host", "0.0.0.0", "--token", empty])
    with pytest.raises(ConfigError, match="go together"):
        main(["--certfile", "c.pem"])
    hosts = reachable_hosts("0.0.0.0")
    assert hosts and all(h != "0.0.0.0" for h in hosts)
    assert reachable_hosts("10.1.2.3") == ["10.1.2.3"]


def test_cli_empty_token_is_one_line_exit_2(tmp_path):
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name("fgo-studio")
    r = subprocess.run([str(exe), "studio", "--host", "0.0.0.0", "--token", "", "--workspace", str(tmp_path / "ws")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    out = (r.stdout + r.stderr).strip().splitlines()
    assert len(out) == 1 and "token must not be empty" in out[0], out


# --- the real studio ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    from viewers.studio.app import StudioApp

    app = StudioApp(task="lift", host="0.0.0.0", port=0, verbose=False, panels=[],
                    workspace=tmp_path_factory.mktemp("workspace"))
    try:
        yield app
    finally:
        app.close()


def test_studio_on_all_interfaces_generates_a_token_and_checks_it(studio):
    assert studio.token and studio.url == f"http://127.0.0.1:{studio.port}/?token={studio.token}"
    assert studio.server.get_port() != studio.port  # viser itself listens elsewhere, on loopback
    assert _get(studio.port, "/")[0] == 401
    assert _status_of_refused_ws(f"ws://127.0.0.1:{studio.port}/?token=nope") == 401
    assert len(_ws(f"ws://127.0.0.1:{studio.port}/?token={studio.token}")) > 0
    assert studio.url_for("10.0.0.7") == f"http://10.0.0.7:{studio.port}/?token={studio.token}"


@needs_chromium
def test_a_browser_opening_the_printed_url_gets_the_studio(studio):
    """viser's own client, through the redirect and the cookie: its WebSocket reaches the server."""
    with chromium_page(studio.url, server=studio.server) as page:
        assert "token=" not in page.url  # the redirect took the token out of the address bar
        assert len(studio.server.get_clients()) == 1
        status = page.request.get(f"http://127.0.0.1:{studio.port}/").status  # the cookie alone lets it back in
        assert status == 200
    assert _get(studio.port, "/")[0] == 401  # a client without the cookie still may not
