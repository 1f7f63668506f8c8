"""The addresses other machines reach a server on (the recorder's pose stream, the studio)."""

from __future__ import annotations

import socket

from recorders.sources.pose_stream import is_loopback


def reachable_hosts(host: str) -> list[str]:
    """Addresses other machines can use for a server bound to ``host``.

    A wildcard (``0.0.0.0``, ``::``, ``""``) gives this machine's non-loopback IPv4 addresses
    (the default route's first; found without sending a packet), else ``[host]``.
    """
    if host not in ("0.0.0.0", "::", ""):
        return [host]
    found: list[str] = []
    try:  # the default route's address: a UDP "connect" only picks a route, it sends nothing
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1 (RFC 5737)
            found.append(s.getsockname()[0])
    except OSError:
        pass
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET):
            found.append(info[4][0])
    except OSError:
        pass
    out = [a for a in dict.fromkeys(found) if not is_loopback(a) and a != "0.0.0.0"]
    return out or ["127.0.0.1"]


__all__ = ["reachable_hosts"]
