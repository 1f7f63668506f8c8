"""``Panel``: what every studio panel shares (its tab, error display, hand-off to the worker)."""

from __future__ import annotations

import logging
import re
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any, Callable

from fgo_studio.errors import FGOStudioError

if TYPE_CHECKING:
    import viser

    from viewers.app import StudioApp

log = logging.getLogger(__name__)


def describe_error(e: BaseException) -> str:
    """One line for the user: our own errors already say what to do; others get their type."""
    if isinstance(e, FGOStudioError):
        return str(e)
    return f"{type(e).__name__}: {e}"


def md_escape(text: str) -> str:
    """Escape the characters Markdown would read as formatting (paths have ``_`` and ``*``)."""
    return re.sub(r"([\\`*_\[\]<>#|])", r"\\\1", text)


class Panel:
    """Base class: subclasses set :attr:`title`, build widgets in :meth:`build` and stop in :meth:`pause`.

    Attributes:
        app: the owning :class:`~viewers.app.StudioApp`.
        tab: the panel's tab; widgets are added inside ``with self.tab:``.
        last_error: the last error message shown by the panel, or ``None``.
    """

    title = "Panel"

    def __init__(self, app: "StudioApp", tabs: "viser.GuiTabGroupHandle") -> None:
        self.app = app
        self.server = app.server
        self.last_error: str | None = None
        self.tab = tabs.add_tab(self.title)
        with self.tab:
            self.build()

    def build(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def pause(self) -> None:
        """Stop whatever the panel is playing (another panel takes over the simulator)."""

    # --- helpers -------------------------------------------------------------------------------
    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` on the worker; an exception is shown in the panel, never raised here."""

        def job() -> Any:
            try:
                return fn(*args)
            except Exception as e:
                self.show_error(e)
                raise

        return self.app.worker.submit(job, label=f"{self.title}: {getattr(fn, '__name__', 'job')}")

    def show_error(self, e: BaseException | str) -> None:
        """Show an error in the panel's status and as a notification to every connected browser."""
        msg = e if isinstance(e, str) else describe_error(e)
        self.last_error = msg
        log.warning("%s: %s", self.title, msg)
        self.set_status(f"**Error:** {md_escape(msg)}")
        self.app.notify(f"{self.title}: error", msg, color="red")

    def set_status(self, markdown: str) -> None:  # pragma: no cover - overridden
        pass


class PlayingPanel(Panel):
    """A panel that plays something at the control rate through a worker ticker named :attr:`ticker`.

    Subclasses set :attr:`ticker`, create ``self.play_button`` in :meth:`build` and define
    ``_tick() -> bool`` (False stops playing).
    """

    ticker = "panel"

    @property
    def playing(self) -> bool:
        return self.app.worker.is_ticking(self.ticker)

    def _start_playing(self) -> None:
        self._set_play_label("Pause")
        self.app.worker.set_ticker(self.ticker, self._tick)

    def stop(self) -> None:
        self.app.worker.set_ticker(self.ticker, None)
        self._set_play_label("Play")

    def pause(self) -> None:
        self.stop()

    def _set_play_label(self, label: str) -> None:
        if self.play_button.label != label:
            self.play_button.label = label
