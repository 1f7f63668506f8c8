"""DiT-Policy: the DP3 encoder and a diffusion transformer (adaLN-Zero) as the noise network.

One network evaluation per reverse step, like DP3; only :meth:`build_noise_network` differs. The
transformer's sizes are the method's settings (:class:`fgo_studio.methods.dit.DiTSettings`,
``PolicyConfig.settings``); the U-Net sizes of ``PolicyConfig.network`` are not used.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.frequency import low_pass
from fgo_studio.networks.dit import DiTNoiseNet
from fgo_studio.policies.base import DiffusionPolicy, to_numpy


def build_dit(cfg: PolicyConfig, global_cond_dim: int) -> DiTNoiseNet:
    """The transformer of ``cfg.settings`` (a :class:`~fgo_studio.methods.dit.DiTSettings` or subclass)."""
    s = cfg.settings
    return DiTNoiseNet(
        input_dim=cfg.action_dim, horizon=cfg.horizon, global_cond_dim=global_cond_dim,
        width=s.width, n_layers=s.n_layers, n_heads=s.n_heads, mlp_ratio=s.mlp_ratio, time_embed_dim=s.time_embed_dim,
    )


class DiTPolicy(DiffusionPolicy):
    """DiT-Policy (the authors' variant): ``x̂0 = DiT(x_t, t, [O features, step embedding])``."""

    uses_cutoff = False

    def build_noise_network(self, cfg: PolicyConfig, global_cond_dim: int) -> nn.Module:
        return build_dit(cfg, global_cond_dim)

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        out = self._model(x_t, t, cond, None)
        if not trace:
            return out, {}
        o = to_numpy(out)  # as DP3: the base view L_{f_base}(x_t) is display-only, lined up with FGO's
        return out, dict(cutoff=cutoff, weight=weight, sample_base=to_numpy(low_pass(x_t, self.display_f_base)),
                         sample_fine=to_numpy(x_t), output_base=o, output_fine=o, evaluated=("fine",))
