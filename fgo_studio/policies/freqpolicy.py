"""FreqPolicy: an action chunk built autoregressively from low to high DCT cut-offs.

Training (per sample): a cut-off ``c ~ U{0..N}``; the chunk low-passed to ``L_c(A)``; its tokens
masked with a ratio ``r ~ TN(1.0, 0.25²)`` on ``[0.7, 1.0]`` (``⌈N·r⌉`` tokens, one ratio per
batch, a random order per sample); the MAE gives ``z`` per token from the unmasked low-passed
tokens, the observation features and ``c``; the diffusion head learns the **full-band** token
``A[n]`` from ``z[n]`` and ``c`` at every token (``‖ε − ε̂‖² + L_vlb``).

Sampling: ``S`` iterations over the ladder ``core`` (``[0, 5, 10, 16]``). Iteration ``s``
conditions on ``c = core[s]`` and the tokens known so far, samples every token with the head,
low-passes the sampled chunk to ``core[s + 1]`` and keeps it at the tokens that are no longer
masked (``N − ⌊N·cos(π/2·(s + 1)/S)⌋`` of them, in a random order drawn once per call); the last
iteration keeps the head's chunk itself. Shapes as :mod:`fgo_studio.policies.base`.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.errors import ObservationError
from fgo_studio.frequency import low_pass
from fgo_studio.networks.diffusion_head import DiffusionHead, TokenDiffusion
from fgo_studio.networks.freq_mae import FreqMAE
from fgo_studio.policies.base import DiffusionPolicy, PolicyOutput, to_numpy
from fgo_studio.trace import DenoiseStep, DenoiseTrace


class FreqPolicyNet(nn.Module):
    """The MAE and the per-token head together (stored as the policy's ``unet``, so
    ``n_parameters('unet')`` and the benches count both)."""

    def __init__(self, cfg: PolicyConfig, obs_dim: int) -> None:
        super().__init__()
        s = cfg.settings
        self.mae = FreqMAE(cfg.action_dim, cfg.horizon, obs_dim, cfg.n_obs_steps, width=s.mae_width,
                           heads=s.mae_heads, encoder_depth=s.encoder_depth, decoder_depth=s.decoder_depth)
        self.head = DiffusionHead(cfg.action_dim, s.mae_width, width=s.head_width, depth=s.head_depth,
                                  learn_sigma=s.learn_sigma)


def truncated_normal(n: int, mean: float, std: float, low: float, high: float,
                     generator: torch.Generator | None = None, device: Any = None) -> torch.Tensor:
    """``n`` draws of ``N(mean, std²)`` truncated to ``[low, high]`` by the inverse CDF of a uniform
    draw from ``generator`` (``scipy.stats.truncnorm`` in the authors' code, without a seed)."""
    u = torch.rand(n, generator=generator, device=device, dtype=torch.float64)
    a = torch.special.ndtr(torch.tensor((low - mean) / std, dtype=torch.float64, device=device))
    b = torch.special.ndtr(torch.tensor((high - mean) / std, dtype=torch.float64, device=device))
    return (mean + std * torch.special.ndtri(a + u * (b - a))).clamp(low, high)


def order_mask(orders: torch.Tensor, n_masked: int) -> torch.Tensor:
    """``(B, N)`` bool, True at the first ``n_masked`` positions of each row's order ``(B, N)``."""
    mask = torch.zeros(orders.shape, dtype=torch.bool, device=orders.device)
    return mask.scatter(1, orders[:, :n_masked], True) if n_masked > 0 else mask


class FreqPolicy(DiffusionPolicy):
    """FreqPolicy on the DP3 observation encoder (``cfg.settings``: :class:`FreqPolicySettings`)."""

    uses_cutoff = False  # FreqPolicy's cut-off is its own ladder, not FGO's f_t (registry: uses_cutoff=False)
    record_head_steps = True
    """With ``trace=True``, also record the head's reverse steps inside each iteration
    (``extras["head_steps"]``, ``extras["head_timesteps"]``); set False for a lighter trace."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__(cfg)
        s = cfg.settings
        self.diffusion = TokenDiffusion(s.head_train_steps, s.head_sample_steps, s.head_sampler, s.learn_sigma,
                                        s.clip_denoised)
        self.core = s.ladder(cfg.horizon)
        self.n_masked = s.masked_counts(cfg.horizon)

    def build_noise_network(self, cfg: PolicyConfig, global_cond_dim: int) -> nn.Module:
        return FreqPolicyNet(cfg, global_cond_dim // cfg.n_obs_steps)

    def _obs_tokens(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """``{key: (B, To, *shape)}`` → ``(B, To, F)`` observation features (the buffer's first To tokens)."""
        cond = self.encode_obs(obs)
        return cond.reshape(cond.shape[0], self.cfg.n_obs_steps, -1)

    # ---------------------------------------------------------------- training
    def loss_weight(self) -> torch.Tensor:
        """``(N,)`` per-token weight ``2 − sin(π/2·(b + 1)/N)`` (only with ``use_loss_weight``)."""
        n = self.cfg.horizon
        return torch.tensor([2.0 - math.sin(math.pi / 2.0 * (b + 1) / n) for b in range(n)], device=self.device)

    def training_draws(self, b: int, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Cut-offs ``c (B,)`` ~ U{0..N} and the token mask ``(B, N)`` (True = masked) of one batch."""
        n, s = self.cfg.horizon, self.cfg.settings
        c = torch.randint(0, n + 1, (b,), generator=generator, device=self.device)
        ratio = truncated_normal(1, s.mask_ratio_mean, s.mask_ratio_std, s.mask_ratio_min, 1.0, generator, self.device)
        n_masked = int(math.ceil(n * float(ratio[0])))
        orders = torch.argsort(torch.rand(b, n, generator=generator, device=self.device), dim=1)
        return c, order_mask(orders, n_masked)

    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """Head loss of a batch in raw units (``{"obs": {key: (B, To, *shape)}, "action": (B, N, Da)}``),
        averaged over the batch's ``B·N`` tokens; ``c``, the mask, ``t`` and ``ε`` come from ``generator``."""
        if "obs" not in batch or "action" not in batch:
            raise ObservationError(f"batch must have keys 'obs' and 'action', got {sorted(batch)}")
        obs = self._obs_tokens(batch["obs"])
        b = obs.shape[0]
        obs = self._training_condition(obs.reshape(b, -1), generator).reshape(obs.shape)
        action = torch.as_tensor(batch["action"], device=self.device).float()
        want = (b, self.cfg.horizon, self.cfg.action_dim)
        if tuple(action.shape) != want:
            raise ObservationError(f"batch 'action' must have shape {want}, got {tuple(action.shape)}")
        x0 = self.normalizer.normalize("action", action)
        c, mask = self.training_draws(b, generator)
        z = self.unet.mae(low_pass(x0, c), obs, c, mask)
        n, d = self.cfg.horizon, self.cfg.action_dim
        per_token = self.diffusion.loss(self.unet.head, x0.reshape(b * n, d), z.reshape(b * n, -1),
                                        c.repeat_interleave(n), generator)
        if self.cfg.settings.use_loss_weight:
            per_token = per_token * self.loss_weight().repeat(b)
        return per_token.mean()

    # ---------------------------------------------------------------- sampling
    @torch.no_grad()
    def predict_action(
        self,
        obs: Mapping[str, Any],
        generator: torch.Generator | None = None,
        trace: bool = False,
        initial_noise: torch.Tensor | None = None,
    ) -> PolicyOutput:
        """Sample an action chunk through the cut-off ladder.

        Args:
            obs: ``{key: (B, To, *shape)}`` raw units.
            generator: torch RNG; its first draw is ``x_T`` (the head's start at iteration 0, as
                DP3's initial noise), then the token order, then the head's starts and step noise.
            trace: also return a :class:`DenoiseTrace`, one step per iteration (does not change the
                result). Each step's ``extras``: ``masked``/``filled`` ``(N,)`` bool (the tokens masked
                on entry / fixed by this iteration) and, with :attr:`record_head_steps`,
                ``head_steps (S_head, N, Da)``, the head's ``x_{t−1}`` after each of its reverse steps at
                every token of batch row 0 (the last is the step's ``output``; the low-pass that hands
                the chunk on reads all N), and ``head_timesteps (S_head,)``, each step's ``t``.
            initial_noise: optional ``(B, N, Da)`` head start of iteration 0 instead of a draw.
        """
        obs_t = self._obs_tokens(obs)
        b, n, d = obs_t.shape[0], self.cfg.horizon, self.cfg.action_dim
        shape = (b, n, d)
        x_T = self._initial_noise(b, generator, initial_noise)
        orders = torch.argsort(torch.rand(b, n, generator=generator, device=self.device), dim=1)
        record = DenoiseTrace(self.cfg.policy, n, self.display_f_base, to_numpy(x_T).copy(),
                              branch_labels=self.branch_labels) if trace else None
        tokens = torch.zeros(shape, device=self.device)
        mask = torch.ones(b, n, dtype=torch.bool, device=self.device)
        head_steps = record is not None and self.record_head_steps
        with self._sample_lock:  # the head's scheduler keeps its timesteps
            for s, c_s in enumerate(self.core):
                c = torch.full((b,), c_s, device=self.device, dtype=torch.long)
                z = self.unet.mae(tokens, obs_t, c, mask)
                noise = x_T if s == 0 else torch.randn(shape, generator=generator, device=self.device)
                inner: list[torch.Tensor] | None = [] if head_steps else None
                sampled = self.diffusion.sample(self.unet.head, noise.reshape(b * n, d), z.reshape(b * n, -1),
                                                c.repeat_interleave(n), generator, steps=inner).reshape(shape)
                handed = low_pass(sampled, self.core[s + 1]) if s + 1 < len(self.core) else sampled
                mask_next = order_mask(orders, self.n_masked[s])
                nxt = torch.where(mask_next[..., None], torch.zeros_like(handed), handed)
                if record is not None:
                    x, out = to_numpy(tokens), to_numpy(sampled)
                    extras = {"masked": to_numpy(mask[0]).copy(), "filled": to_numpy(mask[0] & ~mask_next[0]).copy()}
                    if inner:  # batch row 0: the first N of the head's B·N tokens
                        extras["head_steps"] = to_numpy(torch.stack([x_j[:n] for x_j in inner]))
                        extras["head_timesteps"] = np.asarray(self.diffusion.timesteps()[:len(inner)], np.int64)
                    record.steps.append(DenoiseStep(
                        index=s, timestep=s, cutoff=int(c_s), weight=1.0, sample=x, sample_base=x, sample_fine=x,
                        output_base=out, output_fine=out, output=out, pred_original=to_numpy(handed),
                        evaluated=("fine",), extras=extras))
                tokens, mask = nxt, mask_next
        chunk = self.normalizer.unnormalize("action", tokens)
        if record is not None:
            object.__setattr__(record, "final_normalized", to_numpy(tokens))
            object.__setattr__(record, "final_action", to_numpy(chunk))
        start = self.cfg.n_obs_steps - 1
        return PolicyOutput(action=chunk[:, start:start + self.cfg.n_action_steps], action_pred=chunk, trace=record)
