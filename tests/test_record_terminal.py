"""The terminal keyboard through a real pseudo-terminal: ``fgo-studio record --input keyboard``
reads single key presses (cbreak mode, no echo), they move the target, P saves, Esc stops, and
the terminal's settings are restored at exit."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import termios
import time

import numpy as np

from fgo_studio.data.store import ReplayStore

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Terminal:
    def __init__(self, cmd: list[str]) -> None:
        self.master, self.slave = pty.openpty()
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "TERM": "xterm"}
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=self.slave, stdout=self.slave, stderr=self.slave,
                                     start_new_session=True)
        self.text = ""

    def expect(self, needle: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while needle not in self.text:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"{needle!r} did not appear; output so far:\n{self.text[-2000:]}")
            ready, _, _ = select.select([self.master], [], [], min(left, 0.2))
            if ready:
                try:
                    self.text += os.read(self.master, 4096).decode(errors="replace")
                except OSError:
                    pass

    def type(self, keys: str | bytes, pause: float = 0.15) -> None:
        for ch in (keys.encode() if isinstance(keys, str) else keys):
            os.write(self.master, bytes([ch]))
            time.sleep(pause)  # one press per control step or two (20 Hz)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        os.close(self.master)
        os.close(self.slave)


def test_terminal_keys_move_the_target_save_and_stop(tmp_path):
    out = str(tmp_path / "kb.zarr")
    term = Terminal([sys.executable, "-m", "fgo_studio.cli", "record", "--task", "lift", "--input", "keyboard",
                     "--out", out, "--pos-step", "0.01"])
    try:
        term.expect("episode 0 started")
        assert "I      forward (+x)" in term.text and "Esc    stop recording" in term.text
        lflag = termios.tcgetattr(term.slave)[3]
        assert not lflag & termios.ICANON and not lflag & termios.ECHO  # single keys, no echo
        term.type("iiiiuu")  # 4 cm forward, 2 cm up
        term.type("y")  # the user's success mark
        term.type("p")  # save
        term.expect("saved episode 0")
        term.type(b"\x1b")  # Esc stops
        term.expect("[record] done: 1 saved this session")
        assert term.proc.wait(timeout=20) == 0
        lflag = termios.tcgetattr(term.slave)[3]
        assert lflag & termios.ICANON and lflag & termios.ECHO  # the terminal is given back as it was
    finally:
        term.close()
    with ReplayStore.open(out) as store:
        ep = store.get_episode(0)
        rec = store.attrs["teleop"]["episodes"][0]
    assert rec["source"] == "keyboard" and rec["user_mark"] and rec["success"]
    # From the eef position at the reset (agent_pos before the first step), not from the first
    # action: on a loaded machine the first keys can arrive before the first step is recorded.
    np.testing.assert_allclose(ep["action"][-1, :3] - ep["agent_pos"][0, :3], [0.04, 0.0, 0.02], atol=1e-5)
