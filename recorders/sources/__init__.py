"""Input sources of the recorder, one per file, behind :class:`recorders.sources.base.Source`.

| name | file | what drives the target |
|---|---|---|
| ``vr`` | ``pose_stream.py`` (+ ``webxr.py``/``webxr.html``) | controller poses over a WebSocket, clutch on the grip |
| ``keyboard`` | ``keyboard.py`` (browser), ``terminal_keyboard.py`` (raw stdin) | key presses nudge the target |
| ``gizmo`` | ``gizmo.py`` | viser transform controls in the studio |
| ``scripted`` | ``scripted.py`` | an existing scripted expert |
"""

from recorders.sources.base import EVENTS, Source, SourceCommand

__all__ = ["EVENTS", "Source", "SourceCommand"]
