"""Training configuration (no torch here, so ``--help`` and the studio's forms load fast)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from fgo_studio.errors import ConfigError
from fgo_studio.registry import DEFAULT_METHOD


def registered_methods() -> Any:
    """``Literal[<every registered method>]`` for tyro. The annotation below is a string (``from
    __future__ import annotations``) that tyro evaluates at each parse, so a method registered
    before a command runs (``fgo_studio.registry.register_method``) is one of ``--policy``'s choices."""
    from fgo_studio.registry import method_names

    return Literal[method_names()]


@dataclass(frozen=True)
class TrainConfig:
    """Train a policy of any registered method on a dataset; writes a run folder (docs/interfaces.md)."""

    dataset: str = ""
    """Path of the zarr dataset (made by 'fgo-studio generate')."""
    out: str = "runs/train"
    """Run folder: config.json, checkpoints/, events.jsonl, eval/."""
    policy: registered_methods() = DEFAULT_METHOD
    """Method to train (fgo_studio.registry)."""
    preset: Literal["cpu-small", "paper"] = "cpu-small"
    """Network size preset (fgo_studio.config.NETWORK_PRESETS)."""
    obs: Literal["auto", "lowdim", "pointcloud"] = "auto"
    """auto: pointcloud when the dataset has point_cloud* keys (that is DP3), else lowdim; lowdim: agent_pos +
    object_state (fast on a CPU); pointcloud: agent_pos + every point_cloud* key."""
    steps: int = 2000
    """Optimiser steps in total (a resumed run continues up to this step)."""
    batch_size: int = 64
    """Samples per optimiser step and per process (DDP multiplies it by the world size)."""
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup_steps: int | None = None
    """LR warm-up steps of the cosine schedule; None = min(500, steps // 10)."""
    grad_clip: float | None = None
    """Clip the gradient norm to this value; None = no clipping."""
    seed: int = 0
    """Seeds the weights, the data order (a function of (seed, epoch)) and the diffusion noise."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = None
    """torch CPU threads (None = a fair share of the cores beside the other fgo-studio processes, re-checked
    during the run; fgo_studio.cpu)."""
    val_ratio: float = 0.1
    """Fraction of episodes held out for the validation loss."""
    val_every: int = 200
    """Steps between validation losses (0 = never)."""
    val_batches: int = 4
    """Validation batches per validation (fixed noise seed, EMA weights)."""
    ckpt_every: int = 500
    """Steps between step_XXXXXXX.pt checkpoints (latest.pt is updated with each)."""
    keep_checkpoints: int = 0
    """step_XXXXXXX.pt files kept, the newest ones (the files latest.pt and best.pt name are always kept;
    older ones are deleted after each checkpoint; trainers.train.retention); 0 = keep all."""
    log_every: int = 10
    """Steps between 'train' events."""
    eval_every: int = 0
    """Steps between simulator evaluations of the EMA policy during training (0 = never)."""
    eval_episodes: int = 5
    """Episodes per in-training evaluation (seeds 10_000 + i, disjoint from 'fgo-studio eval' defaults)."""
    eval_max_steps: int | None = None
    """Cap on control steps per in-training evaluation episode (default: the task's length)."""
    resume: bool = False
    """Continue from OUT/checkpoints/latest.pt (model, EMA, optimiser, LR, RNG, step)."""
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    down_dims: tuple[int, ...] | None = None
    """Override the preset's U-Net widths (tests use tiny ones)."""
    num_inference_steps: int | None = None
    """Override the number of DDIM inference steps (default 10)."""
    obs_keys: tuple[str, ...] | None = None
    """Explicit observation keys (overrides --obs)."""
    settings: tuple[str, ...] = ()
    """The method's own settings as NAME=VALUE pairs (fgo_studio.methods; e.g. guidance_weight=1.5). Unknown names
    are refused with the method's list."""
    f_base: int | None = None
    """FGO: override the base cut-off f_base in DCT coefficients (default 3; 0 <= f_base <= horizon)."""
    p_base: float | None = None
    """FGO: override p_base, the probability of training exactly at f_base (default 0.2; in [0, 1])."""
    kfc_beta: float | None = None
    """FGO: override the KFC decay β (default 0.5; 0 = no k-f coupling, 1 = linear bound)."""
    guidance_schedule: Literal["linear", "cosine", "constant"] | None = None
    """FGO: override the sampling schedule of f_t and ω_t (default linear)."""

    def guidance_overrides(self) -> dict:
        """The FGO shorthand flags given (``--f-base`` ...), as settings fields (``{}`` when none)."""
        d = {"f_base": self.f_base, "p_base": self.p_base, "kfc_beta": self.kfc_beta, "schedule": self.guidance_schedule}
        return {k: v for k, v in d.items() if v is not None}

    def method_settings(self) -> Any:
        """The method's settings: its defaults for the preset, then the shorthand flags its settings
        have (the FGO flags are ignored by a method without those fields, as before), then ``--settings``."""
        from fgo_studio.methods import default_settings, parse_settings

        base = default_settings(self.policy, self.preset)
        names = {f.name for f in dataclasses.fields(base)}
        short = {k: v for k, v in self.guidance_overrides().items() if k in names}
        if short:
            base = dataclasses.replace(base, **short)
        return parse_settings(self.policy, self.settings, base=base)

    def __post_init__(self) -> None:
        from fgo_studio.methods import settings_class
        from fgo_studio.methods.fgo import FrequencyGuidance
        from fgo_studio.registry import get_method

        get_method(self.policy)  # ConfigError naming the registered methods
        object.__setattr__(self, "settings", tuple(str(s) for s in self.settings))
        if settings_class(self.policy) is FrequencyGuidance or self.guidance_overrides():
            FrequencyGuidance(**self.guidance_overrides())  # the shorthand flags' own range checks and messages
        st = self.method_settings()  # ConfigError for an unknown or bad --settings pair
        if getattr(st, "f_base", None) is not None and st.f_base > self.horizon:
            raise ConfigError(f"f_base must be <= horizon, got {st.f_base=} > {self.horizon=}")
        if self.steps < 1:
            raise ConfigError(f"steps must be >= 1, got {self.steps=}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size=}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr=}")
        if self.warmup_steps is not None and self.warmup_steps < 0:
            raise ConfigError(f"warmup_steps must be >= 0 or None, got {self.warmup_steps=}")
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise ConfigError(f"grad_clip must be > 0 or None, got {self.grad_clip=}")
        for name in ("val_every", "ckpt_every", "log_every", "val_batches", "eval_every", "eval_episodes", "keep_checkpoints"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.obs not in ("auto", "lowdim", "pointcloud"):
            raise ConfigError(f"obs must be 'auto', 'lowdim' or 'pointcloud', got {self.obs=}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device must be 'auto', 'cpu' or 'cuda', got {self.device=}")

    @property
    def effective_warmup(self) -> int:
        return min(500, self.steps // 10) if self.warmup_steps is None else self.warmup_steps

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "TrainConfig":
        from fgo_studio.config import dataclass_from_dict

        return dataclass_from_dict(TrainConfig, d, "training config fields")
