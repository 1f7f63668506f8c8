"""Policies of the registered methods (:mod:`fgo_studio.registry`), sharing encoder, U-Net,
normaliser and sampling code."""

from __future__ import annotations

from fgo_studio.config import PolicyConfig
from fgo_studio.policies.base import DiffusionPolicy, PolicyOutput, make_scheduler
from fgo_studio.policies.dp3 import DP3Policy
from fgo_studio.policies.fgo import FGOPolicy
from fgo_studio.registry import method_class


def make_policy(cfg: PolicyConfig) -> DiffusionPolicy:
    """Build the policy of the method named by ``cfg.policy`` (any registered method); raises
    ``ConfigError`` naming the registered methods for an unknown name."""
    return method_class(cfg.policy)(cfg)


__all__ = ["DiffusionPolicy", "DP3Policy", "FGOPolicy", "PolicyOutput", "make_policy", "make_scheduler"]
