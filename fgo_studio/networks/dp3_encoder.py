"""The DP3 observation encoder: one PointNet per point-cloud key plus an MLP over low-dim keys.

Each frame's observation ``{key: (*shape)}`` becomes one feature vector of size
``out_dim = n_clouds · pointnet_out_dim + lowdim_mlp_dims[-1]``. Point clouds are world-frame
xyz (already normalised per axis by the policy's normaliser, never rescaled per frame).
"""

from __future__ import annotations

import torch
from torch import nn

from fgo_studio.config import NetworkConfig, is_point_cloud_key


class PointNetXYZ(nn.Module):
    """DP3's PointNet: per-point ``Linear+LayerNorm+ReLU`` stack, max-pool, projection with LayerNorm.

    ``(B, P, 3) → (B, out_dim)``.
    """

    def __init__(self, hidden: tuple[int, ...], out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for h in hidden:
            layers += [nn.Linear(c, h), nn.LayerNorm(h), nn.ReLU()]
            c = h
        self.mlp = nn.Sequential(*layers)
        self.projection = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.projection(self.mlp(points).amax(dim=-2))


class DP3Encoder(nn.Module):
    """``{key: (B, *shape)} → (B, out_dim)`` for one observation frame per batch row."""

    def __init__(self, obs_shapes: dict[str, tuple[int, ...]], net: NetworkConfig) -> None:
        super().__init__()
        self.cloud_keys = sorted(k for k in obs_shapes if is_point_cloud_key(k))
        self.lowdim_keys = sorted(k for k in obs_shapes if not is_point_cloud_key(k))
        self.pointnets = nn.ModuleDict({k: PointNetXYZ(net.pointnet_dims, net.pointnet_out_dim) for k in self.cloud_keys})
        self.out_dim = len(self.cloud_keys) * net.pointnet_out_dim
        self.lowdim_mlp: nn.Module | None = None
        if self.lowdim_keys:
            d_in = sum(obs_shapes[k][0] for k in self.lowdim_keys)
            layers: list[nn.Module] = []
            c = d_in
            for i, h in enumerate(net.lowdim_mlp_dims):
                layers.append(nn.Linear(c, h))
                if i < len(net.lowdim_mlp_dims) - 1:
                    layers.append(nn.ReLU())
                c = h
            self.lowdim_mlp = nn.Sequential(*layers)
            self.out_dim += c

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        feats = [self.pointnets[k](obs[k]) for k in self.cloud_keys]
        if self.lowdim_mlp is not None:
            feats.append(self.lowdim_mlp(torch.cat([obs[k] for k in self.lowdim_keys], dim=-1)))
        return torch.cat(feats, dim=-1)
