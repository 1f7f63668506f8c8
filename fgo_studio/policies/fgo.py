"""FGO: a DP3 network conditioned on the cut-off ``f``, trained on low-passed chunks (Algorithm 1)
and sampled through sub-frequency manifolds of growing bandwidth (Algorithm 2)."""

from __future__ import annotations

from typing import Any

import torch

from fgo_studio.frequency import low_pass
from fgo_studio.policies.base import DiffusionPolicy, to_numpy
from fgo_studio.schedules import guidance_schedule, sample_kfc_cutoffs


class FGOPolicy(DiffusionPolicy):
    """Frequency Guidance Operator policy.

    At each reverse step: ``x_base = L_{f_base}(x_t)``, ``x_fine = L_{f_t}(x_t)``,
    ``e = (1 − ω_t)·model(x_base, t, O, f_base) + ω_t·model(x_fine, t, O, f_t)``.
    Only the branches that matter are evaluated: ``ω_t = 0`` or ``f_t = f_base`` → base only,
    ``ω_t = 1`` → fine only. With the linear schedule over 10 steps that is 18 evaluations.
    Two branches run as one batch-2B pass ('batched', default on CUDA) or as two passes
    ('sequential', default on CPU, where a batch of 2 can cost more than two batches of 1).
    """

    uses_cutoff = True

    def _training_cutoff(self, k: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return sample_kfc_cutoffs(k, self.cfg.guidance, self.cfg.horizon, self.cfg.scheduler.num_train_timesteps, generator)

    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        return guidance_schedule(timesteps, self.cfg.guidance, self.cfg.horizon)

    def branch_mode(self) -> str:
        """'batched' or 'sequential' as configured; 'auto' picks batched on CUDA only."""
        mode = self.cfg.guidance.branch_mode
        if mode == "auto":
            return "batched" if self.device.type == "cuda" else "sequential"
        return mode

    def _run_branches(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        if len(branches) == 1 or self.branch_mode() == "sequential":
            return [self._model(x, t, cond, f) for x, f in branches]
        b = cond.shape[0]
        x = torch.cat([x for x, _ in branches], dim=0)
        f = torch.cat([torch.full((b,), f, device=x.device, dtype=torch.long) for _, f in branches])
        out = self.unet(x, t.expand(x.shape[0]), cond.repeat(len(branches), 1), f)
        return list(out.split(b, dim=0))

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        f_base = self.cfg.guidance.f_base
        x_base = low_pass(x_t, f_base)
        x_fine = low_pass(x_t, cutoff)
        if weight == 0.0 or cutoff == f_base:
            (e_base,) = self._run_branches([(x_base, f_base)], t, cond)
            e_fine, out, used = None, e_base, ("base",)
        elif weight == 1.0:
            (e_fine,) = self._run_branches([(x_fine, cutoff)], t, cond)
            e_base, out, used = None, e_fine, ("fine",)
        else:
            e_base, e_fine = self._run_branches([(x_base, f_base), (x_fine, cutoff)], t, cond)
            out, used = (1.0 - weight) * e_base + weight * e_fine, ("base", "fine")
        if not trace:
            return out, {}
        # For display only: the branch the sampler skipped, computed apart so the result is unchanged.
        if e_base is None:
            e_base = self._model(x_base, t, cond, f_base)
        if e_fine is None:
            e_fine = e_base if cutoff == f_base else self._model(x_fine, t, cond, cutoff)
        return out, dict(
            cutoff=cutoff, weight=weight, sample_base=to_numpy(x_base), sample_fine=to_numpy(x_fine),
            output_base=to_numpy(e_base), output_fine=to_numpy(e_fine), evaluated=used,
        )
