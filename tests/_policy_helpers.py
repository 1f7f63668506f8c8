"""Tiny policies and synthetic batches for the core tests."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from fgo_studio.config import NetworkConfig, PolicyConfig, make_policy_config
from fgo_studio.policies import make_policy

TINY_NET = NetworkConfig(down_dims=(16, 32), kernel_size=3, n_groups=4, step_embed_dim=16,
                         pointnet_dims=(16, 32), pointnet_out_dim=16, lowdim_mlp_dims=(16, 16))
OBS = {"agent_pos": (5,), "point_cloud_front": (32, 3)}


def tiny_config(policy: str = "fgo", **overrides) -> PolicyConfig:
    cfg = make_policy_config(policy, OBS, action_dim=4, preset="cpu-small")
    return dataclasses.replace(cfg, network=TINY_NET, **overrides)


def tiny_stats() -> dict:
    return {"action": {"min": -2 * np.ones(4), "max": 2 * np.ones(4)},
            "agent_pos": {"min": -np.ones(5), "max": np.ones(5)},
            "point_cloud_front": {"min": -np.ones(3), "max": np.ones(3)}}


def tiny_policy(policy: str = "fgo", seed: int = 0, **overrides):
    torch.manual_seed(seed)
    p = make_policy(tiny_config(policy, **overrides))
    p.set_normalizer_stats(tiny_stats())
    return p


def tiny_obs(batch: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"agent_pos": torch.rand(batch, 2, 5, generator=g) * 2 - 1,
            "point_cloud_front": torch.rand(batch, 2, 32, 3, generator=g) * 2 - 1}


def tiny_batch(batch: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, 16)
    phase = torch.rand(batch, 1, 4, generator=g)
    action = 1.5 * torch.sin(2 * torch.pi * (t[None, :, None] + phase))  # smooth chunks in [-1.5, 1.5]
    return {"obs": tiny_obs(batch, seed), "action": action}
