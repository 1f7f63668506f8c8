"""``Panel``: what every studio panel shares (its tab, status line, error display, and hand-off to
the two workers).

A panel gets a :class:`~viewers.studio.context.StudioContext` and the tab group; it builds its widgets in
:meth:`Panel.build` inside its own tab. Callbacks run on viser's threads and must return at once:
simulator work goes to the sim worker (:meth:`Panel.submit`), anything slower (inference,
traces, file I/O) to the compute worker (:meth:`Panel.compute`).
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any, Callable

from fgo_studio.errors import FGOStudioError
from viewers.widgets.status import StatusLine, md_escape

if TYPE_CHECKING:
    import viser

    from viewers.studio.context import StudioContext

__all__ = ["Panel", "PlayingPanel", "describe_error", "md_escape"]

log = logging.getLogger(__name__)


def describe_error(e: BaseException) -> str:
    """One line for the user: our own errors already say what to do; others get their type."""
    if isinstance(e, FGOStudioError):
        return str(e)
    return f"{type(e).__name__}: {e}"


class Panel:
    """Base class: subclasses set :attr:`title`, build widgets in :meth:`build`, stop in :meth:`pause`.

    Attributes:
        ctx: the studio context (env, workers, jobs, workspace, notify, ...).
        server: ``ctx.server``.
        tab: the panel's tab; widgets are added inside ``with self.tab:``.
        status: the panel's :class:`~viewers.widgets.StatusLine`, created by :meth:`add_status`.
    """

    title = "Panel"

    def __init__(self, ctx: "StudioContext", tabs: "viser.GuiTabGroupHandle") -> None:
        self.ctx = ctx
        self.server = ctx.server
        self.status: StatusLine | None = None
        self.tab = tabs.add_tab(self.title)
        with self.tab:
            self.build()

    def build(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def start(self) -> None:
        """Called once every panel is built (a panel may then look up the others)."""

    def pause(self) -> None:
        """Stop whatever the panel is playing (another panel takes over the simulator)."""

    def close(self) -> None:
        """Release what the panel holds (files, timers); the workers are stopped by the app."""
        self.pause()

    # --- helpers -------------------------------------------------------------------------------
    @property
    def last_error(self) -> str | None:
        """The last error message shown by the panel, or ``None``."""
        return None if self.status is None else self.status.last_error

    @last_error.setter
    def last_error(self, value: str | None) -> None:
        if self.status is not None:
            self.status.last_error = value

    def add_status(self, initial: str = "") -> StatusLine:
        """Add the panel's status line where the caller's ``with`` block is."""
        self.status = StatusLine(self.server.gui, initial)
        return self.status

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` on the sim worker; an exception is shown in the panel, never raised here."""
        return self.ctx.sim.submit(self._guarded(fn), *args, label=f"{self.title}: {getattr(fn, '__name__', 'job')}")

    def compute(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` on the compute worker (inference, traces, file I/O); errors are shown."""
        return self.ctx.compute.submit(self._guarded(fn), *args, label=f"{self.title}: {getattr(fn, '__name__', 'job')}")

    def _guarded(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def job(*args: Any) -> Any:
            try:
                return fn(*args)
            except Exception as e:
                self.show_error(e)
                raise

        job.__name__ = getattr(fn, "__name__", "job")
        return job

    def show_error(self, e: BaseException | str) -> None:
        """Show an error in the panel's status line and as a notification to every browser."""
        msg = e if isinstance(e, str) else describe_error(e)
        log.warning("%s: %s", self.title, msg)
        if self.status is not None:
            self.status.error(msg)
        self.ctx.notify(f"{self.title}: error", msg, color="red")

    def set_status(self, markdown: str) -> None:
        """Show ``markdown`` in the panel's status line."""
        if self.status is not None:
            self.status.set(markdown)


class PlayingPanel(Panel):
    """A panel that plays something at the control rate through a sim-worker ticker named :attr:`ticker`.

    Subclasses set :attr:`ticker`, create ``self.play_button`` in :meth:`build` (its clicks go to
    :meth:`toggle_play`) and define ``play()`` and ``_tick() -> bool`` (False stops playing).
    """

    ticker = "panel"

    STALE_CLICK_S = 1.0
    """A Play/Pause click this soon [s] after the playback ended by itself is taken as the Pause the
    user sent while the button still read "Pause", and ignored (it would otherwise start over)."""

    _ended_at: float | None = None

    @property
    def playing(self) -> bool:
        return self.ctx.sim.is_ticking(self.ticker)

    def _start_playing(self) -> None:
        self._ended_at = None
        self._set_play_label("Pause")
        self.ctx.sim.set_ticker(self.ticker, self._ticked)

    def _ticked(self) -> bool:
        """One tick (sim worker); notes when the playback ends by itself (``_tick`` returned False)."""
        if self._tick():
            return True
        self._ended_at = time.monotonic()
        return False

    def play(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def toggle_play(self) -> None:
        """A click on the Play/Pause button: pause while playing, else :meth:`play`.

        The button's label reaches the browser a moment after the playback ends; a click that
        arrives within :attr:`STALE_CLICK_S` of that end was sent as "Pause" and does nothing.
        """
        if self.playing:
            self.stop()
        elif self._ended_at is not None and time.monotonic() - self._ended_at < self.STALE_CLICK_S:
            log.info("%s: a Pause click arrived after the playback had ended; ignored", self.title)
        else:
            self.play()

    def stop(self) -> None:
        self.ctx.sim.set_ticker(self.ticker, None)
        self._set_play_label("Play")

    def pause(self) -> None:
        self.stop()

    def _set_play_label(self, label: str) -> None:
        if self.play_button.label != label:
            self.play_button.label = label
