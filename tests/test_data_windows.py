"""Padded windows (DP3 / diffusion_policy SequenceSampler), split by episode, normaliser stats."""

from __future__ import annotations

import numpy as np
import pytest

from fgo_studio.data.store import ReplayStore
from fgo_studio.data.windows import WindowDataset, compute_stats, split_episodes
from fgo_studio.errors import ConfigError, DatasetError
from _data_helpers import ATTRS, synthetic_episode


@pytest.fixture()
def store(tmp_path):
    with ReplayStore.create(tmp_path / "d.zarr", ATTRS) as s:
        for i, T in enumerate((5, 7, 3)):
            s.append_episode(synthetic_episode(i, T))
    return ReplayStore.open(tmp_path / "d.zarr")


def _steps(w):
    """(episode, step) pairs encoded in synthetic actions."""
    return [(int(a[0]), int(a[1])) for a in w["action"]]


def test_window_padding_at_episode_edges(store):
    ds = WindowDataset(store, ["agent_pos", "point_cloud_front"], horizon=4, n_obs_steps=2, n_action_steps=3)
    assert (ds.pad_before, ds.pad_after) == (1, 2)
    # Per episode: L - horizon + pad_before + pad_after + 1 windows.
    assert len(ds) == (5 - 4 + 4) + (7 - 4 + 4) + (3 - 4 + 4)
    first = ds[0]
    assert _steps(first) == [(0, 0), (0, 0), (0, 1), (0, 2)]  # first value repeated before the start
    assert first["obs"]["agent_pos"].tolist() == [[0, 0], [0, 0]]
    assert first["obs"]["point_cloud_front"].shape == (2, 8, 3) and first["obs"]["point_cloud_front"].dtype == np.float32
    assert _steps(ds[4]) == [(0, 3), (0, 4), (0, 4), (0, 4)]  # last value repeated after the end
    assert ds[4]["obs"]["agent_pos"].tolist() == [[0, 3], [0, 4]]
    assert _steps(ds[5]) == [(1, 0), (1, 0), (1, 1), (1, 2)]  # never crosses into another episode
    short = [_steps(ds[i]) for i in range(12, 15)]
    assert short == [[(2, 0), (2, 0), (2, 1), (2, 2)], [(2, 0), (2, 1), (2, 2), (2, 2)], [(2, 1), (2, 2), (2, 2), (2, 2)]]
    np.testing.assert_allclose(ds[1]["obs"]["point_cloud_front"][1], synthetic_episode(0, 5)["point_cloud_front"][1])


def test_window_episode_selection_and_errors(store):
    ds = WindowDataset(store, ["agent_pos"], horizon=4, n_obs_steps=2, n_action_steps=3, episodes=[2])
    assert len(ds) == 3 and {s[0] for i in range(3) for s in _steps(ds[i])} == {2}
    with pytest.raises(DatasetError, match="available"):
        WindowDataset(store, ["nope"], horizon=4)
    with pytest.raises(DatasetError, match="out of range"):
        WindowDataset(store, ["agent_pos"], horizon=4, episodes=[7])
    with pytest.raises(ConfigError):
        WindowDataset(store, ["agent_pos"], horizon=2, n_obs_steps=3)


def test_split_episodes():
    train, val = split_episodes(20, val_ratio=0.1, seed=0)
    assert len(val) == 2 and len(train) == 18 and sorted(train + val) == list(range(20))
    assert split_episodes(20, 0.1, seed=0) == (train, val)
    assert split_episodes(20, 0.1, seed=1) != (train, val)
    assert split_episodes(2, 0.1) [1] != [] and len(split_episodes(2, 0.9)[0]) == 1
    assert split_episodes(5, 0.0) == ([0, 1, 2, 3, 4], [])
    with pytest.raises(ConfigError):
        split_episodes(5, 1.0)


def test_compute_stats(store):
    stats = compute_stats(store, ["action", "point_cloud_front"], episodes=[0, 2])
    np.testing.assert_allclose(stats["action"]["min"], [0, 0, 0])
    np.testing.assert_allclose(stats["action"]["max"], [2, 4, 2])
    assert stats["point_cloud_front"]["min"].shape == (3,)
    np.testing.assert_allclose(stats["point_cloud_front"]["min"], [0, 0, 0])
    np.testing.assert_allclose(stats["point_cloud_front"]["max"], [2 + 2 + 0.1] * 3, rtol=1e-6)
    full = compute_stats(store, ["action"])
    np.testing.assert_allclose(full["action"]["max"], [2, 6, 3])
    with pytest.raises(DatasetError):
        compute_stats(store, ["action"], episodes=[])
