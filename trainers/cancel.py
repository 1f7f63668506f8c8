"""Cooperative cancellation: SIGTERM (or SIGINT) sets a flag that long loops check between steps."""

from __future__ import annotations

import signal
import threading


class JobCancelled(Exception):
    """Raised inside a non-cooperative job when SIGTERM arrives (see :meth:`CancelToken.install`)."""


class CancelToken:
    """A flag set by :meth:`cancel` or by a signal handler.

    A training loop checks :attr:`cancelled` after each optimiser step, so the current step
    finishes, a checkpoint is written, and the process exits 0 with status ``cancelled``.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.raise_on_signal = False

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def cancel(self) -> None:
        self._event.set()

    def install(self, signals=(signal.SIGTERM,), raise_on_signal: bool = False) -> "CancelToken":
        """Route ``signals`` to this token (main thread only).

        With ``raise_on_signal`` the handler also raises :class:`JobCancelled`, for work that
        never checks the flag (a dataset render that only appends whole episodes atomically).
        """
        self.raise_on_signal = raise_on_signal

        def handler(signum, frame):  # noqa: ARG001
            first = not self._event.is_set()
            self._event.set()
            if self.raise_on_signal and first:
                raise JobCancelled(f"cancelled by signal {signal.Signals(signum).name}")

        for s in signals:
            signal.signal(s, handler)
        return self
