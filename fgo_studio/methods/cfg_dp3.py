"""CFG + DP3's own settings: classifier-free guidance on the observation condition (torch-free).

Stored as ``PolicyConfig.settings`` of the ``cfg_dp3`` method (:mod:`fgo_studio.policies.cfg_dp3`).
Symbols ↔ names: ``w`` ↔ ``guidance_weight`` in ``x̂0 = u + w·(c − u)`` (``u`` the unconditional,
``c`` the conditional prediction; the authors' form, HenryWJL/fgo ``fgo/policy/cfg_dp3.py``),
which Pearce et al. (2023) write ``(1 + w')·c − w'·u`` with ``w' = w − 1``; ``p_uncond`` ↔ the
probability that training replaces a sample's observation condition by the learned null condition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fgo_studio.errors import ConfigError

if TYPE_CHECKING:
    from fgo_studio.config import PolicyConfig


@dataclass(frozen=True)
class CFGSettings:
    """Classifier-free guidance settings (issue #22; the authors' values are the defaults)."""

    guidance_weight: float = 1.5
    """``w`` of ``u + w·(c − u)`` on the ``x̂0`` prediction: 1 = the plain conditional model (one
    pass per step), 0 = the unconditional model, > 1 extrapolates away from ``u``
    (Pearce et al.'s ``w' = w − 1 = 0.5``)."""
    p_uncond: float = 0.2
    """Probability, per training sample, of conditioning on the learned null condition instead of
    the observation (0 leaves the null condition untrained, so then ``guidance_weight`` must be 1)."""

    def __post_init__(self) -> None:
        for name in ("guidance_weight", "p_uncond"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"cfg_dp3 setting {name} must be a finite number, got {v!r}")
        if self.guidance_weight < 0.0:
            raise ConfigError(f"cfg_dp3 setting guidance_weight must be >= 0 (1 = no guidance), got {self.guidance_weight}")
        if not 0.0 <= self.p_uncond <= 1.0:
            raise ConfigError(f"cfg_dp3 setting p_uncond must be in [0, 1], got {self.p_uncond}")
        if self.p_uncond == 0.0 and self.guidance_weight != 1.0:
            raise ConfigError("cfg_dp3: p_uncond = 0 never trains the null condition, so guidance_weight must be 1 "
                              f"(got {self.guidance_weight}); set p_uncond > 0 to guide")

    @classmethod
    def for_preset(cls, preset: str) -> "CFGSettings":
        """The same guidance at every network size (the authors use w = 1.5, p = 0.2 throughout)."""
        return cls()

    def validate(self, cfg: "PolicyConfig") -> None:
        """No cross-field constraint: CFG works at any horizon and network size."""
        return None
