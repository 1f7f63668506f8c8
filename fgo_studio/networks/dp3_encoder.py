"""The DP3 observation encoder: one PointNet per point-cloud key plus an MLP over low-dim keys.

Each frame's observation ``{key: (*shape)}`` becomes one feature vector of size
``out_dim = n_clouds · pointnet_out_dim + lowdim_mlp_dims[-1]``. Point clouds are world-frame
xyz (already normalised per axis by the policy's normaliser, never rescaled per frame).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fgo_studio.config import NetworkConfig, is_point_cloud_key


class PointNetXYZ(nn.Module):
    """DP3's PointNet: per-point ``Linear+LayerNorm+ReLU`` stack, max-pool, projection with LayerNorm.

    ``(B, P, 3) → (B, out_dim)``.

    The forward pass computes exactly DP3's ``max_P ReLU(LN(W x))`` but applies the last ReLU
    after the max-pool (``ReLU`` is monotone, so ``max ∘ ReLU = ReLU ∘ max``), which skips a
    ReLU and its backward over the largest per-point tensor, and pools with ``max`` (its
    backward scatters to the arg-max instead of comparing every point with the maximum, as
    ``amax``'s does). Ties (repeated padding points) get the whole gradient at one copy instead
    of shares; the weight gradients are the same sum. The parameters are unchanged. With
    autograd on, the stack runs with gradients only at each channel's winning point
    (:meth:`_pool_at_argmax`).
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
        layers = list(self.mlp)
        last_relu = bool(layers) and isinstance(layers[-1], nn.ReLU)
        body = layers[:-1] if last_relu else layers
        if layers and torch.is_grad_enabled() and not points.requires_grad:
            h = self._pool_at_argmax(points, body)
        else:
            h = points
            for layer in body:
                h = layer(h)
            h = h.amax(dim=-2)  # no indices needed without autograd (several times faster than max)
        return self.projection(torch.relu(h) if last_relu else h)

    @staticmethod
    def _pool_at_argmax(points: torch.Tensor, body: list[nn.Module]) -> torch.Tensor:
        """``max_P body(points)`` ``(..., P, 3) → (..., C)`` with autograd through the winning points only.

        The max-pool's gradient reaches, per channel, only the point that wins it, and every
        per-point layer (Linear, LayerNorm, ReLU) acts on each point alone, so no other point gets
        any gradient. Training therefore runs the stack once without autograd over all ``P``
        points to find each channel's arg-max, then again with autograd over just the distinct
        winners (at most ``C = 128`` of ``P = 512`` at cpu-small, often far fewer): the pooled
        values and all gradients are the ones of the full pass (up to float rounding of the
        smaller matrix products), while the backward pass and the saved activations shrink by
        ``P / U`` or more. Written by hand because no library op fuses a per-point MLP with its
        max-pool's sparse backward.
        """
        lead, n_pts = points.shape[:-2], points.shape[-2]
        pts = points.reshape(-1, n_pts, points.shape[-1])  # (M, P, 3), M = prod(lead)
        with torch.no_grad():
            idx = _body_in_place(pts, body).max(dim=-2).indices  # (M, C): each channel's winning point
            slots, inv = _unique_winners(idx)  # (M, U) distinct winners per frame; (M, C) slot of each channel
        win = torch.gather(pts, -2, slots.unsqueeze(-1).expand(*slots.shape, pts.shape[-1]))  # (M, U, 3)
        for layer in body:
            win = layer(win)  # (M, U, C): row u is the u-th distinct winning point
        pooled = torch.gather(win, -2, inv.unsqueeze(-2)).squeeze(-2)  # (M, C): channel c at its winner
        return pooled.reshape(*lead, pooled.shape[-1])


def _unique_winners(idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distinct winning points per frame: ``idx`` ``(M, C)`` → ``slots`` ``(M, U)``, ``inv`` ``(M, C)``.

    ``slots[m, inv[m, c]] == idx[m, c]``; ``U`` is the largest number of distinct winners in a
    frame (rows with fewer repeat point 0 in the unused slots). A trained PointNet lets one point
    win many channels (on Can's eye-in-hand camera about 40 distinct points win 128 channels), so
    the autograd pass runs over ``U`` points instead of ``C``.
    """
    s, order = idx.sort(dim=-1)
    new = torch.ones_like(s, dtype=torch.bool)
    new[:, 1:] = s[:, 1:] != s[:, :-1]
    rank = new.cumsum(-1) - 1  # (M, C): slot of each sorted entry
    slots = torch.zeros(idx.shape[0], int(rank.max()) + 1, dtype=idx.dtype, device=idx.device)
    slots.scatter_(1, rank, s)
    inv = torch.empty_like(idx).scatter_(1, order, rank)
    return slots, inv


def _body_in_place(points: torch.Tensor, body: list[nn.Module]) -> torch.Tensor:
    """The per-point stack ``(..., P, 3) → (..., P, C)`` without autograd, reusing buffers where it can.

    ``matmul`` then an in-place bias add instead of ``linear`` (whose ``addmm`` first copies the
    broadcast bias into the whole output), and in-place ReLU: on ``P = 1024`` these copies cost
    about a fifth of the pass. Only the arg-max is taken from this pass; the pooled values are
    recomputed by the modules themselves (:meth:`PointNetXYZ._pool_at_argmax`).
    """
    h = points
    for layer in body:
        if isinstance(layer, nn.Linear):
            h = torch.matmul(h, layer.weight.t())
            if layer.bias is not None:
                h.add_(layer.bias)
        elif isinstance(layer, nn.LayerNorm):
            h = F.layer_norm(h, layer.normalized_shape, layer.weight, layer.bias, layer.eps)
        elif isinstance(layer, nn.ReLU):
            h = h.relu_() if h is not points else torch.relu(h)
        else:
            h = layer(h)
    return h


def reference_forward(net: PointNetXYZ, points: torch.Tensor) -> torch.Tensor:
    """DP3's PointNet forward written as published (``amax`` over ``ReLU(LN(·))``): the check and the
    benchmark baseline for :meth:`PointNetXYZ.forward`."""
    return net.projection(net.mlp(points).amax(dim=-2))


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
