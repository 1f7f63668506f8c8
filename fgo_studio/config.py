"""Frozen dataclass configs for policies (no torch here, so ``--help`` and web forms load fast).

Paper symbols ↔ names (see README):
    N ↔ ``horizon``, To ↔ ``n_obs_steps``, Ta ↔ ``n_action_steps``, K ↔ ``num_train_timesteps``,
    and FGO's own symbols (f_base, p_base, β, f_t / ω_t) ↔ ``FrequencyGuidance`` in
    :mod:`fgo_studio.methods.fgo`, held in ``PolicyConfig.settings`` (each method's own settings
    live in :mod:`fgo_studio.methods`).

Observation keys: a key whose name starts with ``point_cloud`` holds a point cloud of shape
``(P, 3)`` per frame (world frame, metres); every other key is low-dimensional, shape ``(D,)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from fgo_studio.errors import ConfigError
from fgo_studio.methods.fgo import FrequencyGuidance  # noqa: F401  (re-exported: its historical home)
from fgo_studio.registry import DEFAULT_METHOD

POINT_CLOUD_PREFIX = "point_cloud"


def dataclass_from_dict(cls: type, d: dict[str, Any], what: str) -> Any:
    """``cls(**d)`` with JSON lists as tuples; a key that is not a field of ``cls`` raises
    ``ConfigError`` naming ``what``, the unknown keys and the known ones (configs read back from JSON)."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise ConfigError(f"unknown {what} {unknown}; known: {sorted(names)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def is_point_cloud_key(key: str) -> bool:
    """True when ``key`` names a point-cloud observation (shape ``(P, 3)`` per frame)."""
    return key.startswith(POINT_CLOUD_PREFIX)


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

    policy: str = DEFAULT_METHOD
    """Name of the method in :mod:`fgo_studio.registry`."""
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
    ema: EMAConfig = field(default_factory=EMAConfig)
    settings: Any = None
    """The method's own settings, an instance of its registry entry's settings class
    (:mod:`fgo_studio.methods`; FGO: ``FrequencyGuidance``); None = that class's defaults."""

    def __post_init__(self) -> None:
        from fgo_studio.methods import settings_class
        from fgo_studio.registry import get_method

        get_method(self.policy)  # ConfigError naming the registered methods
        cls = settings_class(self.policy)
        if self.settings is None:
            object.__setattr__(self, "settings", cls())
        elif not isinstance(self.settings, cls):
            raise ConfigError(
                f"settings of method {self.policy!r} must be a {cls.__name__}, got {type(self.settings).__name__}")
        if self.horizon < 1:
            raise ConfigError(f"horizon must be >= 1, got {self.horizon=}")
        if self.n_obs_steps < 1:
            raise ConfigError(f"n_obs_steps must be >= 1, got {self.n_obs_steps=}")
        if self.n_action_steps < 1 or self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ConfigError(
                "n_action_steps must satisfy 1 <= n_action_steps <= horizon - n_obs_steps + 1, got "
                f"{self.n_action_steps=} with {self.horizon=} and {self.n_obs_steps=}"
            )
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
        if hasattr(self.settings, "validate"):
            self.settings.validate(self)

    def with_method(self, policy: str, settings: Any = None, preset: str = "cpu-small") -> "PolicyConfig":
        """A copy for method ``policy`` (same shapes, sizes and scheduler) with ``settings``
        (default: the method's settings for ``preset``)."""
        from fgo_studio.methods import default_settings

        return dataclasses.replace(self, policy=policy, settings=settings if settings is not None else default_settings(policy, preset))

    @property
    def obs_shape_dict(self) -> dict[str, tuple[int, ...]]:
        return {k: tuple(s) for k, s in self.obs_shapes}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists); the method's settings under ``"settings"``."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "PolicyConfig":
        """Inverse of :meth:`to_dict`; raises ``ConfigError`` naming an unknown or bad field."""
        try:
            from fgo_studio.methods import settings_class, settings_from_dict
            from fgo_studio.registry import get_method

            d = dict(d)
            net = NetworkConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("network", {}).items()})
            sched = NoiseSchedulerConfig(**d.pop("scheduler", {}))
            ema = EMAConfig(**d.pop("ema", {}))
            obs = tuple((str(k), tuple(int(x) for x in s)) for k, s in d.pop("obs_shapes", ()))
            method = d.get("policy", DEFAULT_METHOD)
            get_method(method)
            raw = d.pop("settings", None)
            legacy = d.pop("guidance", None)
            if raw is None and legacy is not None:
                # Checkpoints written before per-method settings kept FGO's FrequencyGuidance in a
                # shared "guidance" field for every method; it becomes the settings of a method
                # whose settings class has those fields, and is dropped for the others (DP3).
                fields = {f.name for f in dataclasses.fields(settings_class(method))}
                raw = {k: v for k, v in legacy.items() if k in fields} if set(legacy) <= fields else {}
            settings = settings_from_dict(method, raw)
            return PolicyConfig(network=net, scheduler=sched, ema=ema, obs_shapes=obs, settings=settings, **d)
        except TypeError as e:
            raise ConfigError(f"policy config does not match PolicyConfig's fields: {e}") from e


def make_policy_config(
    policy: str,
    obs_shapes: dict[str, tuple[int, ...]],
    action_dim: int,
    preset: str = "cpu-small",
    **overrides: Any,
) -> PolicyConfig:
    """Build a :class:`PolicyConfig` from a network preset name ('paper' or 'cpu-small').

    The method's settings default to its values for ``preset``
    (:func:`fgo_studio.methods.default_settings`); pass ``settings=`` to set them.
    """
    from fgo_studio.methods import default_settings

    if preset not in NETWORK_PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; available: {sorted(NETWORK_PRESETS)}")
    if overrides.get("settings") is None:
        overrides["settings"] = default_settings(policy, preset)
    return PolicyConfig(
        policy=policy,
        obs_shapes=tuple((k, tuple(s)) for k, s in obs_shapes.items()),
        action_dim=action_dim,
        network=NETWORK_PRESETS[preset],
        **overrides,
    )
