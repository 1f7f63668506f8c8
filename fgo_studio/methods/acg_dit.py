"""ACG + DiT-Policy's own settings: action coherence guidance on the DiT-Policy transformer (torch-free).

Stored as ``PolicyConfig.settings`` of the ``acg_dit`` method (:mod:`fgo_studio.policies.acg_dit`).
Symbols ↔ names: ``w`` ↔ ``guidance_weight`` in ``x̂0 = (1 + w)·p − w·p_ic`` (``p`` the coherent,
``p_ic`` the incoherent prediction; the authors' form, HenryWJL/3D-Diffusion-Policy
``policy/trans_dp3.py``), which the original ACG (DAVIAN-Robotics/ACG) writes
``p + (s − 1)(p − p_ic)`` with ``s = w + 1``; ``incoherent_layers`` ↔ the blocks whose
self-attention is identity in the incoherent pass, numbered from 1 as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fgo_studio.errors import ConfigError
from fgo_studio.methods.dit import DiTSettings, check_dit_sizes, check_preset

if TYPE_CHECKING:
    from fgo_studio.config import PolicyConfig


@dataclass(frozen=True)
class ACGSettings(DiTSettings):
    """DiT-Policy's sizes plus the guidance (issue #22; the authors' values are the defaults)."""

    guidance_weight: float = 3.0
    """``w`` of ``(1 + w)·p − w·p_ic`` on the ``x̂0`` prediction: 0 = the plain DiT-Policy (one pass per step)."""
    incoherent_layers: tuple[int, ...] = (4, 5, 6)
    """1-based blocks whose self-attention is identity (output = V) in the incoherent pass; the
    paper's "blocks 4, 5 and 6 of 12" (the authors' code lists them 0-based, [3, 4, 5])."""

    def __post_init__(self) -> None:
        check_dit_sizes("acg_dit", self.n_layers, self.width, self.n_heads, self.mlp_ratio, self.time_embed_dim)
        w = self.guidance_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w):
            raise ConfigError(f"acg_dit setting guidance_weight must be a finite number, got {w!r}")
        if w < 0.0:
            raise ConfigError(f"acg_dit setting guidance_weight must be >= 0 (0 = no guidance), got {w}")
        layers = self.incoherent_layers
        if not isinstance(layers, tuple) or not layers or any(isinstance(i, bool) or not isinstance(i, int) for i in layers):
            raise ConfigError(f"acg_dit setting incoherent_layers must be a non-empty list of block numbers, got {layers!r}")
        bad = [i for i in layers if not 1 <= i <= self.n_layers]
        if bad:
            raise ConfigError(f"acg_dit setting incoherent_layers are 1-based block numbers in [1, n_layers={self.n_layers}], "
                              f"got {list(bad)} in {list(layers)}")
        if len(set(layers)) != len(layers):
            raise ConfigError(f"acg_dit setting incoherent_layers must not repeat a block, got {list(layers)}")

    @classmethod
    def for_preset(cls, preset: str) -> "ACGSettings":
        """DiT-Policy's sizes of ``preset`` (:meth:`DiTSettings.for_preset`; 12 blocks at both), the
        authors' w = 3 and blocks 4, 5, 6."""
        check_preset(preset, "acg_dit")
        d = DiTSettings.for_preset(preset)
        return cls(n_layers=d.n_layers, width=d.width, n_heads=d.n_heads, mlp_ratio=d.mlp_ratio, time_embed_dim=d.time_embed_dim)

    def validate(self, cfg: "PolicyConfig") -> None:
        """No cross-field constraint beyond the sizes (checked on construction)."""
        return None
