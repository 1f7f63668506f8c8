"""ACG + DiT-Policy: action coherence guidance at sampling time on a DiT-Policy network.

Trained exactly as DiT-Policy (the same loss and network; ACG changes only sampling). At each
reverse step the network predicts ``x̂0`` twice from the same ``x_t``: the coherent ``p`` (the
plain network) and the incoherent ``p_ic`` (self-attention replaced by identity in the blocks
``settings.incoherent_layers``), and the step uses ``(1 + w)·p − w·p_ic``
(:class:`fgo_studio.methods.acg_dit.ACGSettings`). Both run as one network pass
(``DiTNoiseNet(..., pair=True)``): the blocks before the first incoherent one on B rows (the two
predictions agree there), the rest on 2B rows, the second half with identity attention;
``w = 0`` runs the plain network alone, one pass of B rows.

Trace (the contract of has_branches methods): ``output_base`` = ``p_ic`` ("incoherent"),
``output_fine`` = ``p`` ("coherent"), ``weight`` = ``1 + w``, so ``output`` =
``(1 − weight)·output_base + weight·output_fine``; both inputs are ``x_t`` itself.
"""

from __future__ import annotations

from typing import Any

import torch

from fgo_studio.policies.base import to_numpy
from fgo_studio.policies.dit import DiTPolicy


class ACGDiTPolicy(DiTPolicy):
    """DiT-Policy sampled with action coherence guidance (Park et al., DAVIAN-Robotics/ACG)."""

    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        """``[(t, N, 1 + w)]``: the weight of the coherent branch at every step."""
        return [(t, self.cfg.horizon, 1.0 + float(self.cfg.settings.guidance_weight)) for t in timesteps]

    def coherent_and_incoherent(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(p, p_ic)``, each ``(B, N, Da)``, from one network pass: B rows up to the first
        incoherent block (both predictions are the same there), 2B rows from it on."""
        b = x_t.shape[0]
        out = self.unet(x_t, t.expand(b), cond, None, incoherent_layers=self.cfg.settings.incoherent_layers, pair=True)
        p, p_ic = out.split(b, dim=0)
        return p, p_ic

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        w = float(self.cfg.settings.guidance_weight)
        if w == 0.0:
            p = self._model(x_t, t, cond, None)
            out, p_ic, used = p, None, ("fine",)
        else:
            p, p_ic = self.coherent_and_incoherent(x_t, t, cond)
            out, used = (1.0 + w) * p - w * p_ic, ("base", "fine")
        if not trace:
            return out, {}
        if p_ic is None:  # for display only: the branch w = 0 skips, computed apart so the result is unchanged
            p_ic = self.unet(x_t, t.expand(x_t.shape[0]), cond, None, incoherent_layers=self.cfg.settings.incoherent_layers)
        x = to_numpy(x_t)
        return out, dict(cutoff=cutoff, weight=1.0 + w, sample_base=x, sample_fine=x,
                         output_base=to_numpy(p_ic), output_fine=to_numpy(p), evaluated=used)
