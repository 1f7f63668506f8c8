"""Per-dimension min/max normaliser to [−1, 1] for actions, low-dim keys and point clouds.

Statistics are over the last axis (for point clouds: per x/y/z over all points and frames, so
absolute geometry is kept, unlike the reference code's per-frame unit-sphere rescale). They live
in buffers, so they travel with the policy's ``state_dict`` and with EMA copies.

Using a key before its statistics are set raises instead of passing data through unnormalised
(lerobot once shipped that bug).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from torch import nn

from fgo_studio.errors import ConfigError

RANGE_EPS = 1e-4


def _buf(key: str) -> str:
    return key.replace(".", "__")


class Normalizer(nn.Module):
    """``normalize(key, x)`` / ``unnormalize(key, y)`` with ``y = x · scale + offset``.

    Args:
        dims: last-axis size of each key, e.g. ``{"action": 10, "agent_pos": 16, "point_cloud_front": 3}``.
    """

    def __init__(self, dims: Mapping[str, int]) -> None:
        super().__init__()
        self.keys = sorted(dims)
        for k in self.keys:
            self.register_buffer(f"{_buf(k)}_scale", torch.full((dims[k],), float("nan")))
            self.register_buffer(f"{_buf(k)}_offset", torch.full((dims[k],), float("nan")))
            self.register_buffer(f"{_buf(k)}_min", torch.full((dims[k],), float("nan")))
            self.register_buffer(f"{_buf(k)}_max", torch.full((dims[k],), float("nan")))

    def _get(self, key: str) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self.keys:
            raise ConfigError(f"normaliser has no key {key!r}; available: {self.keys}")
        scale = getattr(self, f"{_buf(key)}_scale")
        offset = getattr(self, f"{_buf(key)}_offset")
        if torch.isnan(scale).any():
            raise ConfigError(
                f"normaliser statistics for {key!r} are not set; call policy.set_normalizer_stats(stats) "
                "with min/max from the training data before training or sampling"
            )
        return scale, offset

    def set_stats(self, stats: Mapping[str, Mapping[str, "np.ndarray | torch.Tensor"]]) -> None:
        """Set ``{key: {"min": (d,), "max": (d,)}}`` for every key of this normaliser."""
        missing = [k for k in self.keys if k not in stats]
        if missing:
            raise ConfigError(f"normaliser statistics missing for keys {missing}; got keys {sorted(stats)}")
        for k in self.keys:
            lo = torch.as_tensor(np.asarray(stats[k]["min"], dtype=np.float64)).reshape(-1)
            hi = torch.as_tensor(np.asarray(stats[k]["max"], dtype=np.float64)).reshape(-1)
            want = getattr(self, f"{_buf(k)}_scale").shape[0]
            if lo.shape[0] != want or hi.shape[0] != want:
                raise ConfigError(f"statistics for {k!r} must have {want} values, got min {tuple(lo.shape)} max {tuple(hi.shape)}")
            if not (torch.isfinite(lo).all() and torch.isfinite(hi).all()) or (hi < lo).any():
                raise ConfigError(f"statistics for {k!r} must be finite with max >= min, got min={lo.tolist()} max={hi.tolist()}")
            rng = hi - lo
            rng = torch.where(rng < RANGE_EPS, torch.full_like(rng, 2.0), rng)
            scale = 2.0 / rng
            offset = -1.0 - lo * scale
            for name, v in (("scale", scale), ("offset", offset), ("min", lo), ("max", hi)):
                getattr(self, f"{_buf(k)}_{name}").copy_(v.float())

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """The min/max statistics as plain lists (for JSON and checkpoints)."""
        return {k: {"min": getattr(self, f"{_buf(k)}_min").tolist(), "max": getattr(self, f"{_buf(k)}_max").tolist()} for k in self.keys}

    @property
    def is_fitted(self) -> bool:
        return all(not torch.isnan(getattr(self, f"{_buf(k)}_scale")).any() for k in self.keys)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._get(key)
        return x * scale + offset

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        scale, offset = self._get(key)
        return (y - offset) / scale
