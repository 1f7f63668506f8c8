"""Frozen dataclass configs for policies (no torch here, so ``--help`` and web forms load fast).

Paper symbols ↔ names (see README):
    N ↔ ``horizon``, To ↔ ``n_obs_steps``, Ta ↔ ``n_action_steps``, K ↔ ``num_train_timesteps``,
    f_base ↔ ``FrequencyGuidance.f_base``, p_base ↔ ``p_base``, β ↔ ``kfc_beta``,
    f_t / ω_t ↔ ``schedule`` (``fgo_studio.schedules``).

Observation keys: a key whose name starts with ``point_cloud`` holds a point cloud of shape
``(P, 3)`` per frame (world frame, metres); every other key is low-dimensional, shape ``(D,)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from fgo_studio.errors import ConfigError

POINT_CLOUD_PREFIX = "point_cloud"


def is_point_cloud_key(key: str) -> bool:
    """True when ``key`` names a point-cloud observation (shape ``(P, 3)`` per frame)."""
    return key.startswith(POINT_CLOUD_PREFIX)


@dataclass(frozen=True)
class FrequencyGuidance:
    """Frequency Guidance Operator settings (paper §3)."""

    f_base: int = 3
    """Lowest cut-off kept by the base branch, in DCT coefficients (0 ≤ f_base ≤ horizon)."""
    p_base: float = 0.2
    """Probability of training exactly at f_base."""
    kfc_beta: float = 0.5
    """KFC decay β: 0 = no k-f coupling (f_max = N), 1 = linear bound."""
    schedule: Literal["linear", "cosine", "constant"] = "linear"
    """Sampling schedule of f_t and ω_t. 'constant' keeps f_t linear and fixes ω_t = constant_weight."""
    constant_weight: float = 1.0
    """ω used at every step when schedule='constant' (> 1 extrapolates, as in CFG)."""
    branch_mode: Literal["auto", "batched", "sequential"] = "auto"
    """How the base and fine branches run: one forward pass of batch 2B ('batched'), two passes
    ('sequential'), or 'auto' = batched on CUDA, sequential on CPU (measured faster there)."""

    def __post_init__(self) -> None:
        if self.f_base < 0:
            raise ConfigError(f"f_base must be >= 0, got {self.f_base=}")
        if not 0.0 <= self.p_base <= 1.0:
            raise ConfigError(f"p_base must be in [0, 1], got {self.p_base=}")
        if not 0.0 <= self.kfc_beta <= 1.0:
            raise ConfigError(f"kfc_beta must be in [0, 1], got {self.kfc_beta=}")
        if self.schedule not in ("linear", "cosine", "constant"):
            raise ConfigError(f"schedule must be 'linear', 'cosine' or 'constant', got {self.schedule=}")
        if self.branch_mode not in ("auto", "batched", "sequential"):
            raise ConfigError(f"branch_mode must be 'auto', 'batched' or 'sequential', got {self.branch_mode=}")


@dataclass(frozen=True)
class NoiseSchedulerConfig:
    """Diffusion noise schedule (diffusers DDIM/DDPM)."""

    kind: Literal["ddim", "ddpm"] = "ddim"
    num_train_timesteps: int = 100
    """K, the number of training diffusion steps."""
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    set_alpha_to_one: bool = True
    prediction_type: Literal["epsilon", "sample"] = "sample"

    def __post_init__(self) -> None:
        if self.kind not in ("ddim", "ddpm"):
            raise ConfigError(f"scheduler kind must be 'ddim' or 'ddpm', got {self.kind=}")
        if self.prediction_type not in ("epsilon", "sample"):
            raise ConfigError(
                f"prediction_type must be 'epsilon' or 'sample', got {self.prediction_type=}"
            )
        if self.num_train_timesteps < 1:
            raise ConfigError(f"num_train_timesteps must be >= 1, got {self.num_train_timesteps=}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ConfigError(
                "num_inference_steps must be in [1, num_train_timesteps], got "
                f"{self.num_inference_steps=} with {self.num_train_timesteps=}"
            )


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the DP3 encoder and the conditional 1-D U-Net."""

    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    """Diffusion-step embedding size (also the cut-off-frequency embedding size)."""
    pointnet_dims: tuple[int, ...] = (64, 128, 256)
    """Hidden widths of each per-cloud PointNet (3 → 64 → 128 → 256)."""
    pointnet_out_dim: int = 64
    lowdim_mlp_dims: tuple[int, ...] = (64, 64)
    """MLP over the concatenated low-dimensional keys; the last entry is its output size."""

    def __post_init__(self) -> None:
        if not self.down_dims:
            raise ConfigError(f"down_dims must not be empty, got {self.down_dims=}")
        if self.kernel_size % 2 != 1:
            raise ConfigError(f"kernel_size must be odd, got {self.kernel_size=}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ConfigError(f"every down_dim must be divisible by n_groups, got {self.down_dims=} {self.n_groups=}")


NETWORK_PRESETS: dict[str, NetworkConfig] = {
    # Paper / DP3 sizes (docs/method.md): about 259 M parameters in the U-Net.
    "paper": NetworkConfig(),
    # Trains in minutes on 2 CPU cores.
    "cpu-small": NetworkConfig(
        down_dims=(64, 128, 256),
        kernel_size=5,
        n_groups=8,
        step_embed_dim=64,
        pointnet_dims=(32, 64, 128),
        pointnet_out_dim=64,
        lowdim_mlp_dims=(64, 64),
    ),
}


@dataclass(frozen=True)
class EMAConfig:
    """Exponential moving average of the weights (DP3 / diffusers EMAModel warm-up form)."""

    enabled: bool = True
    power: float = 0.75
    max_decay: float = 0.9999


@dataclass(frozen=True)
class PolicyConfig:
    """Everything needed to rebuild a policy of any registered method (stored in every checkpoint)."""

    policy: str = "fgo"
    """Name of the method in :mod:`fgo_studio.registry` (``"dp3"``, ``"fgo"``, ...)."""
    obs_shapes: tuple[tuple[str, tuple[int, ...]], ...] = ()
    """Per-frame shape of each observation key, e.g. (("agent_pos", (9,)), ("point_cloud_frontview", (512, 3)))."""
    action_dim: int = 10
    horizon: int = 16
    """N, the action chunk length."""
    n_obs_steps: int = 2
    """To, observation frames the policy is conditioned on."""
    n_action_steps: int = 8
    """Ta, actions executed per chunk, starting at index n_obs_steps - 1."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    scheduler: NoiseSchedulerConfig = field(default_factory=NoiseSchedulerConfig)
    guidance: FrequencyGuidance = field(default_factory=FrequencyGuidance)
    """Read only by methods whose registry entry has ``uses_cutoff`` (FGO); the others ignore it
    (their cut-off is always N)."""
    ema: EMAConfig = field(default_factory=EMAConfig)

    def __post_init__(self) -> None:
        from fgo_studio.registry import get_method

        get_method(self.policy)  # ConfigError naming the registered methods
        if self.horizon < 1:
            raise ConfigError(f"horizon must be >= 1, got {self.horizon=}")
        if self.n_obs_steps < 1:
            raise ConfigError(f"n_obs_steps must be >= 1, got {self.n_obs_steps=}")
        if self.n_action_steps < 1 or self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ConfigError(
                "n_action_steps must satisfy 1 <= n_action_steps <= horizon - n_obs_steps + 1, got "
                f"{self.n_action_steps=} with {self.horizon=} and {self.n_obs_steps=}"
            )
        if self.guidance.f_base > self.horizon:
            raise ConfigError(f"f_base must be <= horizon, got {self.guidance.f_base=} > {self.horizon=}")
        if self.action_dim < 1:
            raise ConfigError(f"action_dim must be >= 1, got {self.action_dim=}")
        if not self.obs_shapes:
            raise ConfigError("obs_shapes must name at least one observation key, got ()")
        for key, shape in self.obs_shapes:
            if is_point_cloud_key(key):
                if len(shape) != 2 or shape[1] != 3 or shape[0] < 1:
                    raise ConfigError(f"point-cloud key {key!r} must have shape (P, 3), got {shape}")
            elif len(shape) != 1 or shape[0] < 1:
                raise ConfigError(f"low-dimensional key {key!r} must have shape (D,), got {shape}")
        # Keep the U-Net's temporal down-sampling valid: horizon divisible by 2**(levels-1).
        levels = len(self.network.down_dims) - 1
        if levels > 0 and self.horizon % (2**levels):
            raise ConfigError(
                f"horizon must be divisible by 2**(len(down_dims)-1) = {2**levels}, got {self.horizon=}"
            )

    @property
    def obs_shape_dict(self) -> dict[str, tuple[int, ...]]:
        return {k: tuple(s) for k, s in self.obs_shapes}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "PolicyConfig":
        """Inverse of :meth:`to_dict`; raises ``ConfigError`` naming an unknown or bad field."""
        try:
            d = dict(d)
            net = NetworkConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("network", {}).items()})
            sched = NoiseSchedulerConfig(**d.pop("scheduler", {}))
            guid = FrequencyGuidance(**d.pop("guidance", {}))
            ema = EMAConfig(**d.pop("ema", {}))
            obs = tuple((str(k), tuple(int(x) for x in s)) for k, s in d.pop("obs_shapes", ()))
            return PolicyConfig(network=net, scheduler=sched, guidance=guid, ema=ema, obs_shapes=obs, **d)
        except TypeError as e:
            raise ConfigError(f"policy config does not match PolicyConfig's fields: {e}") from e


def make_policy_config(
    policy: str,
    obs_shapes: dict[str, tuple[int, ...]],
    action_dim: int,
    preset: str = "cpu-small",
    **overrides: Any,
) -> PolicyConfig:
    """Build a :class:`PolicyConfig` from a network preset name ('paper' or 'cpu-small')."""
    if preset not in NETWORK_PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; available: {sorted(NETWORK_PRESETS)}")
    return PolicyConfig(
        policy=policy,
        obs_shapes=tuple((k, tuple(s)) for k, s in obs_shapes.items()),
        action_dim=action_dim,
        network=NETWORK_PRESETS[preset],
        **overrides,
    )
