"""FreqPolicy's per-token diffusion head: an MLP with adaLN on ``z`` and ``c``, and its Gaussian diffusion.

Shapes: ``M`` tokens (``B · N`` flattened), ``Da`` token size (action dimensions), ``Wz`` latent
size of the MAE, ``W`` head width.

:class:`DiffusionHead` predicts ``ε`` and (with ``learn_sigma``) the IDDPM "learned range"
variance interpolant ``v ∈ [−1, 1]`` of one token from its noisy value, the step ``t``, the
MAE latent ``z`` and the cut-off ``c`` (the authors' ``SimpleMLPAdaLN``: condition
``y = emb(t) + [Linear(z) (W), Linear(c) (32)]``, residual blocks with adaLN shift/scale/gate,
zero-initialised modulations and output).

:class:`TokenDiffusion` is the head's process: a cosine schedule over ``T`` steps (diffusers'
``squaredcos_cap_v2``, the IDDPM cosine), the training loss ``‖ε − ε̂‖² + L_vlb`` (the variance
learned through the variational bound with the mean detached, in bits, as IDDPM's ``MSE`` loss
type), and sampling on the DDIM striding of ``T`` with diffusers' ``DDPMScheduler``
(``variance_type="learned_range"``: the authors' ancestral ``p_sample`` loop) or
``DDIMScheduler`` (η = 0).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from diffusers.models.embeddings import TimestepEmbedding, Timesteps
from torch import nn

CUTOFF_CHANNELS = 32
"""Channels of the cut-off's embedding, concatenated to the latent's (the authors' ``index_cond_embed``)."""


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class _ResBlock(nn.Module):
    """``x + gate · MLP(LN(x)·(1 + scale) + shift)`` with (shift, scale, gate) from the condition."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 3 * width))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        shift, scale, gate = self.ada(y).chunk(3, dim=-1)
        return x + gate * self.mlp(_modulate(self.norm(x), shift, scale))


class DiffusionHead(nn.Module):
    """``(x (M, Da), t (M,), z (M, Wz), c (M,)) -> (M, 2·Da)`` (ε then v) or ``(M, Da)`` without ``learn_sigma``."""

    def __init__(self, token_dim: int, z_dim: int, width: int = 1024, depth: int = 3, learn_sigma: bool = True) -> None:
        super().__init__()
        self.token_dim = token_dim
        self.learn_sigma = learn_sigma
        inner = width + CUTOFF_CHANNELS
        self.time_proj = Timesteps(256, flip_sin_to_cos=True, downscale_freq_shift=0)  # [cos, sin], as the authors
        self.time_embed = TimestepEmbedding(256, inner)
        self.z_embed = nn.Linear(z_dim, width)
        self.cutoff_embed = nn.Linear(1, CUTOFF_CHANNELS)
        self.input_proj = nn.Linear(token_dim, inner)
        self.blocks = nn.ModuleList([_ResBlock(inner) for _ in range(depth)])
        self.final_norm = nn.LayerNorm(inner, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(inner, 2 * inner))
        self.out = nn.Linear(inner, 2 * token_dim if learn_sigma else token_dim)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.normal_(self.time_embed.linear_1.weight, std=0.02)
        nn.init.normal_(self.time_embed.linear_2.weight, std=0.02)
        for lin in [blk.ada[-1] for blk in self.blocks] + [self.final_ada[-1], self.out]:
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def embed_condition(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """``(M, Wz), (M,) -> (M, W + 32)``: the step-independent part of the condition ``y``
        (computed once per sampling iteration, not once per step)."""
        return torch.cat([self.z_embed(z), self.cutoff_embed(c.float()[:, None])], dim=-1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.denoise(x, t, self.embed_condition(z, c))

    def denoise(self, x: torch.Tensor, t: torch.Tensor, zc: torch.Tensor) -> torch.Tensor:
        """``x (M, Da)``, ``t (M,)`` or ``(1,)`` (one step for every token: embedded once and
        broadcast), ``zc (M, W + 32)`` from :meth:`embed_condition` → the head's output."""
        y = self.time_embed(self.time_proj(t).to(x.dtype)) + zc
        h = self.input_proj(x)
        for blk in self.blocks:
            h = blk(h, y)
        shift, scale = self.final_ada(y).chunk(2, dim=-1)
        return self.out(_modulate(self.final_norm(h), shift, scale))


def _normal_kl(mean1: torch.Tensor, logvar1: torch.Tensor, mean2: torch.Tensor, logvar2: torch.Tensor) -> torch.Tensor:
    """KL(N(mean1, e^logvar1) ‖ N(mean2, e^logvar2)) elementwise, in nats."""
    return 0.5 * (-1.0 + logvar2 - logvar1 + torch.exp(logvar1 - logvar2) + (mean1 - mean2) ** 2 * torch.exp(-logvar2))


def _std_normal_cdf(x: torch.Tensor) -> torch.Tensor:
    return 0.5 * (1.0 + torch.erf(x / math.sqrt(2.0)))


def _discretized_gaussian_nll(x: torch.Tensor, mean: torch.Tensor, log_scale: torch.Tensor) -> torch.Tensor:
    """−log P(x) of a Gaussian discretised into 255 bins of width 2/255 on [−1, 1], elementwise, in
    nats (IDDPM's decoder term at t = 0, which the authors keep for actions in [−1, 1])."""
    centred = x - mean
    inv_std = torch.exp(-log_scale)
    cdf_plus = _std_normal_cdf(inv_std * (centred + 1.0 / 255.0))
    cdf_min = _std_normal_cdf(inv_std * (centred - 1.0 / 255.0))
    log_cdf_plus = torch.log(cdf_plus.clamp(min=1e-12))
    log_one_minus_cdf_min = torch.log((1.0 - cdf_min).clamp(min=1e-12))
    log_delta = torch.log((cdf_plus - cdf_min).clamp(min=1e-12))
    log_probs = torch.where(x < -0.999, log_cdf_plus, torch.where(x > 0.999, log_one_minus_cdf_min, log_delta))
    return -log_probs


class TokenDiffusion:
    """The head's Gaussian diffusion over ``T`` steps (cosine schedule, ε-prediction)."""

    def __init__(self, train_steps: int = 1000, sample_steps: int = 10, sampler: str = "ancestral",
                 learn_sigma: bool = True, clip_denoised: bool = False) -> None:
        self.train_steps = train_steps
        self.sample_steps = sample_steps
        self.learn_sigma = learn_sigma
        common = dict(num_train_timesteps=train_steps, beta_schedule="squaredcos_cap_v2", clip_sample=False,
                      prediction_type="epsilon", timestep_spacing="leading", steps_offset=0)
        self.train_scheduler = DDPMScheduler(variance_type="learned_range" if learn_sigma else "fixed_small", **common)
        # clip_denoised: clamp x̂0 to [−1, 1] in each sampling step (off, as the authors and MAR)
        common = {**common, "clip_sample": bool(clip_denoised), "clip_sample_range": 1.0}
        if sampler == "ddim":
            self.sample_scheduler: Any = DDIMScheduler(set_alpha_to_one=True, **common)
        else:
            self.sample_scheduler = DDPMScheduler(variance_type="learned_range" if learn_sigma else "fixed_small", **common)
        self.sampler = sampler
        # float64 posterior terms of the T-step process for the VLB (IDDPM's q(x_{t−1} | x_t, x_0))
        ab = self.train_scheduler.alphas_cumprod.double().numpy()
        ab_prev = np.append(1.0, ab[:-1])
        betas = 1.0 - ab / ab_prev
        post_var = betas * (1.0 - ab_prev) / (1.0 - ab)
        self._tables: dict[tuple, torch.Tensor] = {}
        self._q = {
            "sqrt_ab": np.sqrt(ab), "sqrt_1mab": np.sqrt(1.0 - ab),
            "coef_x0": betas * np.sqrt(ab_prev) / (1.0 - ab),
            "coef_xt": (1.0 - ab_prev) * np.sqrt(1.0 - betas) / (1.0 - ab),
            "log_post_var": np.log(np.append(post_var[1], post_var[1:])) if train_steps > 1 else np.zeros(1),
            "log_beta": np.log(betas),
        }

    def timesteps(self) -> list[int]:
        """The sampling timesteps, noisiest first (``T = 1000``, 10 steps → 900, 800, …, 0)."""
        self.sample_scheduler.set_timesteps(self.sample_steps)
        return [int(t) for t in self.sample_scheduler.timesteps]

    def _at(self, name: str, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """``(M, 1)`` the float64 schedule term ``name`` at steps ``t``, in ``like``'s dtype and device."""
        key = (name, like.device, like.dtype)
        table = self._tables.get(key)
        if table is None:
            table = self._tables[key] = torch.as_tensor(self._q[name]).to(device=like.device, dtype=like.dtype)
        return table[t][:, None]

    def loss(self, net: Callable[..., torch.Tensor], x0: torch.Tensor, z: torch.Tensor, c: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-token loss ``(M,)``: mean over ``Da`` of ``(ε − ε̂)²``, plus the VLB term (bits) with ``learn_sigma``.

        ``x0 (M, Da)`` the clean tokens, ``z (M, Wz)``, ``c (M,)``; ``t`` and ``ε`` are drawn from ``generator``.
        """
        m, d = x0.shape
        t = torch.randint(0, self.train_steps, (m,), generator=generator, device=x0.device)
        eps = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        xt = self._at("sqrt_ab", t, x0) * x0 + self._at("sqrt_1mab", t, x0) * eps
        out = net(xt, t, z, c)
        eps_hat = out[:, :d]
        loss = ((eps - eps_hat) ** 2).mean(dim=1)
        if not self.learn_sigma:
            return loss
        v = out[:, d:]
        # the variational bound trains the variance only: the mean comes from a detached ε̂
        x0_hat = (xt - self._at("sqrt_1mab", t, x0) * eps_hat.detach()) / self._at("sqrt_ab", t, x0)
        mean_hat = self._at("coef_x0", t, x0) * x0_hat + self._at("coef_xt", t, x0) * xt
        frac = (v + 1.0) / 2.0
        log_var = frac * self._at("log_beta", t, x0) + (1.0 - frac) * self._at("log_post_var", t, x0)
        mean_true = self._at("coef_x0", t, x0) * x0 + self._at("coef_xt", t, x0) * xt
        kl = _normal_kl(mean_true, self._at("log_post_var", t, x0), mean_hat, log_var).mean(dim=1) / math.log(2.0)
        nll = _discretized_gaussian_nll(x0, mean_hat, 0.5 * log_var).mean(dim=1) / math.log(2.0)
        return loss + torch.where(t == 0, nll, kl)

    def sample(self, net: DiffusionHead, noise: torch.Tensor, z: torch.Tensor, c: torch.Tensor,
               generator: torch.Generator | None = None, steps: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Tokens ``(M, Da)`` from ``noise (M, Da)`` through the sampling timesteps (the head's x_T = ``noise``).

        ``steps``: when a list, each reverse step's result ``x_{t−1} (M, Da)`` is appended to it (the
        last one is the returned tokens); None (the default) records nothing.
        """
        sched = self.sample_scheduler
        x = noise
        zc = net.embed_condition(z, c)
        for t in self.timesteps():
            out = net.denoise(x, torch.full((1,), t, device=x.device, dtype=torch.long), zc)
            if self.sampler == "ddim" or not self.learn_sigma:
                out = out[:, :x.shape[1]]
            x = sched.step(out, t, x, generator=generator).prev_sample
            if steps is not None:
                steps.append(x)
        return x
