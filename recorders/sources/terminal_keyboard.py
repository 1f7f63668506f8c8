"""Keyboard teleoperation from the terminal: raw stdin, so it works over SSH with no X display.

The terminal is put in cbreak mode (no echo, no line buffering; Ctrl-C still interrupts) and a
thread reads single bytes. Esc stops the session; the key map is :mod:`recorders.sources.keyboard`'s.
The terminal's settings are restored on :meth:`TerminalKeyboardSource.close` and at exit.
"""

from __future__ import annotations

import atexit
import os
import select
import sys
import threading

from recorders.sources.keyboard import KeyboardConfig, KeyboardSource

ESC = 0x1B


class TerminalKeyboardSource(KeyboardSource):
    name = "keyboard"

    def __init__(self, config: KeyboardConfig = KeyboardConfig(), fd: int | None = None) -> None:
        super().__init__(config)
        self._fd = sys.stdin.fileno() if fd is None else fd
        self._saved = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is not None:
            return
        if os.isatty(self._fd):
            import termios
            import tty

            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)
            atexit.register(self._restore)
        self._thread = threading.Thread(target=self._read, name="terminal-keyboard", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._fd], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._fd, 64)
            except (OSError, ValueError):
                return
            if not data:  # end of input: nothing more will come
                return
            i = 0
            while i < len(data):
                b = data[i]
                if b == ESC:
                    if i + 1 < len(data) and data[i + 1] in b"[O":  # an escape sequence (arrow keys): skip it
                        i += 2
                        while i < len(data) and not (0x40 <= data[i] <= 0x7E):
                            i += 1
                    else:
                        self.emit("stop")
                elif 32 < b < 127:
                    self.press(chr(b))
                i += 1

    def _restore(self) -> None:
        if self._saved is not None:
            import termios

            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            except (OSError, termios.error):
                pass
            self._saved = None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
            self._thread = None
        self._restore()

    def status(self) -> dict:
        return {**super().status(), "keys": [*self.config.help_lines(), "Esc    stop recording"]}
