"""`record --input vr --host 0.0.0.0` prints addresses a headset can use (this machine's, with the
token), not ws://0.0.0.0 alone; the real command, stopped with SIGINT. Only loopback is bound to
a client; nothing is sent anywhere."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def test_record_on_all_interfaces_prints_reachable_addresses(tmp_path):
    from recorders.net import reachable_hosts

    exe = Path(sys.executable).with_name("fgo-studio")
    proc = subprocess.Popen([str(exe), "record", "--input", "vr", "--host", "0.0.0.0", "--port", "0", "--out",
                             str(tmp_path / "t.zarr")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip())
            if "from another machine open:" in line:
                break
        token = next(ln.split("token: ")[1] for ln in lines if "[record] token: " in ln)
        pages = next(ln for ln in lines if "from another machine open:" in ln).split("open: ")[1].split(", ")
        assert pages and all("0.0.0.0" not in p and p.endswith(f"/?token={token}") for p in pages), lines
        assert [p.split("//")[1].split(":")[0] for p in pages] == reachable_hosts("0.0.0.0")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
