"""``StatusLine``: one Markdown line per panel for progress, results and errors."""

from __future__ import annotations

import re
import threading

import viser


def md_escape(text: str) -> str:
    """Escape the characters Markdown would read as formatting (paths have ``_`` and ``*``)."""
    return re.sub(r"([\\`*_\[\]<>#|])", r"\\\1", text)


class StatusLine:
    """A Markdown element showing the panel's state; ``error()`` keeps the last error message.

    Args:
        gui: the server's GUI API (the element is added where the caller's ``with`` block is).
        initial: Markdown shown first.
    """

    def __init__(self, gui: "viser.GuiApi", initial: str = "") -> None:
        self._handle = gui.add_markdown(initial)
        self._lock = threading.Lock()
        self.last_error: str | None = None

    @property
    def content(self) -> str:
        return self._handle.content

    def set(self, markdown: str) -> None:
        """Show ``markdown`` (already escaped by the caller where it holds user text)."""
        with self._lock:
            if self._handle.content != markdown:
                self._handle.content = markdown

    def error(self, message: str) -> None:
        """Show ``message`` as an error (escaped here) and remember it in :attr:`last_error`."""
        self.last_error = message
        self.set(f"**Error:** {md_escape(message)}")

    def clear_error(self) -> None:
        self.last_error = None
