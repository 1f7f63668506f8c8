"""FiLM-conditioned 1-D temporal U-Net (Diffusion Policy / DP3), with an optional cut-off input.

Input ``sample`` is an action chunk ``(B, N, Da)``. The condition vector is the concatenation of
the step feature ``(B, E)``, the cut-off feature ``(B, E)`` (FGO only) and the observation
feature ``(B, G)``; it modulates every residual block (down, mid and up) through FiLM
(per-channel scale and bias).
"""

from __future__ import annotations

import contextlib
import threading
from typing import Iterator

import torch
import torch.nn.functional as F
from torch import nn

from fgo_studio.networks.embeddings import ScalarEncoder

_fold = threading.local()


@contextlib.contextmanager
def batch_folded_conv(on: bool = True) -> Iterator[None]:
    """Inside the block (this thread only), :class:`Conv1d` runs as one GEMM over the batch.

    PyTorch's native CPU convolution loops over the batch with one small GEMM per sample, and at
    2 threads it hands one sample to each thread, so each sample's GEMM runs single-threaded.
    Folded, every output position of every sample is one row of a single GEMM,
    ``cols (B·N_out × C_in·k) @ Wᵀ (C_in·k × C_out)``: one call, the weights packed once, every
    thread on it. Same values to float rounding (about 1e-6). Sampling on the CPU uses it for DP3
    and FGO alike (:meth:`fgo_studio.policies.base.DiffusionPolicy.predict_action`); training
    does not.
    """
    previous = getattr(_fold, "on", False)
    _fold.on = on
    try:
        yield
    finally:
        _fold.on = previous


ROWS_MAX_WEIGHT_BYTES = 3 * 2**19
"""Weights up to this size (1.5 MiB) go into the GEMM as its right-hand operand (output positions
as rows); larger ones as its left-hand operand (output positions as columns). Measured per layer
on this project's 2-core Xeon (2 MiB L2 per core; docs/cpu.md, change 6): cpu-small's largest
convolution (327,680 weights) ran 1.5-1.8× faster with positions as rows, the paper U-Net's
convolutions of 524,288 weights and more up to 3× faster with positions as columns."""


def folded_conv1d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: int, padding: int) -> torch.Tensor:
    """``conv1d`` of ``x (B, C_in, N)`` with ``weight (C_out, C_in, k)`` as one GEMM: ``(B, C_out, N_out)``.

    Hand-written because PyTorch has no batch-folded 1-D convolution: its im2col is per sample.
    Zero padding, dilation 1, one group. Small weights (:data:`ROWS_MAX_WEIGHT_BYTES`): the rows
    of the GEMM are the output positions ``(b, n)``, ``(B·N_out × C_in·k) @ Wᵀ``, and the result
    is a transposed view of a ``(B, N_out, C_out)`` buffer. Large weights: ``W @ (C_in·k × B·N_out)``,
    a transposed view of a ``(C_out, B, N_out)`` buffer. The next layers read either view as it is.
    """
    b, c_in, _ = x.shape
    c_out, _, k = weight.shape
    rows_layout = weight.numel() * weight.element_size() <= ROWS_MAX_WEIGHT_BYTES
    if k == 1 and stride == 1 and padding == 0:
        windows = x.unsqueeze(-1)  # (B, C_in, N, 1)
    else:
        if padding:
            x = F.pad(x, (padding, padding))
        windows = x.unfold(2, k, stride)  # (B, C_in, N_out, k)
    n_out = windows.shape[2]
    w = weight.reshape(c_out, c_in * k)  # columns ordered (C_in, k), as the windows below
    if rows_layout:
        rows = windows.permute(0, 2, 1, 3).reshape(b * n_out, c_in * k)
        out = torch.addmm(bias, rows, w.t()) if bias is not None else rows @ w.t()
        return out.view(b, n_out, c_out).transpose(1, 2)
    cols = windows.permute(1, 3, 0, 2).reshape(c_in * k, b * n_out)
    out = torch.addmm(bias.unsqueeze(1), w, cols) if bias is not None else w @ cols
    return out.view(c_out, b, n_out).transpose(0, 1)


class Conv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters and state dict) that runs as one GEMM inside :func:`batch_folded_conv`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (getattr(_fold, "on", False) and self.groups == 1 and self.dilation == (1,)
                and self.padding_mode == "zeros" and not isinstance(self.padding, str)):
            return folded_conv1d(x, self.weight, self.bias, self.stride[0], self.padding[0])
        return super().forward(x)


class Conv1dBlock(nn.Module):
    """Conv1d → GroupNorm → Mish, length-preserving: ``(B, C_in, N) → (B, C_out, N)``."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM (scale, bias) from ``cond`` in between, plus a residual path."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(c_in, c_out, kernel_size, n_groups), Conv1dBlock(c_out, c_out, kernel_size, n_groups)]
        )
        self.c_out = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).unsqueeze(-1).chunk(2, dim=1)
        out = scale * out + bias
        out = self.blocks[1](out)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """``forward(sample (B,N,Da), timestep (B,), global_cond (B,G), cutoff (B,)|None) → (B,N,Da)``."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...],
        kernel_size: int,
        n_groups: int,
        step_embed_dim: int,
        use_cutoff: bool,
    ) -> None:
        super().__init__()
        self.use_cutoff = use_cutoff
        self.step_encoder = ScalarEncoder(step_embed_dim)
        self.cutoff_encoder = ScalarEncoder(step_embed_dim) if use_cutoff else None
        cond_dim = step_embed_dim * (2 if use_cutoff else 1) + global_cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:]))

        def block(a: int, b: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(a, b, cond_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down.append(nn.ModuleList([block(a, b), block(b, b),
                                            Conv1d(b, b, 3, 2, 1) if not last else nn.Identity()]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up = nn.ModuleList()
        for a, b in reversed(in_out[1:]):  # every up level undoes one down-sampling
            self.up.append(nn.ModuleList([block(b * 2, a), block(a, a), nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        start = down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(start, start, kernel_size, n_groups), Conv1d(start, input_dim, 1))

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor,
        global_cond: torch.Tensor,
        cutoff: torch.Tensor | None = None,
    ) -> torch.Tensor:
        b = sample.shape[0]
        timestep = timestep.expand(b) if timestep.ndim == 1 and timestep.shape[0] == 1 else timestep
        if timestep.ndim == 0:
            timestep = timestep.expand(b)
        feats = [self.step_encoder(timestep)]
        if self.use_cutoff:
            if cutoff is None:
                raise ValueError("this U-Net is frequency-conditioned; pass cutoff (B,)")
            cutoff = cutoff.expand(b) if cutoff.ndim == 0 else cutoff
            feats.append(self.cutoff_encoder(cutoff))
        cond = torch.cat([*feats, global_cond], dim=-1)
        x = sample.transpose(1, 2)  # (B, Da, N)
        skips = []
        for res1, res2, down in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for m in self.mid:
            x = m(x, cond)
        for res1, res2, up in self.up:
            x = torch.cat((x, skips.pop()), dim=1)
            x = res2(res1(x, cond), cond)
            x = up(x)
        return self.final(x).transpose(1, 2)
