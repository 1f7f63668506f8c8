"""The store never deletes what it did not write: a foreign append (DP3's ReplayBuffer.add_episode)
is refused, not truncated, the folder stays byte-identical, and 'dataset adopt' commits it."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
import zarr

from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import DatasetError
from _data_helpers import ATTRS, synthetic_episode
from _dp3_helpers import dp3_add_episode


def _tree_digest(path) -> dict[str, str]:
    out = {}
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            full = os.path.join(dirpath, f)
            out[os.path.relpath(full, path)] = hashlib.sha256(open(full, "rb").read()).hexdigest()
    return out


def _make(path, lengths=(5, 7)):
    with ReplayStore.create(path, ATTRS) as s:
        for i, T in enumerate(lengths):
            s.append_episode(synthetic_episode(i, T))
    return path


def test_foreign_append_is_refused_byte_identical(tmp_path):
    p = _make(tmp_path / "d.zarr")
    foreign = synthetic_episode(2, 4)
    dp3_add_episode(zarr.open(str(p), "r+"), foreign)
    before = _tree_digest(p)
    assert ReplayStore.open(p).n_episodes == 2  # readers see only committed episodes
    with pytest.raises(DatasetError) as e:
        ReplayStore.open(p, mode="a")
    msg = str(e.value)
    assert "2 committed episodes (12 steps)" in msg and "1 more episode ends" in msg
    assert "action +4" in msg and "sim_state +4" in msg
    assert f"fgo-studio dataset adopt {p}" in msg and "copy the folder" in msg
    assert _tree_digest(p) == before
    assert zarr.open(str(p), "r")["meta"]["episode_ends"][:].tolist() == [5, 12, 16]


def test_adopt_commits_the_foreign_episode(tmp_path):
    p = _make(tmp_path / "d.zarr")
    dp3_add_episode(zarr.open(str(p), "r+"), {**synthetic_episode(2, 4), "extra_key": np.ones((4, 2), np.float32)})
    r = ReplayStore.adopt(p)
    assert r["adopted"] == 1 and r["n_episodes"] == 3 and r["ignored_arrays"] == ["extra_key"]
    s = ReplayStore.open(p)
    assert s.episode_ends.tolist() == [5, 12, 16] and "extra_key" not in s.keys()
    for k, v in synthetic_episode(2, 4).items():
        np.testing.assert_array_equal(s.get_episode(2)[k], v)
    with ReplayStore.open(p, mode="a") as w:  # appendable again; the foreign array is left alone
        w.append_episode(synthetic_episode(3, 2))
    assert "extra_key" in zarr.open(str(p), "r")["data"]
    assert ReplayStore.open(p).attrs["adopted"] == [{"first_episode": 2, "n_episodes": 1}]


def test_adopt_refuses_episodes_lacking_a_required_key(tmp_path):
    p = _make(tmp_path / "d.zarr")
    ep = synthetic_episode(2, 4)
    ep.pop("sim_state")
    dp3_add_episode(zarr.open(str(p), "r+"), ep)
    before = _tree_digest(p)
    with pytest.raises(DatasetError, match="'data/sim_state' has 12 rows but the episode ends need 16"):
        ReplayStore.adopt(p)
    assert {k: v for k, v in _tree_digest(p).items()} == before


def test_foreign_array_is_never_deleted(tmp_path):
    p = _make(tmp_path / "d.zarr")
    zarr.open(str(p), "r+")["data"].zeros("notes", shape=(12, 3), dtype=np.float32)
    with ReplayStore.open(p, mode="a") as w:
        w.append_episode(synthetic_episode(2, 3))
    assert zarr.open(str(p), "r")["data"]["notes"].shape == (12, 3)


def test_adopt_cli(tmp_path, capsys):
    from fgo_studio.cli import main

    p = _make(tmp_path / "d.zarr")
    dp3_add_episode(zarr.open(str(p), "r+"), synthetic_episode(2, 4))
    assert main(["dataset", "adopt", str(p)]) == 0
    assert "adopted 1 episodes; the dataset now holds 3" in capsys.readouterr().out
