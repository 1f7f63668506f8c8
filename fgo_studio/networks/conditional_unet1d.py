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
    """Inside the block (this thread only), :class:`Conv1d` runs a batch as one GEMM.

    PyTorch's native CPU convolution loops over the batch with one small GEMM per sample, and at
    2 threads it hands one sample to each thread, so each sample's GEMM runs single-threaded.
    Folded, the batch goes into the GEMM's column dimension (``C_out × C_in·k`` times
    ``C_in·k × B·N``): one call, the weights packed once, every thread on it. Same values to
    float rounding (about 1e-6). FGO's two-branch pass (batch 2B) uses it on the CPU.
    """
    previous = getattr(_fold, "on", False)
    _fold.on = on
    try:
        yield
    finally:
        _fold.on = previous


def folded_conv1d(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, stride: int, padding: int) -> torch.Tensor:
    """``conv1d`` of ``x (B, C_in, N)`` with ``weight (C_out, C_in, k)`` as one GEMM: ``(B, C_out, N_out)``.

    Hand-written because PyTorch has no batch-folded 1-D convolution: its im2col is per sample.
    Zero padding, dilation 1, one group. The result is a transposed view (``C_out`` outermost in
    memory); the following GroupNorm reads it as it is.
    """
    b, c_in, _ = x.shape
    c_out, _, k = weight.shape
    if k == 1 and stride == 1 and padding == 0:
        cols = x.transpose(0, 1).reshape(c_in, -1)  # (C_in, B·N)
        n_out = x.shape[2]
    else:
        if padding:
            x = F.pad(x, (padding, padding))
        windows = x.unfold(2, k, stride)  # (B, C_in, N_out, k)
        n_out = windows.shape[2]
        cols = windows.permute(1, 3, 0, 2).reshape(c_in * k, b * n_out)  # rows ordered as weight's (C_in, k)
    w = weight.reshape(c_out, -1)
    out = torch.addmm(bias.unsqueeze(1), w, cols) if bias is not None else w @ cols
    return out.view(c_out, b, n_out).transpose(0, 1)


class Conv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters and state dict) that runs batch-folded inside :func:`batch_folded_conv`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (x.shape[0] > 1 and getattr(_fold, "on", False) and self.groups == 1 and self.dilation == (1,)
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
