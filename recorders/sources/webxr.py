"""The WebXR page (``webxr.html`` beside this file), served at ``/`` by the pose-stream server.

Opened in a Quest browser, its "Start" button enters an immersive session and streams each
controller's grip pose and buttons as ``pose`` messages (docs/pose_stream.md) over the same
host's WebSocket, once per XR frame. WebXR needs a secure context: ``adb reverse tcp:8765
tcp:8765`` makes ``http://localhost:8765`` count as one, or serve https with ``--certfile/--keyfile``.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

PAGE = Path(__file__).with_name("webxr.html")


@lru_cache(maxsize=4)
def page_html(ws_path: str = "/ws") -> str:
    """The page's HTML with the WebSocket path filled in."""
    return PAGE.read_text(encoding="utf-8").replace('"__WS_PATH__"', json.dumps(ws_path))
