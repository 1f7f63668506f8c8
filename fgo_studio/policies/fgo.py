"""FGO: a DP3 network conditioned on the cut-off ``f``, trained on low-passed chunks (Algorithm 1)
and sampled through sub-frequency manifolds of growing bandwidth (Algorithm 2)."""

from __future__ import annotations

import time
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
    Two branches run as one batch-2B pass ('batched') or as two passes ('sequential').
    ``branch_mode='auto'`` takes 'batched' on CUDA, where the second branch is almost free. On a
    CPU, a batch of 2 can cost more than two batches of 1 (compute-bound large networks) or much
    less (small, overhead-bound ones), so 'auto' times both once per (network size, batch size,
    thread count) on the first two-branch step and keeps the faster; the choice is shared by all
    FGO policies in the process and reported by :meth:`branch_mode`.
    """

    uses_cutoff = True
    _auto_choice: dict[tuple, str] = {}

    def _training_cutoff(self, k: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return sample_kfc_cutoffs(k, self.cfg.guidance, self.cfg.horizon, self.cfg.scheduler.num_train_timesteps, generator)

    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        return guidance_schedule(timesteps, self.cfg.guidance, self.cfg.horizon)

    def _auto_key(self, batch: int) -> tuple:
        return (self.device.type, self.n_parameters(), batch, torch.get_num_threads())

    def branch_mode(self, batch: int = 1) -> str:
        """'batched' or 'sequential' as configured or as 'auto' chose for this batch size.

        Returns 'auto' while the CPU choice for ``batch`` has not been measured yet.
        """
        mode = self.cfg.guidance.branch_mode
        if mode != "auto":
            return mode
        if self.device.type == "cuda":
            return "batched"
        return FGOPolicy._auto_choice.get(self._auto_key(batch), "auto")

    def _measure_branch_modes(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> str:
        """Time one batched and one sequential two-branch evaluation (best of 2 each)."""
        def best(fn) -> float:
            out = float("inf")
            for _ in range(2):
                t0 = time.perf_counter()
                fn()
                out = min(out, time.perf_counter() - t0)
            return out

        t_batched = best(lambda: self._batched(branches, t, cond))
        t_seq = best(lambda: [self._model(x, t, cond, f) for x, f in branches])
        return "batched" if t_batched <= t_seq else "sequential"

    def _batched(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        b = cond.shape[0]
        x = torch.cat([x for x, _ in branches], dim=0)
        f = torch.cat([torch.full((b,), f, device=x.device, dtype=torch.long) for _, f in branches])
        out = self.unet(x, t.expand(x.shape[0]), cond.repeat(len(branches), 1), f)
        return list(out.split(b, dim=0))

    def _run_branches(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        if len(branches) == 1:
            return [self._model(x, t, cond, f) for x, f in branches]
        mode = self.branch_mode(cond.shape[0])
        if mode == "auto":
            mode = FGOPolicy._auto_choice.setdefault(self._auto_key(cond.shape[0]), self._measure_branch_modes(branches, t, cond))
        if mode == "sequential":
            return [self._model(x, t, cond, f) for x, f in branches]
        return self._batched(branches, t, cond)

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
