"""``fgo-studio studio --workspace DIR`` as a real process: a clean terminal, the log file, jobs.

The terminal shows the workspace, the URL and job progress only; robosuite's start-up warnings
go to ``DIR/studio.log``; a job submitted from outside (as the CLI does) is reported; Ctrl-C
ends the studio with exit code 0.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
import urllib.request

from trainers.jobs.manager import JobManager


def read_lines(proc: subprocess.Popen) -> "queue.Queue[str]":
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            q.put(line.rstrip("\n"))

    threading.Thread(target=pump, daemon=True).start()
    return q


def wait_line(q: "queue.Queue[str]", seen: list[str], needle: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = q.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        if needle in line:
            return line
    raise AssertionError(f"no line with {needle!r} after {timeout} s; got {seen}")


def interrupt(proc: subprocess.Popen, q: "queue.Queue[str]", seen: list[str], ws) -> int:
    """Ctrl-C (SIGINT) to the studio; its exit code within 60 s, with its last lines added to ``seen``."""
    proc.send_signal(signal.SIGINT)
    try:
        rc = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        tail = (ws / "studio.log").read_text()[-4000:] if (ws / "studio.log").exists() else "(no studio.log)"
        raise AssertionError(f"the studio did not exit 60 s after Ctrl-C; terminal {seen}; studio.log ends:\n{tail}") from None
    time.sleep(0.2)
    while not q.empty():
        seen.append(q.get())
    return rc


def test_studio_command_terminal_log_and_jobs(tmp_path):
    ws = tmp_path / "ws"
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    # Started with SIGINT ignored, as a script's `cmd &` starts it: Ctrl-C must still stop it.
    proc = subprocess.Popen([sys.executable, "-m", "fgo_studio.cli", "studio", "--port", "0", "--workspace", str(ws)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    seen: list[str] = []
    try:
        q = read_lines(proc)
        url = wait_line(q, seen, "is running at", 180).split("running at ")[1].split(" ")[0].rstrip(".")
        assert urllib.request.urlopen(url, timeout=30).status == 200
        # a job submitted from outside the studio (the CLI's way) shows up in the terminal
        jm = JobManager(ws / "runs")
        jm.submit("command", {"argv": [sys.executable, "-c", "pass"]}, name="from-cli")
        wait_line(q, seen, "job from-cli (command) finished", 60)
        assert interrupt(proc, q, seen, ws) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    # only the studio's own lines reach the terminal: no robosuite chatter, no viser banner, no traceback
    assert all(line.startswith("fgo-studio studio:") or not line.strip() for line in seen), seen
    assert any(f"workspace {ws}" in line for line in seen)
    assert not any("robosuite" in line or "Traceback" in line or "╭" in line for line in seen)
    assert (ws / "data").is_dir() and (ws / "runs" / "from-cli" / "job.json").exists()
    log = (ws / "studio.log").read_text()
    assert "No private macro file found" in log and "DEBUG viewers.studio.command.robosuite" in log


def test_ctrl_c_while_the_scene_is_being_built_stops_the_studio(tmp_path):
    """SIGINT right after start-up (before the scene is built) stops the studio with 0, also when
    it was started with SIGINT ignored; the signal used to be lost in that window."""
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "fgo_studio.cli", "studio", "--port", "0", "--workspace", str(tmp_path / "ws")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    seen: list[str] = []
    try:
        q = read_lines(proc)
        wait_line(q, seen, "building the 'lift' scene", 120)
        rc = interrupt(proc, q, seen, tmp_path / "ws")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0, seen
    assert any("stopped while starting" in line or "stopping" in line for line in seen), seen
    assert not any("Traceback" in line for line in seen), seen


def test_exit_watchdog_ends_a_hung_shutdown_with_its_stacks_in_the_log(tmp_path):
    """A shutdown that hangs (here: a non-daemon thread that never ends) still exits, with 0, and
    the log says where every thread was."""
    log = tmp_path / "studio.log"
    code = ("import threading, time\nfrom pathlib import Path\nfrom viewers.studio.command import exit_watchdog\n"
            "def stuck_in_close():\n    time.sleep(120)\n"
            "threading.Thread(target=stuck_in_close, name='stuck').start()\n"
            f"exit_watchdog('fgo-studio studio', Path({str(log)!r}), 1.0)\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and time.monotonic() - t0 < 30, (r.returncode, r.stderr)
    assert "shutdown took over 1 s; exiting" in r.stdout
    text = log.read_text()
    assert "thread stacks" in text and "stuck_in_close" in text
