"""DP3 and FGO policies sharing encoder, U-Net, normaliser and sampling code."""

from __future__ import annotations

from fgo_studio.config import PolicyConfig
from fgo_studio.errors import ConfigError
from fgo_studio.policies.base import DiffusionPolicy, PolicyOutput, make_scheduler
from fgo_studio.policies.dp3 import DP3Policy
from fgo_studio.policies.fgo import FGOPolicy

POLICIES: dict[str, type[DiffusionPolicy]] = {"dp3": DP3Policy, "fgo": FGOPolicy}


def make_policy(cfg: PolicyConfig) -> DiffusionPolicy:
    """Build the policy named by ``cfg.policy`` ('dp3' or 'fgo')."""
    if cfg.policy not in POLICIES:
        raise ConfigError(f"unknown policy {cfg.policy!r}; available: {sorted(POLICIES)}")
    return POLICIES[cfg.policy](cfg)


__all__ = ["DiffusionPolicy", "DP3Policy", "FGOPolicy", "PolicyOutput", "POLICIES", "make_policy", "make_scheduler"]
