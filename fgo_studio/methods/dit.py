"""DiT-Policy's own settings: the sizes of its diffusion-transformer noise network (torch-free).

Stored as ``PolicyConfig.settings`` of the ``dit`` method (:mod:`fgo_studio.policies.dit`); the
network is :class:`fgo_studio.networks.dit.DiTNoiseNet`. The DP3 encoder, horizon, scheduler and
EMA stay in the shared :class:`~fgo_studio.config.PolicyConfig` (the U-Net sizes there are unused).
Symbols ↔ names: depth ↔ ``n_layers``, D ↔ ``width``, heads ↔ ``n_heads``, MLP ratio ↔
``mlp_ratio``, E ↔ ``time_embed_dim``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fgo_studio.errors import ConfigError
from fgo_studio.methods import checks
from fgo_studio.methods.checks import check_divisible, check_positive_ints

if TYPE_CHECKING:
    from fgo_studio.config import PolicyConfig

PRESETS = ("cpu-small", "paper")


def check_dit_sizes(method: str, n_layers: int, width: int, n_heads: int, mlp_ratio: float, time_embed_dim: int) -> None:
    """ConfigError naming the bad size of a DiT noise network (shared by ``dit`` and ``acg_dit``)."""
    check_positive_ints(method, {"n_layers": n_layers, "width": width, "n_heads": n_heads, "time_embed_dim": time_embed_dim})
    check_divisible(method, "width", width, "n_heads", n_heads)
    if time_embed_dim % 2 or time_embed_dim < 4:
        raise ConfigError(f"{method} setting time_embed_dim must be an even integer >= 4 (sine and cosine halves), got {time_embed_dim}")
    if isinstance(mlp_ratio, bool) or not isinstance(mlp_ratio, (int, float)) or not math.isfinite(mlp_ratio) or mlp_ratio <= 0:
        raise ConfigError(f"{method} setting mlp_ratio must be a finite number > 0, got {mlp_ratio!r}")


def check_preset(preset: str, method: str = "dit") -> None:
    """``preset`` is one of DiT-Policy's :data:`PRESETS` (shared by ``dit`` and ``acg_dit``)."""
    checks.check_preset(method, preset, PRESETS)


@dataclass(frozen=True)
class DiTSettings:
    """Sizes of DiT-Policy's transformer; the defaults are the paper's (issue #22)."""

    n_layers: int = 12
    """Transformer blocks (self-attention + MLP, each with adaLN-Zero)."""
    width: int = 768
    """Token width D."""
    n_heads: int = 12
    """Attention heads (width must be divisible by it)."""
    mlp_ratio: float = 4.0
    """Hidden size of each block's MLP, and of the action encoder/decoder, over max(D, Da)."""
    time_embed_dim: int = 256
    """Diffusion-step embedding E; the condition of every block is [obs features, step embedding]."""

    def __post_init__(self) -> None:
        check_dit_sizes("dit", self.n_layers, self.width, self.n_heads, self.mlp_ratio, self.time_embed_dim)

    @classmethod
    def for_preset(cls, preset: str) -> "DiTSettings":
        """``paper``: 12 blocks, width 768, 12 heads, MLP ratio 4, step embedding 256 (the authors'
        config). ``cpu-small``: 12 blocks (so ACG's blocks 4–6 of 12 mean the same at both
        presets), width 96, 4 heads, MLP ratio 4, step embedding 128 — measured on the 2-core
        Xeon at batch 64, one thread, at 0.74–0.83× DP3 cpu-small's training step (width 128:
        1.1–1.5×), see docs/methods/dit.md."""
        check_preset(preset)
        if preset == "paper":
            return cls()
        return cls(n_layers=12, width=96, n_heads=4, mlp_ratio=4.0, time_embed_dim=128)

    def validate(self, cfg: "PolicyConfig") -> None:
        """No cross-field constraint: the transformer takes any horizon and action size."""
        return None
