"""An example method that plugs in through the registry alone (docs/extending.md): DP3's
observation encoder and sampling, with a plain MLP head as its noise network instead of the U-Net.

Used only by ``tests/test_registry.py``: registering :data:`EXAMPLE` is the one line a
contributor adds; nothing else in the project names it.
"""

from __future__ import annotations

import torch
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.networks.embeddings import ScalarEncoder
from fgo_studio.policies.dp3 import DP3Policy
from fgo_studio.registry import MethodInfo


class MLPHead(nn.Module):
    """``(x (B, N, Da), k (B,), cond (B, C), f (B,) | None) -> (B, N, Da)``: the flattened chunk, a
    step embedding and the observation feature through two hidden layers."""

    def __init__(self, horizon: int, action_dim: int, cond_dim: int, width: int = 64, step_dim: int = 16) -> None:
        super().__init__()
        self.step = ScalarEncoder(step_dim)
        self.net = nn.Sequential(nn.Linear(horizon * action_dim + step_dim + cond_dim, width), nn.Mish(),
                                 nn.Linear(width, width), nn.Mish(), nn.Linear(width, horizon * action_dim))

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor, f: torch.Tensor | None = None) -> torch.Tensor:
        b, n, d = x.shape
        h = torch.cat([x.reshape(b, n * d), self.step(k), cond], dim=-1)
        return self.net(h).reshape(b, n, d)


class MLPHeadPolicy(DP3Policy):
    """DP3 with an MLP head: the only thing it changes is :meth:`build_noise_network`."""

    def build_noise_network(self, cfg: PolicyConfig, global_cond_dim: int) -> nn.Module:
        return MLPHead(cfg.horizon, cfg.action_dim, global_cond_dim, width=cfg.settings.width)


EXAMPLE = MethodInfo("mlp_head", "tests._example_method:MLPHeadPolicy", "MLP head", (0, 150, 80),
                     settings="tests._example_method_settings:MLPHeadSettings",
                     description="Example method of docs/extending.md: DP3 with an MLP noise head.")
