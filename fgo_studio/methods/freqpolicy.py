"""FreqPolicy's own settings (Zhong, Liu et al. 2025; the authors' re-implementation in HenryWJL/fgo).

Torch-free, so ``--help`` and the studio's forms load fast. FreqPolicy builds an action chunk
autoregressively over DCT cut-offs: a masked transformer (MAE encoder + decoder over the chunk's
time steps as tokens) gives one latent ``z`` per token, and a per-token MLP diffusion head samples
the tokens, iteration ``s`` at cut-off ``core[s]`` (docs/methods/freqpolicy.md).

Symbols ↔ names: the cut-off ladder ``core`` ↔ :meth:`FreqPolicySettings.ladder`, iterations
``S`` ↔ ``num_iter``, the masking-ratio law ``TN(μ, σ; [r_min, 1])`` ↔ ``mask_ratio_mean``,
``mask_ratio_std``, ``mask_ratio_min``, the head's diffusion ``T`` ↔ ``head_train_steps``, its
sampling steps ↔ ``head_sample_steps``, the loss weight ``2 − sin(π/2·(b + 1)/N)`` ↔
``use_loss_weight``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from fgo_studio.errors import ConfigError
from fgo_studio.methods.checks import check_divisible, check_positive_ints, check_preset

if TYPE_CHECKING:
    from fgo_studio.config import PolicyConfig

PRESETS = ("cpu-small", "paper")

LADDER_SECOND_RUNG = 5
"""The authors' smallest second cut-off: a ladder whose ``core[1]`` falls below it is respaced
from 5 (``mae.py``); for N = 16, S = 4 the even ladder [0, 5, 10, 16] already satisfies it."""


def default_ladder(horizon: int, num_iter: int) -> tuple[int, ...]:
    """The authors' cut-off ladder ``core`` for ``horizon`` tokens and ``num_iter`` iterations.

    ``core[i] = ⌊i·N/(S − 1)⌋``; when ``core[1] < 5`` the rungs after 0 are respaced evenly from 5
    to N. One iteration: ``(0,)``. N = 16, S = 4 → ``(0, 5, 10, 16)``.
    """
    if num_iter < 1:
        raise ConfigError(f"num_iter must be >= 1, got {num_iter=}")
    if num_iter == 1:
        return (0,)
    core = [int(i * horizon / (num_iter - 1)) for i in range(num_iter)]
    if core[1] < LADDER_SECOND_RUNG:
        remain = num_iter - 2
        if remain > 0:
            step = (horizon - LADDER_SECOND_RUNG) / remain
            core = [0, LADDER_SECOND_RUNG] + [int(LADDER_SECOND_RUNG + step * i) for i in range(1, remain + 1)]
        else:
            core = [0, horizon]
    return tuple(core)


def masked_counts(horizon: int, num_iter: int) -> tuple[int, ...]:
    """Tokens still masked after each iteration ``s``: ``⌊N · cos(π/2 · (s + 1)/S)⌋``.

    N = 16, S = 4 → ``(14, 11, 6, 0)``; the last is always 0 (every token is filled).
    """
    counts = [int(math.floor(horizon * math.cos(math.pi / 2.0 * (s + 1) / num_iter))) for s in range(num_iter)]
    counts[-1] = 0  # cos(π/2) is 6e-17 in floating point, which floors to 0 anyway
    return tuple(max(0, c) for c in counts)


@dataclass(frozen=True)
class FreqPolicySettings:
    """FreqPolicy's sizes and schedules. Defaults are the authors' (``fgo/config/freq_policy.yaml``)."""

    mae_width: int = 512
    """Width of the MAE encoder and decoder tokens (the authors use 512 for both)."""
    mae_heads: int = 8
    """Attention heads of every transformer block (head size ``mae_width / mae_heads`` = 64)."""
    encoder_depth: int = 4
    """Transformer blocks of the MAE encoder (self-attention, cross-attention to the buffer, GEGLU)."""
    decoder_depth: int = 4
    """Transformer blocks of the MAE decoder."""
    head_width: int = 1024
    """Width of the per-token MLP diffusion head (plus 32 channels for the cut-off, as the authors)."""
    head_depth: int = 3
    """Residual adaLN blocks of the diffusion head."""
    head_train_steps: int = 1000
    """T of the head's cosine-schedule Gaussian diffusion."""
    head_sample_steps: int = 10
    """Reverse steps of the head per iteration, on the DDIM striding of the T steps (``ddim10``)."""
    head_sampler: Literal["ancestral", "ddim"] = "ancestral"
    """'ancestral': the authors' sampler (ancestral steps with the learned variance on the DDIM
    striding, diffusers' DDPMScheduler 'learned_range'); 'ddim': deterministic DDIM (η = 0)."""
    learn_sigma: bool = True
    """Head predicts the variance too (IDDPM 'learned range', trained by the VLB term)."""
    num_iter: int = 4
    """S, sampling iterations (cut-off rungs)."""
    core: tuple[int, ...] = ()
    """Cut-off ladder, one rung per iteration, ascending from 0..N; () = the authors' rule
    (:func:`default_ladder`: [0, 5, 10, 16] for N = 16, S = 4)."""
    mask_ratio_min: float = 0.7
    """Lower end of the training masking ratio's truncated normal (upper end 1.0)."""
    mask_ratio_mean: float = 1.0
    """Centre of the training masking ratio's normal."""
    mask_ratio_std: float = 0.25
    """Standard deviation of the training masking ratio's normal."""
    use_loss_weight: bool = False
    """Weight token b's loss by ``2 − sin(π/2·(b + 1)/N)`` (the FreqPolicy paper's code); the
    authors of FGO switch it off (``use_loss_weight: false``), so off by default."""
    clip_denoised: bool = False
    """Clamp the head's predicted clean token ``x̂0`` to ``[−1, 1]`` at every reverse step (IDDPM's
    ``clip_denoised``, diffusers' ``clip_sample``). Off, as the authors (``clip_denoised=False``
    in ``DiffusionLoss.sample``, and MAR's ``DiffLoss``): an untrained head's chunks then leave [−1, 1]."""

    def __post_init__(self) -> None:
        check_positive_ints("freqpolicy", {name: getattr(self, name) for name in (
            "mae_width", "mae_heads", "encoder_depth", "decoder_depth", "head_width", "head_depth",
            "head_train_steps", "head_sample_steps", "num_iter")})
        check_divisible("freqpolicy", "mae_width", self.mae_width, "mae_heads", self.mae_heads)
        if self.head_sample_steps > self.head_train_steps:
            raise ConfigError(f"head_sample_steps must be <= head_train_steps, got {self.head_sample_steps=} "
                              f"> {self.head_train_steps=}")
        if self.head_sampler not in ("ancestral", "ddim"):
            raise ConfigError(f"head_sampler must be 'ancestral' or 'ddim', got {self.head_sampler=}")
        if not 0.0 <= self.mask_ratio_min < 1.0:
            raise ConfigError(f"mask_ratio_min must be in [0, 1), got {self.mask_ratio_min=}")
        if not self.mask_ratio_std > 0.0:
            raise ConfigError(f"mask_ratio_std must be > 0, got {self.mask_ratio_std=}")
        if self.core and len(self.core) != self.num_iter:
            raise ConfigError(f"core must have num_iter = {self.num_iter} rungs, got {self.core=}")
        if self.core and (self.core[0] != 0 or any(b < a for a, b in zip(self.core, self.core[1:]))):
            raise ConfigError(f"core must start at 0 and never decrease, got {self.core=}")

    @classmethod
    def for_preset(cls, preset: str) -> "FreqPolicySettings":
        """'paper': the authors' sizes; 'cpu-small': a small MAE (width 128, 2 + 2 blocks) and head
        (width 256, 2 blocks) whose training step costs about DP3 cpu-small's on one CPU thread
        (measured in docs/methods/freqpolicy.md); schedules are the authors' in both."""
        check_preset("freqpolicy", preset, PRESETS)
        if preset == "paper":
            return cls()
        return cls(mae_width=128, mae_heads=2, encoder_depth=2, decoder_depth=2, head_width=256, head_depth=2)

    def ladder(self, horizon: int) -> tuple[int, ...]:
        """The cut-off ``core[s]`` of each iteration for a chunk of ``horizon`` tokens."""
        return tuple(self.core) if self.core else default_ladder(horizon, self.num_iter)

    def masked_counts(self, horizon: int) -> tuple[int, ...]:
        """Tokens still masked after each iteration (:func:`masked_counts`)."""
        return masked_counts(horizon, self.num_iter)

    def validate(self, cfg: "PolicyConfig") -> None:
        """Cross-field check: every cut-off of the ladder fits in the chunk (``core[s] ≤ N``)."""
        core = self.ladder(cfg.horizon)
        if core[-1] > cfg.horizon:
            raise ConfigError(f"every cut-off of core must be <= horizon = {cfg.horizon}, got {core}")
