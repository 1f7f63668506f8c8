"""``Worker``: the one thread that owns the simulator while the studio runs.

viser calls GUI callbacks on its own threads, and MuJoCo data is not thread-safe, so every panel
hands its work (reset, step, set a replayed state, push the scene) to this worker instead of
doing it in the callback. Jobs run one at a time in submission order; *tickers* are periodic
jobs (a rollout playing, a replay playing) run at the control rate between jobs.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from concurrent.futures import Future
from typing import Any, Callable

log = logging.getLogger(__name__)

Ticker = Callable[[], bool]
"""A periodic job; return ``False`` to stop ticking."""


class Worker:
    """A job queue plus fixed-rate tickers on one daemon thread.

    Args:
        rate_hz: tick rate of the tickers [Hz] (the task's control rate, 20 Hz).
        on_error: called on the worker thread with ``(label, exception)`` when a job or ticker
            raises; the worker keeps running.
    """

    def __init__(self, rate_hz: float, on_error: Callable[[str, BaseException], None] | None = None, name: str = "studio-worker") -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz=}")
        self.period = 1.0 / rate_hz
        self.on_error = on_error
        self._jobs: queue.SimpleQueue[tuple[Callable[[], Any], Future, str] | None] = queue.SimpleQueue()
        self._tickers: dict[str, Ticker] = {}
        self._ticking = threading.Lock()  # held while a tick runs
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    # --- API (any thread) ------------------------------------------------------------------------
    def submit(self, fn: Callable[..., Any], *args: Any, label: str = "") -> Future:
        """Queue ``fn(*args)``; returns a ``Future`` of its result (or its exception)."""
        fut: Future = Future()
        if self._stopped.is_set():
            fut.set_exception(RuntimeError("the studio worker is closed"))
            return fut
        self._jobs.put((lambda: fn(*args), fut, label or getattr(fn, "__name__", "job")))
        return fut

    def set_ticker(self, key: str, fn: Ticker | None) -> None:
        """Start (``fn``) or stop (``None``) the ticker named ``key``.

        Stopping from another thread waits for a tick already running to end, so once this returns
        no tick of ``key`` runs any more (a paused rollout does not take one more step).
        """
        with self._lock:
            if fn is None:
                self._tickers.pop(key, None)
            else:
                self._tickers[key] = fn
        self._jobs.put(None)  # wake the loop so it re-plans its wait
        if fn is None and not self.on_thread():
            with self._ticking:
                pass

    def is_ticking(self, key: str) -> bool:
        with self._lock:
            return key in self._tickers

    def on_thread(self) -> bool:
        """Whether the caller runs on the worker thread."""
        return threading.current_thread() is self._thread

    def close(self, timeout: float = 5.0) -> None:
        """Stop the tickers and the thread (queued jobs not yet started are cancelled)."""
        self._stopped.set()
        with self._lock:
            self._tickers.clear()
        self._jobs.put(None)
        if not self.on_thread():
            self._thread.join(timeout)
        while True:
            try:
                item = self._jobs.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[1].cancel()

    # --- the thread ------------------------------------------------------------------------------
    def _report(self, label: str, e: BaseException) -> None:
        # the traceback at debug level: WORKSPACE/studio.log only; the terminal gets one line (on_error)
        log.debug("studio worker: %s failed", label, exc_info=e)
        if self.on_error is None:
            log.warning("studio worker: %s failed: %s: %s", label, type(e).__name__, e)
        else:
            try:
                self.on_error(label, e)
            except Exception:  # pragma: no cover - the error handler itself failed
                log.exception("studio worker: error handler failed")

    def _loop(self) -> None:
        next_tick = time.monotonic()
        while not self._stopped.is_set():
            with self._lock:
                ticking = bool(self._tickers)
            timeout = max(0.0, next_tick - time.monotonic()) if ticking else None
            try:
                item = self._jobs.get(timeout=timeout)
            except queue.Empty:
                item = None
            if self._stopped.is_set():
                break
            if item is not None:
                fn, fut, label = item
                if fut.set_running_or_notify_cancel():
                    try:
                        fut.set_result(fn())
                    except BaseException as e:  # noqa: BLE001 - reported, never kills the worker
                        fut.set_exception(e)
                        self._report(label, e)
            now = time.monotonic()
            if not ticking:
                next_tick = now + self.period
                continue
            if now < next_tick:
                continue
            with self._lock:
                tickers = list(self._tickers.items())
            for key, tick in tickers:
                with self._ticking:
                    with self._lock:
                        if self._tickers.get(key) is not tick:
                            continue  # stopped since the snapshot
                    try:
                        keep = tick()
                    except Exception as e:  # noqa: BLE001
                        keep = False
                        self._report(f"ticker {key!r}", e)
                if not keep:
                    with self._lock:
                        if self._tickers.get(key) is tick:
                            del self._tickers[key]
            next_tick += self.period
            if next_tick < now:  # fell behind (slow CPU): do not try to catch up in a burst
                next_tick = now + self.period
