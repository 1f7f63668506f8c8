"""EMA of policy weights, via diffusers' ``EMAModel`` with DP3's warm-up form.

``decay = min(max_decay, 1 − (1 + step)^−power)`` (``inv_gamma = 1``), as in Diffusion Policy.
``ema.model`` is a full copy of the policy holding the averaged weights (and the same
normaliser buffers), used for evaluation and stored in checkpoints.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fgo_studio.config import EMAConfig


class PolicyEMA:
    """Exponential moving average of a policy's parameters.

    Args:
        policy: the policy being trained.
        cfg: power and max decay.
        foreach: update all parameters with one multi-tensor op (False: diffusers' per-parameter
            loop, the same arithmetic; kept for ``bench train``'s before/after).
    """

    def __init__(self, policy: nn.Module, cfg: EMAConfig | None = None, foreach: bool = True) -> None:
        from diffusers.training_utils import EMAModel

        cfg = cfg or EMAConfig()
        self.cfg = cfg
        from fgo_studio.policies import make_policy

        self.model = make_policy(policy.cfg).to(policy.device)
        self.model.load_state_dict(policy.state_dict())
        self.model.eval().requires_grad_(False)
        self._ema = EMAModel(
            self.model.parameters(), decay=cfg.max_decay, min_decay=0.0,
            use_ema_warmup=True, inv_gamma=1.0, power=cfg.power, foreach=foreach,
        )

    @property
    def optimization_step(self) -> int:
        return int(self._ema.optimization_step)

    @property
    def decay(self) -> float:
        return float(self._ema.get_decay(self._ema.optimization_step))

    @torch.no_grad()
    def step(self, policy: nn.Module) -> None:
        """Fold the policy's current weights into the average; copy buffers (normaliser) as-is."""
        self._ema.step(policy.parameters())
        self._ema.copy_to(self.model.parameters())
        for b_ema, b in zip(self.model.buffers(), policy.buffers()):
            b_ema.copy_(b)

    def state_dict(self) -> dict[str, Any]:
        """Averaging state (decay settings, step, shadow parameters); tensors and scalars only."""
        return self._ema.state_dict()

    def load_state_dict(self, state: dict[str, Any], buffers_from: nn.Module | None = None) -> None:
        """Restore the average; ``buffers_from`` (the trained policy) supplies the normaliser buffers."""
        self._ema.load_state_dict(state)
        self._ema.copy_to(self.model.parameters())
        if buffers_from is not None:
            with torch.no_grad():
                for b_ema, b in zip(self.model.buffers(), buffers_from.buffers()):
                    b_ema.copy_(b)

    def to(self, device: torch.device | str) -> "PolicyEMA":
        self.model.to(device)
        self._ema.to(device)
        return self
