"""DP3 (3D Diffusion Policy): the same network as FGO without frequency conditioning."""

from __future__ import annotations

from typing import Any

import torch

from fgo_studio.frequency import low_pass
from fgo_studio.policies.base import DiffusionPolicy, to_numpy


class DP3Policy(DiffusionPolicy):
    """One network evaluation per reverse step; traces report ``f_t = N`` and ``ω_t = 1``."""

    uses_cutoff = False

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        out = self._model(x_t, t, cond, None)
        if not trace:
            return out, {}
        o = to_numpy(out)
        return out, dict(
            cutoff=cutoff, weight=weight,
            sample_base=to_numpy(low_pass(x_t, self.display_f_base)), sample_fine=to_numpy(x_t),
            output_base=o, output_fine=o, evaluated=("fine",),
        )
