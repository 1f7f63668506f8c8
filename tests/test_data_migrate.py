"""Schema 1 → 2: schema-1 datasets open read-only with 'state' shown as 'sim_state';
'dataset migrate' upgrades in place and survives SIGKILL at every step (old or new, never half)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr

from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError
from _data_helpers import ATTRS, synthetic_episode

LENGTHS = (5, 7, 3)


def make_schema1(path, lengths=LENGTHS):
    """A dataset as FGO Studio schema 1 wrote it (MuJoCo state under data/state), built with zarr directly."""
    root = zarr.open_group(zarr.DirectoryStore(str(path)), mode="w")
    data = root.create_group("data")
    eps = [synthetic_episode(i, T) for i, T in enumerate(lengths)]
    cat = {k: np.concatenate([e[k] for e in eps]) for k in eps[0]}
    cat["state"] = cat.pop(SIM_STATE_KEY)
    keys = {}
    for k, v in cat.items():
        data.array(k, v, chunks=(4, *v.shape[1:]))
        keys[k] = {"dtype": v.dtype.str, "shape": list(v.shape[1:])}
    root.create_group("meta").array("episode_ends", np.cumsum(lengths).astype(np.int64), chunks=(1024,))
    root.attrs.put({**ATTRS, "schema_version": 1, "n_episodes": len(lengths), "keys": keys, "partial": {}})
    return eps


def _check_values(path, eps):
    r = ReplayStore.open(path)
    assert r.n_episodes == len(eps) and sorted(r.keys()) == sorted(eps[0])
    for i, e in enumerate(eps):
        got = r.get_episode(i)
        for k, v in e.items():
            np.testing.assert_array_equal(got[k], v)
    return r.attrs["schema_version"]


def test_schema1_opens_read_only_with_sim_state(tmp_path):
    p = tmp_path / "old.zarr"
    eps = make_schema1(p)
    r = ReplayStore.open(p)
    assert r.attrs["schema_version"] == 1 and SIM_STATE_KEY in r.keys() and "state" not in r.keys()
    np.testing.assert_array_equal(r.read(SIM_STATE_KEY, 5, 12), eps[1][SIM_STATE_KEY])
    with pytest.raises(DatasetError, match=r"schema version 1 and opens read-only; upgrade it with 'fgo-studio dataset migrate"):
        ReplayStore.open(p, mode="a")


def test_migrate_in_place_then_appendable(tmp_path):
    from fgo_studio.data.migrate import migrate_dataset

    p = tmp_path / "old.zarr"
    eps = make_schema1(p)
    r = migrate_dataset(p)
    assert r == {"path": str(p), "from": 1, "to": 2, "changed": True}
    assert _check_values(p, eps) == 2
    assert sorted(n for n in os.listdir(p / "data") if not n.startswith(".")) == sorted(["action", "agent_pos", "point_cloud_front", SIM_STATE_KEY])
    assert not (p / ".migrate.json").exists() and not (p / ".migrate.tmp").exists()
    # DP3-style readers no longer see a 'state' key holding the simulator state
    assert "state" not in zarr.open(str(p), "r")["data"]
    with ReplayStore.open(p, mode="a") as w:
        w.append_episode(synthetic_episode(3, 4))
    assert migrate_dataset(p)["changed"] is False


def test_store_refuses_the_legacy_key(tmp_path):
    with ReplayStore.create(tmp_path / "d.zarr", ATTRS) as w:
        ep = synthetic_episode(0, 3)
        ep["state"] = ep.pop(SIM_STATE_KEY)
        with pytest.raises(DatasetError, match="put the MuJoCo state under 'sim_state'"):
            w.append_episode(ep)


_CHILD = r"""
import sys, time
from fgo_studio.data.migrate import migrate_dataset
def step(name):
    print(name, flush=True)
    if name == sys.argv[2]:
        time.sleep(60)  # killed here
migrate_dataset(sys.argv[1], on_step=step)
"""

STEPS = ["locked", "marked", "linked", "committed", "cleaned"]


@pytest.mark.parametrize("kill_after", STEPS)
def test_migrate_survives_sigkill(tmp_path, kill_after):
    """A real process killed with SIGKILL right after each step: the dataset opens with the same
    values as schema 1 or 2 (1 before the commit, 2 after), and a second migrate finishes it."""
    from fgo_studio.data.migrate import migrate_dataset

    p = tmp_path / "old.zarr"
    eps = make_schema1(p)
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(p), kill_after], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(__file__))
    try:
        seen = []
        while not seen or seen[-1] != kill_after:
            line = proc.stdout.readline()
            assert line, f"child ended early after {seen}"
            seen.append(line.strip())
        assert seen == STEPS[: STEPS.index(kill_after) + 1]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    version = _check_values(p, eps)
    assert version == (2 if STEPS.index(kill_after) >= STEPS.index("committed") else 1)
    migrate_dataset(p)
    assert _check_values(p, eps) == 2
    assert sorted(n for n in os.listdir(p / "data") if not n.startswith(".")) == sorted(["action", "agent_pos", "point_cloud_front", SIM_STATE_KEY])
    assert not (p / ".migrate.json").exists()
    assert json.load(open(p / ".zattrs"))["migrated_from"] == 1


def test_migrate_cli(tmp_path, capsys):
    from fgo_studio.cli import main

    p = tmp_path / "old.zarr"
    eps = make_schema1(p)
    assert main(["dataset", "migrate", str(p)]) == 0
    assert "migrated schema 1 -> 2" in capsys.readouterr().out
    assert _check_values(p, eps) == 2
    assert main(["dataset", "migrate", str(p)]) == 0
    assert "already schema 2" in capsys.readouterr().out
    assert main(["dataset", "migrate", str(tmp_path / "nope.zarr")]) == 2
    assert "no dataset at" in capsys.readouterr().err


_CHILD_GO = r"""
import sys
import zarr  # imported before "ready", so the 0-300 ms kill window covers the migration itself (~40 ms warm)
import fgo_studio.data.store
from fgo_studio.data.migrate import migrate_dataset
print("ready", flush=True)
sys.stdin.readline()
migrate_dataset(sys.argv[1])
print("done", flush=True)
"""


def test_migrate_survives_sigkill_at_random_times(tmp_path):
    """Kills land mid-step too (the link step walks hundreds of chunk files): old or new, never half."""
    from fgo_studio.data.migrate import migrate_dataset

    rng = np.random.default_rng(0)
    outcomes = set()
    for trial in range(5):
        p = tmp_path / f"old{trial}.zarr"
        eps = make_schema1(p, lengths=(400, 300, 500))  # sim_state in chunks of 4 steps: 300 files
        proc = subprocess.Popen([sys.executable, "-c", _CHILD_GO, str(p)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                text=True, cwd=os.path.dirname(__file__))
        try:
            assert proc.stdout.readline().strip() == "ready"
            proc.stdin.write("go\n")
            proc.stdin.flush()
            time.sleep(float(rng.uniform(0.0, 0.3)))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        outcomes.add(_check_values(p, eps))
        migrate_dataset(p)
        assert _check_values(p, eps) == 2 and not (p / ".migrate.json").exists()
    assert outcomes <= {1, 2}
    print("schema versions found after the kills:", sorted(outcomes))
