"""FGO: a DP3 network conditioned on the cut-off ``f``, trained on low-passed chunks (Algorithm 1)
and sampled through sub-frequency manifolds of growing bandwidth (Algorithm 2)."""

from __future__ import annotations

import contextlib
import statistics
import time
from typing import Any, Iterator

import torch

from fgo_studio.frequency import low_pass
from fgo_studio.networks.conditional_unet1d import batch_folded_conv
from fgo_studio.policies.base import DiffusionPolicy, to_numpy
from fgo_studio.schedules import guidance_schedule, sample_kfc_cutoffs


@contextlib.contextmanager
def _native_conv(on: bool) -> Iterator[None]:
    """Run convolutions on PyTorch's native CPU kernels (oneDNN off) inside the block when ``on``."""
    if not on or not torch.backends.mkldnn.enabled:
        yield
        return
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = True


class FGOPolicy(DiffusionPolicy):
    """Frequency Guidance Operator policy.

    At each reverse step: ``x_base = L_{f_base}(x_t)``, ``x_fine = L_{f_t}(x_t)``,
    ``e = (1 − ω_t)·model(x_base, t, O, f_base) + ω_t·model(x_fine, t, O, f_t)``.
    Only the branches that matter are evaluated: ``ω_t = 0`` or ``f_t = f_base`` → base only,
    ``ω_t = 1`` → fine only. With the linear schedule over 10 steps that is 18 evaluations.
    Two branches run as one batch-2B pass ('batched') or as two passes ('sequential').
    ``branch_mode='auto'`` takes 'batched' on CUDA, where the second branch is almost free. On a
    CPU, a batch of 2 can cost more than two batches of 1 (compute-bound large networks) or much
    less (small, overhead-bound ones), so 'auto' times both per (network size, batch size, thread
    count): :data:`AUTO_TRIALS` alternating trials of each on the first two-branch step, once more
    after :data:`AUTO_RECHECK_STEPS` steps, and 'sequential' only when it wins by
    :data:`AUTO_MARGIN`. The choice is shared by all FGO policies in the process and reported by
    :meth:`branch_mode` and :meth:`auto_report`.
    """

    uses_cutoff = True
    _auto_choice: dict[tuple, str] = {}
    _auto_log: dict[tuple, dict[str, Any]] = {}
    AUTO_TRIALS = 5
    """Timed repetitions of each mode per measurement (the median is compared)."""
    AUTO_MARGIN = 0.05
    """'sequential' must beat 'batched' by this fraction (batched is one pass, so ties go to it)."""
    AUTO_RECHECK_STEPS = 200
    """Two-branch steps after the first measurement at which 'auto' measures once more (warm caches)."""
    NATIVE_CONV_MAX_BATCH = 8
    """On a CPU, batched passes up to this batch run the U-Net's convolutions on PyTorch's own path.

    PyTorch sends a batch-1 ``conv1d`` of these shapes to its native kernel but any larger batch
    to oneDNN, which reorders the weights and the activations (plain ↔ blocked layout) on every
    call; at N = 16 those reorders cost more than the convolution, so a batch of 2 took as long
    as a batch of 4 and about twice a batch of 1. On the native path a batch of 2 costs little
    more than a batch of 1."""
    def _training_cutoff(self, k: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return sample_kfc_cutoffs(k, self.cfg.settings, self.cfg.horizon, self.cfg.scheduler.num_train_timesteps, generator)

    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        return guidance_schedule(timesteps, self.cfg.settings, self.cfg.horizon)

    def _auto_key(self, batch: int) -> tuple:
        return (self.device.type, self.n_parameters(), batch, torch.get_num_threads())

    def branch_mode(self, batch: int = 1) -> str:
        """'batched' or 'sequential' as configured or as 'auto' chose for this batch size.

        Returns 'auto' while the CPU choice for ``batch`` has not been measured yet.
        """
        mode = self.cfg.settings.branch_mode
        if mode != "auto":
            return mode
        if self.device.type == "cuda":
            return "batched"
        return FGOPolicy._auto_choice.get(self._auto_key(batch), "auto")

    def auto_report(self, batch: int = 1) -> dict[str, Any] | None:
        """What 'auto' measured for ``batch``: mode, median ms of each mode, measurements so far."""
        rec = FGOPolicy._auto_log.get(self._auto_key(batch))
        return None if rec is None else {k: v for k, v in rec.items() if k != "steps"}

    def _measure_branch_modes(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> dict[str, float]:
        """Median seconds of one batched and one sequential two-branch evaluation, timed alternately."""
        times: dict[str, list[float]] = {"batched": [], "sequential": []}
        fns = {"batched": lambda: self._batched(branches, t, cond),
               "sequential": lambda: [self._model(x, t, cond, f) for x, f in branches]}
        for fn in fns.values():  # one untimed call each: first-call allocations
            fn()
        for i in range(self.AUTO_TRIALS):
            for name in (("batched", "sequential") if i % 2 == 0 else ("sequential", "batched")):
                t0 = time.perf_counter()
                fns[name]()
                times[name].append(time.perf_counter() - t0)
        return {k: statistics.median(v) for k, v in times.items()}

    def _auto_mode(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> str:
        """'auto' on a CPU: measure on the first two-branch step, again after AUTO_RECHECK_STEPS, keep the result."""
        key = self._auto_key(cond.shape[0])
        rec = FGOPolicy._auto_log.get(key)
        if rec is None or (rec["measurements"] == 1 and rec["steps"] >= self.AUTO_RECHECK_STEPS):
            ms = self._measure_branch_modes(branches, t, cond)
            mode = "sequential" if ms["sequential"] < (1.0 - self.AUTO_MARGIN) * ms["batched"] else "batched"
            rec = {"mode": mode, "batched_ms": 1e3 * ms["batched"], "sequential_ms": 1e3 * ms["sequential"],
                   "measurements": 1 if rec is None else rec["measurements"] + 1, "steps": 0}
            FGOPolicy._auto_log[key] = rec
            FGOPolicy._auto_choice[key] = mode
        rec["steps"] += 1
        return rec["mode"]

    def _batched(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        b = cond.shape[0]
        x = torch.cat([x for x, _ in branches], dim=0)
        f = torch.cat([torch.full((b,), f, device=x.device, dtype=torch.long) for _, f in branches])
        small_cpu = x.device.type == "cpu" and x.shape[0] <= self.NATIVE_CONV_MAX_BATCH
        with _native_conv(small_cpu), batch_folded_conv(self._folds(x.shape[0])):
            out = self.unet(x, t.expand(x.shape[0]), cond.repeat(len(branches), 1), f)
        return list(out.split(b, dim=0))

    def _run_branches(self, branches: list[tuple[torch.Tensor, int]], t: torch.Tensor, cond: torch.Tensor) -> list[torch.Tensor]:
        if len(branches) == 1:
            return [self._model(x, t, cond, f) for x, f in branches]
        mode = self.branch_mode(cond.shape[0])
        if self.cfg.settings.branch_mode == "auto" and self.device.type != "cuda":
            mode = self._auto_mode(branches, t, cond)
        if mode == "sequential":
            return [self._model(x, t, cond, f) for x, f in branches]
        return self._batched(branches, t, cond)

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        f_base = self.cfg.settings.f_base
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
