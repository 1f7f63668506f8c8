"""CFG + DP3: classifier-free guidance on DP3's observation condition (issue #22).

Training (:meth:`CFGDP3Policy._training_condition`): each sample's observation condition
``O (C,)`` is replaced by a learned null condition ``∅ (C,)`` with probability ``p_uncond``
(0.2), so one network learns ``c = model(x_t, t, O)`` and ``u = model(x_t, t, ∅)``.

Sampling (:meth:`CFGDP3Policy._denoise_output`): every reverse step evaluates both in ONE pass of
2B rows ``[x_t; x_t]`` with conditions ``[O; ∅]`` and gives the scheduler

    x̂0 = u + w·(c − u)                (w = ``guidance_weight`` = 1.5)

on the ``x̂0`` prediction (``prediction_type: sample``; with ``epsilon`` the same blend of ε gives
the same ``x̂0``, the map ε → x̂0 at a fixed ``x_t`` being affine). Pearce et al. (2023) write it
``(1 + w')·c − w'·u`` with ``w' = w − 1 = 0.5``. ``w = 1`` is the plain conditional model (one
batch-B pass, the same numbers as without guidance), ``w = 0`` the unconditional one (one pass on
``∅``).

Trace (the per-method contract of ``fgo_studio.trace``): ``branch_labels = ("uncond", "cond")``,
``output_base = u``, ``output_fine = c``, ``weight = w`` (so ``output = (1 − w)·u + w·c``),
``sample_base = sample_fine = x_t``, ``cutoff = N``; ``evaluated = ("base", "fine")`` when both
were needed.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.networks.conditional_unet1d import batch_folded_conv
from fgo_studio.policies.base import DiffusionPolicy, to_numpy


class CFGDP3Policy(DiffusionPolicy):
    """DP3 with classifier-free guidance; settings :class:`fgo_studio.methods.cfg_dp3.CFGSettings`."""

    uses_cutoff = False

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__(cfg)
        global_cond_dim = self.encoder.out_dim * cfg.n_obs_steps
        self.null_cond = nn.Parameter(torch.zeros(global_cond_dim))
        """∅ (C,), the learned null condition (C = To · encoder features); zeros at initialisation."""

    @property
    def guidance_weight(self) -> float:
        """``w`` of ``u + w·(c − u)``."""
        return float(self.cfg.settings.guidance_weight)

    # ---------------------------------------------------------------- training
    def _training_condition(self, cond: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """``cond (B, C)`` with each row replaced by ``∅`` with probability ``p_uncond`` (one uniform
        draw per row from ``generator``); gradients reach ``∅`` through the replaced rows. ``∅`` is in
        the graph even when no row is replaced (a zero gradient), so DDP sees every parameter used."""
        p = float(self.cfg.settings.p_uncond)
        drop = torch.rand((cond.shape[0],), generator=generator, device=cond.device) < p
        return torch.where(drop[:, None], self.null_cond.to(cond.dtype)[None, :], cond)

    # ---------------------------------------------------------------- sampling
    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        """``[(t, N, w)]``: the full band at every step, the blend weight ``w``."""
        return [(t, self.cfg.horizon, self.guidance_weight) for t in timesteps]

    def _null(self, b: int) -> torch.Tensor:
        return self.null_cond[None, :].expand(b, -1)

    def _cond_and_uncond(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(c, u)``, each (B, N, Da), from one network pass of 2B rows ``[x_t; x_t]`` on ``[O; ∅]``."""
        b = cond.shape[0]
        with batch_folded_conv(self._folds(2 * b)):
            out = self.unet(torch.cat([x_t, x_t], dim=0), t.expand(2 * b), torch.cat([cond, self._null(b)], dim=0), None)
        c, u = out.split(b, dim=0)
        return c, u

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        w = float(weight)
        b = cond.shape[0]
        if w == 1.0:  # the plain conditional model: one batch-B pass
            c, u = self._model(x_t, t, cond, None), None
            out, used = c, ("fine",)
        elif w == 0.0:  # the unconditional model: one batch-B pass on ∅
            c, u = None, self._model(x_t, t, self._null(b), None)
            out, used = u, ("base",)
        else:
            c, u = self._cond_and_uncond(x_t, t, cond)
            out, used = u + w * (c - u), ("base", "fine")
        if not trace:
            return out, {}
        # For display only: the branch the sampler skipped, computed apart so the result is unchanged.
        if u is None:
            u = self._model(x_t, t, self._null(b), None)
        if c is None:
            c = self._model(x_t, t, cond, None)
        x = to_numpy(x_t)
        return out, dict(
            cutoff=cutoff, weight=w, sample_base=x, sample_fine=x.copy(),
            output_base=to_numpy(u), output_fine=to_numpy(c), evaluated=used,
        )
