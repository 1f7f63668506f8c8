"""FGO's own settings: the Frequency Guidance Operator (paper §3), stored as ``PolicyConfig.settings``.

Torch-free, so ``--help`` and the studio's forms load fast. Paper symbols ↔ names: f_base ↔
``f_base``, p_base ↔ ``p_base``, β ↔ ``kfc_beta``, f_t / ω_t ↔ ``schedule`` (``fgo_studio.schedules``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from fgo_studio.errors import ConfigError

if TYPE_CHECKING:
    from fgo_studio.config import PolicyConfig


@dataclass(frozen=True)
class FrequencyGuidance:
    """Frequency Guidance Operator settings (paper §3)."""

    f_base: int = 3
    """Lowest cut-off kept by the base branch, in DCT coefficients (0 ≤ f_base ≤ horizon)."""
    p_base: float = 0.2
    """Probability of training exactly at f_base."""
    kfc_beta: float = 0.5
    """KFC decay β: 0 = no k-f coupling (f_max = N), 1 = linear bound."""
    schedule: Literal["linear", "cosine", "constant"] = "linear"
    """Sampling schedule of f_t and ω_t. 'constant' keeps f_t linear and fixes ω_t = constant_weight."""
    constant_weight: float = 1.0
    """ω used at every step when schedule='constant' (> 1 extrapolates, as in CFG)."""
    branch_mode: Literal["auto", "batched", "sequential"] = "auto"
    """How the base and fine branches run: one forward pass of batch 2B ('batched'), two passes
    ('sequential'), or 'auto' = batched on CUDA, sequential on CPU (measured faster there)."""

    def __post_init__(self) -> None:
        if self.f_base < 0:
            raise ConfigError(f"f_base must be >= 0, got {self.f_base=}")
        if not 0.0 <= self.p_base <= 1.0:
            raise ConfigError(f"p_base must be in [0, 1], got {self.p_base=}")
        if not 0.0 <= self.kfc_beta <= 1.0:
            raise ConfigError(f"kfc_beta must be in [0, 1], got {self.kfc_beta=}")
        if self.schedule not in ("linear", "cosine", "constant"):
            raise ConfigError(f"schedule must be 'linear', 'cosine' or 'constant', got {self.schedule=}")
        if self.branch_mode not in ("auto", "batched", "sequential"):
            raise ConfigError(f"branch_mode must be 'auto', 'batched' or 'sequential', got {self.branch_mode=}")

    def validate(self, cfg: "PolicyConfig") -> None:
        """Cross-field check against the shared config: the base cut-off fits in the chunk."""
        if self.f_base > cfg.horizon:
            raise ConfigError(f"f_base must be <= horizon, got {self.f_base=} > {cfg.horizon=}")
