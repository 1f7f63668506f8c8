"""Padded training windows, the train/validation split, and normaliser statistics.

Windows follow diffusion_policy's ``SequenceSampler`` (as DP3 uses it): a window of ``horizon``
steps may start up to ``pad_before = n_obs_steps - 1`` steps before an episode and end up to
``pad_after = n_action_steps - 1`` steps after it; the steps outside the episode repeat its
first / last value. Observations are the first ``n_obs_steps`` frames of the window, actions the
whole window.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fgo_studio.config import is_point_cloud_key
from fgo_studio.errors import ConfigError, DatasetError
from fgo_studio.data.store import ReplayStore


def create_indices(
    episode_ends: np.ndarray, episodes: Sequence[int], sequence_length: int, pad_before: int, pad_after: int
) -> np.ndarray:
    """Window table ``(n_windows, 4)`` of ``[buffer_start, buffer_end, sample_start, sample_end]``.

    Same result as diffusion_policy's ``create_indices`` for the selected episodes: a window
    copies buffer steps ``[buffer_start, buffer_end)`` into sample slots
    ``[sample_start, sample_end)``; the slots before / after are edge padding.
    """
    pad_before = min(max(pad_before, 0), sequence_length - 1)
    pad_after = min(max(pad_after, 0), sequence_length - 1)
    rows = []
    for i in sorted(int(e) for e in episodes):
        start = int(episode_ends[i - 1]) if i > 0 else 0
        length = int(episode_ends[i]) - start
        for idx in range(-pad_before, length - sequence_length + pad_after + 1):
            b0 = max(idx, 0) + start
            b1 = min(idx + sequence_length, length) + start
            s0 = b0 - (idx + start)
            s1 = sequence_length - ((idx + sequence_length + start) - b1)
            rows.append((b0, b1, s0, s1))
    return np.asarray(rows, dtype=np.int64).reshape(-1, 4)


def _pad(x: np.ndarray, s0: int, s1: int, n: int) -> np.ndarray:
    """Place ``x`` at slots ``[s0, s1)`` of ``n`` and repeat its edge values outside."""
    if s0 == 0 and s1 == n:
        return x
    out = np.empty((n, *x.shape[1:]), dtype=x.dtype)
    out[s0:s1] = x
    out[:s0] = x[0]
    out[s1:] = x[-1]
    return out


def dataset_splits(store: ReplayStore, val_ratio: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Train / validation episodes: the dataset's own ``splits`` attribute when it has ``train``
    (and ``valid``/``val``; robomimic's filter keys), else :func:`split_episodes`."""
    splits = store.attrs.get("splits") or {}
    if "train" in splits:
        train = sorted(int(e) for e in splits["train"] if 0 <= int(e) < store.n_episodes)
        val = sorted(int(e) for e in splits.get("valid", splits.get("val", [])) if 0 <= int(e) < store.n_episodes)
        if train:
            return train, val
    return split_episodes(store.n_episodes, val_ratio, seed)


class WindowDataset:
    """Padded windows over a :class:`ReplayStore` (a ``torch.utils.data.Dataset``-compatible map).

    Args:
        store: the dataset.
        obs_keys: observation keys returned under ``"obs"``.
        horizon: N, window length in steps.
        n_obs_steps: To, observation frames per window.
        n_action_steps: Ta; sets ``pad_after = Ta - 1``.
        episodes: episode indices to draw windows from (default: all).
        action_key: the key returned as ``"action"``.

    ``ds[i]`` is ``{"obs": {k: (To, *shape) float32}, "action": (N, Da) float32}``. The selected
    episodes' arrays are loaded into memory once (as DP3 does).
    """

    def __init__(
        self,
        store: ReplayStore,
        obs_keys: Sequence[str],
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        episodes: Sequence[int] | None = None,
        action_key: str = "action",
    ) -> None:
        if horizon < 1 or not 1 <= n_obs_steps <= horizon or n_action_steps < 1:
            raise ConfigError(f"need 1 <= n_obs_steps <= horizon and n_action_steps >= 1, got {horizon=} {n_obs_steps=} {n_action_steps=}")
        available = store.keys()
        for k in [*obs_keys, action_key]:
            if k not in available:
                raise DatasetError(f"key {k!r} not in dataset {store.path!r}; available: {available}")
        episodes = list(range(store.n_episodes)) if episodes is None else sorted(int(e) for e in episodes)
        bad = [e for e in episodes if not 0 <= e < store.n_episodes]
        if bad:
            raise DatasetError(f"episode indices {bad} out of range; the dataset has {store.n_episodes} episodes")
        self.obs_keys = list(obs_keys)
        self.action_key = action_key
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.pad_before, self.pad_after = n_obs_steps - 1, n_action_steps - 1
        # Load the selected episodes contiguously and re-base their ends.
        lengths = store.episode_lengths[episodes] if episodes else np.zeros(0, np.int64)
        local_ends = np.cumsum(lengths).astype(np.int64)
        self._buffers: dict[str, np.ndarray] = {}
        for k in [*self.obs_keys, action_key]:
            parts = [store.read(k, store.episode_slice(e).start, store.episode_slice(e).stop) for e in episodes]
            shape, _ = store.key_info(k)
            self._buffers[k] = np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, *shape), np.float32)
        self.indices = create_indices(local_ends, range(len(episodes)), horizon, self.pad_before, self.pad_after)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict:
        b0, b1, s0, s1 = (int(x) for x in self.indices[i])
        obs = {}
        for k in self.obs_keys:
            w = _pad(self._buffers[k][b0:b1], s0, s1, self.horizon)
            obs[k] = np.ascontiguousarray(w[: self.n_obs_steps])
        action = np.ascontiguousarray(_pad(self._buffers[self.action_key][b0:b1], s0, s1, self.horizon))
        return {"obs": obs, "action": action}


def split_episodes(n_episodes: int, val_ratio: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Random train/validation split by episode (DP3's ``get_val_mask``).

    Keeps at least one training episode, and at least one validation episode when
    ``val_ratio > 0`` and there are two or more episodes. Returns sorted ``(train, val)`` lists.
    """
    if not 0.0 <= val_ratio < 1.0:
        raise ConfigError(f"val_ratio must be in [0, 1), got {val_ratio=}")
    if n_episodes < 0:
        raise ConfigError(f"n_episodes must be >= 0, got {n_episodes=}")
    n_val = 0
    if val_ratio > 0 and n_episodes > 1:
        n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
    perm = np.random.default_rng(seed).permutation(n_episodes)
    val = sorted(int(e) for e in perm[:n_val])
    train = sorted(int(e) for e in perm[n_val:])
    return train, val


def compute_stats(
    store: ReplayStore, keys: Sequence[str], episodes: Sequence[int] | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """Normaliser statistics ``{key: {"min": (d,), "max": (d,)}}`` (float32).

    Per dimension of the last axis, over every step of ``episodes`` (default: all); for point
    clouds ``(P, 3)`` over all points of all steps, giving ``(3,)``.
    """
    episodes = list(range(store.n_episodes)) if episodes is None else sorted(int(e) for e in episodes)
    if not episodes:
        raise DatasetError("compute_stats needs at least one episode; the selection is empty")
    out: dict[str, dict[str, np.ndarray]] = {}
    for k in keys:
        lo = hi = None
        for e in episodes:
            sl = store.episode_slice(e)
            x = store.read(k, sl.start, sl.stop)
            x = x.reshape(-1, x.shape[-1]) if x.ndim > 1 else x.reshape(-1, 1)
            emin, emax = x.min(axis=0), x.max(axis=0)
            lo = emin if lo is None else np.minimum(lo, emin)
            hi = emax if hi is None else np.maximum(hi, emax)
        out[k] = {"min": lo.astype(np.float32), "max": hi.astype(np.float32)}
    return out


__all__ = ["WindowDataset", "split_episodes", "compute_stats", "create_indices", "is_point_cloud_key"]
