"""DP3's zarr layout as DP3's own code writes and reads it, re-typed from its documented code
(not collected: no test_ prefix). Nothing here imports fgo_studio, so the tests compare our
store against an independent reading of the format.

- ``dp3_add_episode``: ``ReplayBuffer.add_episode`` (diffusion_policy / 3D-Diffusion-Policy):
  every array grows to ``curr_len + T`` (new keys are created at that length), the episode goes
  at the end, then ``meta/episode_ends`` grows by one.
- ``write_dp3_zarr``: the demo generators' layout (``gen_demonstration_*.py``): ``data/img``,
  ``data/point_cloud``, ``data/depth``, ``data/state``, ``data/action``, ``meta/episode_ends``,
  Blosc zstd (clevel 3, shuffle 1), chunks of 100 steps, no root attributes.
- ``create_indices`` / ``sample_sequence``: ``SequenceSampler``'s padded windows.
"""

from __future__ import annotations

import numpy as np
import zarr


def dp3_compressor():
    return zarr.Blosc(cname="zstd", clevel=3, shuffle=1)


def dp3_add_episode(root, episode: dict[str, np.ndarray]) -> None:
    data, meta = root["data"], root["meta"]
    ends = meta["episode_ends"]
    curr_len = int(ends[-1]) if ends.shape[0] else 0
    T = None
    for key, value in episode.items():
        value = np.asarray(value)
        T = value.shape[0] if T is None else T
        assert value.shape[0] == T
        new_shape = (curr_len + T, *value.shape[1:])
        if key not in data:
            arr = data.zeros(name=key, shape=new_shape, chunks=(100, *value.shape[1:]), dtype=value.dtype,
                             compressor=dp3_compressor())
        else:
            arr = data[key]
            arr.resize(new_shape)
        arr[-T:] = value
    ends.resize(ends.shape[0] + 1)
    ends[-1] = curr_len + T


def write_dp3_zarr(path, episodes: list[dict[str, np.ndarray]]) -> None:
    """A zarr as DP3's demo generators save it (MetaWorld / Adroit / DexArt style)."""
    root = zarr.group(str(path))
    data = root.create_group("data")
    meta = root.create_group("meta")
    cpr = dp3_compressor()
    cat = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    dtypes = {"img": "uint8", "state": "float32", "point_cloud": "float32", "depth": "float32", "action": "float32"}
    for k, v in cat.items():
        data.create_dataset(k, data=v, chunks=(100, *v.shape[1:]), dtype=dtypes.get(k, v.dtype), overwrite=True, compressor=cpr)
    ends = np.cumsum([len(e["action"]) for e in episodes]).astype(np.int64)
    meta.create_dataset("episode_ends", data=ends, dtype="int64", overwrite=True, compressor=cpr)


def create_indices(episode_ends, sequence_length, pad_before=0, pad_after=0):
    pad_before = min(max(pad_before, 0), sequence_length - 1)
    pad_after = min(max(pad_after, 0), sequence_length - 1)
    indices = []
    for i in range(len(episode_ends)):
        start_idx = 0 if i == 0 else int(episode_ends[i - 1])
        end_idx = int(episode_ends[i])
        episode_length = end_idx - start_idx
        for idx in range(-pad_before, episode_length - sequence_length + pad_after + 1):
            buffer_start_idx = max(idx, 0) + start_idx
            buffer_end_idx = min(idx + sequence_length, episode_length) + start_idx
            start_offset = buffer_start_idx - (idx + start_idx)
            end_offset = (idx + sequence_length + start_idx) - buffer_end_idx
            indices.append([buffer_start_idx, buffer_end_idx, start_offset, sequence_length - end_offset])
    return np.array(indices)


def sample_sequence(arr, sequence_length, buffer_start_idx, buffer_end_idx, sample_start_idx, sample_end_idx):
    sample = arr[buffer_start_idx:buffer_end_idx]
    if sample_start_idx > 0 or sample_end_idx < sequence_length:
        data = np.zeros((sequence_length, *arr.shape[1:]), dtype=arr.dtype)
        if sample_start_idx > 0:
            data[:sample_start_idx] = sample[0]
        if sample_end_idx < sequence_length:
            data[sample_end_idx:] = sample[-1]
        data[sample_start_idx:sample_end_idx] = sample
        return data
    return sample


def dp3_episode(i: int, T: int, points: int = 16, rgb: bool = True, state_dim: int = 9, action_dim: int = 4):
    """A MetaWorld-like episode: ``point_cloud (T, P, 6)`` xyz+rgb, ``state (T, 9)``, ``action (T, 4)``."""
    t = np.arange(T, dtype=np.float32)
    xyz = (np.linspace(-0.2, 0.2, points * 3, dtype=np.float32).reshape(points, 3)[None] + 0.01 * t[:, None, None] + i)
    pc = np.concatenate([xyz, np.full((T, points, 3), 0.5 + 0.01 * i, np.float32)], axis=2) if rgb else xyz
    state = np.stack([np.sin(0.1 * t + k + i) for k in range(state_dim)], axis=1).astype(np.float32)
    action = np.stack([np.cos(0.2 * t + k + i) for k in range(action_dim)], axis=1).astype(np.float32)
    return {"point_cloud": pc.astype(np.float32), "state": state, "action": action}
