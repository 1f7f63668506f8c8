"""`fgo-studio grid --backend ray`: a real local Ray instance (127.0.0.1, 2 CPUs) runs a 2-cell
smoke grid, one Ray task per cell; a second run finds both cells done and starts nothing."""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # starts Ray and trains two policies


def test_ray_backend_runs_two_cells(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "grid"
    cmd = [sys.executable, "-m", "fgo_studio.cli", "grid", "--protocol", "smoke", "--tasks", "lift", "--methods", "dp3", "fgo",
           "--seeds", "0", "--parallel", "2", "--device", "cpu", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "RAY_USAGE_STATS_ENABLED": "0"}
    res = subprocess.run([*cmd, "--backend", "ray"], env=env, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "2 cells, 0 already done" in res.stdout and "2/2 done" in res.stdout
    for m in ("dp3", "fgo"):
        c = json.loads((out / "cells" / "lift" / m / "seed_0" / "results.json").read_text())
        assert c["method"] == m and c["protocol"] == "smoke" and [e["step"] for e in c["evals"]] == [20, 40]
        assert [e["seed"] for e in c["episodes"]] == [0, 1]
    assert not (out / "jobs").exists()  # Ray ran the cells, not the local job manager
    assert len(list((out / "data").glob("*.zarr"))) == 1  # the two Ray tasks shared one dataset (flock)

    again = subprocess.run([*cmd, "--backend", "local"], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "2 cells, 2 already done" in again.stdout, again.stderr
    assert not any((out / "jobs").glob("*/job.json"))  # nothing to run
