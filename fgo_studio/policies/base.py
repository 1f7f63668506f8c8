"""Shared machinery of DP3 and FGO: encoder, U-Net, normaliser, noise scheduler, sampling loop.

Shapes: ``B`` batch, ``To`` = ``n_obs_steps``, ``N`` = ``horizon``, ``Ta`` = ``n_action_steps``,
``Da`` = ``action_dim``. Observations are ``{key: (B, To, *shape)}``; action chunks are
``(B, N, Da)`` in action units outside the policy and in ``[−1, 1]`` inside.

Subclasses define one thing: :meth:`DiffusionPolicy._denoise_output`, the network output used
at a reverse step (one branch for DP3, the blended base/fine branches for FGO), and how the
training target is filtered (:meth:`DiffusionPolicy._training_cutoff`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from fgo_studio.config import PolicyConfig
from fgo_studio.errors import ObservationError
from fgo_studio.frequency import low_pass
from fgo_studio.networks import ConditionalUnet1D, DP3Encoder
from fgo_studio.networks.conditional_unet1d import batch_folded_conv
from fgo_studio.normalizer import Normalizer
from fgo_studio.trace import DenoiseStep, DenoiseTrace


@dataclass
class PolicyOutput:
    """What :meth:`DiffusionPolicy.predict_action` returns."""

    action: torch.Tensor
    """(B, Ta, Da) the executed steps, action units: chunk[:, To-1 : To-1+Ta]."""
    action_pred: torch.Tensor
    """(B, N, Da) the whole predicted chunk, action units."""
    trace: DenoiseTrace | None = None


def make_scheduler(cfg: PolicyConfig) -> Any:
    """A fresh diffusers DDIM or DDPM scheduler built from ``cfg.scheduler``."""
    from diffusers import DDIMScheduler, DDPMScheduler

    s = cfg.scheduler
    common = dict(
        num_train_timesteps=s.num_train_timesteps,
        beta_schedule=s.beta_schedule,
        clip_sample=s.clip_sample,
        prediction_type=s.prediction_type,
    )
    if s.kind == "ddim":
        return DDIMScheduler(set_alpha_to_one=s.set_alpha_to_one, steps_offset=0, **common)
    return DDPMScheduler(variance_type="fixed_small", **common)


@dataclass
class _Branch:
    """One model evaluation at a reverse step: its input, cut-off and output."""

    sample: torch.Tensor
    cutoff: int
    output: torch.Tensor | None = None


class DiffusionPolicy(nn.Module):
    """Base of :class:`DP3Policy` and :class:`FGOPolicy`."""

    uses_cutoff: bool = False
    FOLDED_CONV = True
    """On a CPU, sampling runs each U-Net ``conv1d`` as one GEMM over the batch's output
    positions (:func:`~fgo_studio.networks.conditional_unet1d.batch_folded_conv`) for passes of
    at most :data:`FOLD_MAX_BATCH` rows, DP3 and FGO alike; False keeps PyTorch's own kernels."""
    FOLD_MAX_BATCH = 8
    """Largest pass (rows of the U-Net's batch) that sampling folds on a CPU."""

    def _folds(self, batch: int) -> bool:
        """Whether a sampling pass of ``batch`` rows folds its convolutions (see :data:`FOLDED_CONV`)."""
        return self.FOLDED_CONV and self.device.type == "cpu" and batch <= self.FOLD_MAX_BATCH

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        shapes = cfg.obs_shape_dict
        self.encoder = self.build_encoder(cfg)
        self.unet = self.build_noise_network(cfg, self.encoder.out_dim * cfg.n_obs_steps)
        """The noise network (the attribute keeps its historical name, so old checkpoints' weight
        keys still load): ``(x (B, N, Da), k (B,), cond (B, C), f (B,) | None) -> (B, N, Da)``."""
        dims = {"action": cfg.action_dim, **{k: s[-1] for k, s in shapes.items()}}
        self.normalizer = Normalizer(dims)
        self.train_scheduler = make_scheduler(cfg)
        self._sample_scheduler = make_scheduler(cfg)
        self._sample_lock = threading.Lock()

    # ------------------------------------------------------------------ parts
    def build_encoder(self, cfg: PolicyConfig) -> nn.Module:
        """The observation encoder: ``{key: (B·To, *shape)} -> (B·To, out_dim)`` with an
        ``out_dim`` attribute. DP3's point-cloud encoder here; a method overrides this to bring its own."""
        return DP3Encoder(cfg.obs_shape_dict, cfg.network)

    def build_noise_network(self, cfg: PolicyConfig, global_cond_dim: int) -> nn.Module:
        """The noise network, conditioned on the ``(B, global_cond_dim)`` observation feature and,
        when the method ``uses_cutoff``, on the cut-off. DP3's 1-D conditional U-Net here; a
        transformer (DiT-Policy) or an MLP head overrides this in its own file."""
        return ConditionalUnet1D(
            input_dim=cfg.action_dim,
            global_cond_dim=global_cond_dim,
            down_dims=cfg.network.down_dims,
            kernel_size=cfg.network.kernel_size,
            n_groups=cfg.network.n_groups,
            step_embed_dim=cfg.network.step_embed_dim,
            use_cutoff=self.uses_cutoff,
        )

    @property
    def branch_labels(self) -> tuple[str, str]:
        """Names of the two branches a trace step stores (the registry entry's ``branch_labels``)."""
        from fgo_studio.registry import METHODS

        info = METHODS.get(self.cfg.policy)
        return tuple(info.branch_labels) if info is not None else ("base", "fine")

    # ------------------------------------------------------------------ setup
    def set_normalizer_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Set min/max statistics for ``action`` and every observation key."""
        self.normalizer.set_stats(stats)

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # ------------------------------------------------------------ observations
    def _prepare_obs(self, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """Validate ``{key: (B, To, *shape)}`` and move it to the policy's device as float32."""
        if not isinstance(obs, Mapping):
            raise ObservationError(f"observation must be a dict of arrays, got {type(obs).__name__}")
        shapes = self.cfg.obs_shape_dict
        to = self.cfg.n_obs_steps
        out: dict[str, torch.Tensor] = {}
        batch = None
        for key, shape in shapes.items():
            want = f"(B, {to}, {', '.join(map(str, shape))})"
            if key not in obs:
                raise ObservationError(f"observation is missing key {key!r} of shape {want}; got keys {sorted(obs)}")
            x = torch.as_tensor(obs[key], device=self.device)
            if x.ndim != 2 + len(shape) or x.shape[1] != to or tuple(x.shape[2:]) != tuple(shape):
                raise ObservationError(f"observation {key!r} must have shape {want}, got {tuple(x.shape)}")
            if batch is None:
                batch = x.shape[0]
            elif x.shape[0] != batch:
                raise ObservationError(f"observation {key!r} has batch size {x.shape[0]}, other keys have {batch}")
            x = x.float()
            if not torch.isfinite(x).all():
                raise ObservationError(f"observation {key!r} contains NaN or inf values")
            out[key] = x
        return out

    def encode_obs(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """``{key: (B, To, *shape)}`` raw units → global condition ``(B, To · F)``."""
        x = self._prepare_obs(obs)
        b = next(iter(x.values())).shape[0]
        flat = {k: self.normalizer.normalize(k, v).reshape(b * self.cfg.n_obs_steps, *v.shape[2:]) for k, v in x.items()}
        return self.encoder(flat).reshape(b, -1)

    @property
    def display_f_base(self) -> int:
        """The base cut-off a trace shows: FGO's ``f_base``; for a method without one, FGO's default,
        so its display-only base view ``L_{f_base}(x_t)`` lines up with FGO's."""
        from fgo_studio.methods.fgo import FrequencyGuidance

        return int(getattr(self.cfg.settings, "f_base", FrequencyGuidance.f_base))

    # ---------------------------------------------------------------- training
    def _training_condition(self, cond: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """The global condition ``(B, C)`` the network is trained on; identity here (CFG replaces
        some rows with its learned null condition)."""
        return cond

    def _training_cutoff(self, k: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor | None:
        """Per-sample training cut-off ``(B,)``, or None for no filtering (DP3)."""
        return None

    def compute_loss(self, batch: Mapping[str, Any], generator: torch.Generator | None = None) -> torch.Tensor:
        """Denoising loss (mean squared error) of a batch in raw units.

        Args:
            batch: ``{"obs": {key: (B, To, *shape)}, "action": (B, N, Da)}``.
            generator: torch RNG on the policy's device for k, ε and the cut-offs.
        """
        if "obs" not in batch or "action" not in batch:
            raise ObservationError(f"batch must have keys 'obs' and 'action', got {sorted(batch)}")
        cond = self._training_condition(self.encode_obs(batch["obs"]), generator)
        action = torch.as_tensor(batch["action"], device=self.device).float()
        want = (cond.shape[0], self.cfg.horizon, self.cfg.action_dim)
        if tuple(action.shape) != want:
            raise ObservationError(f"batch 'action' must have shape {want}, got {tuple(action.shape)}")
        x0 = self.normalizer.normalize("action", action)
        b = x0.shape[0]
        k = torch.randint(0, self.cfg.scheduler.num_train_timesteps, (b,), generator=generator, device=self.device)
        noise = torch.randn(x0.shape, generator=generator, device=self.device)
        f = self._training_cutoff(k, generator)
        if f is not None:
            x0 = low_pass(x0, f)  # A0f = L_f(A0); the noise itself is not filtered
        xk = self.train_scheduler.add_noise(x0, noise, k)
        pred = self.unet(xk, k, cond, f)
        target = noise if self.cfg.scheduler.prediction_type == "epsilon" else x0
        return torch.nn.functional.mse_loss(pred, target)

    # ---------------------------------------------------------------- sampling
    def _model(self, sample: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int | None) -> torch.Tensor:
        f = None if cutoff is None else torch.full((sample.shape[0],), cutoff, device=sample.device, dtype=torch.long)
        return self.unet(sample, t.expand(sample.shape[0]), cond, f)

    def _denoise_output(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, cutoff: int, weight: float, trace: bool
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Network output at one reverse step with cut-off ``f_t`` and weight ``ω_t``.

        Returns the output ``(B, N, Da)`` and, when ``trace``, the step's trace fields
        (cutoff, weight, sample_base, sample_fine, output_base, output_fine, evaluated).
        """
        raise NotImplementedError

    def _step_schedule(self, timesteps: list[int]) -> list[tuple[int, int, float]]:
        """``[(t, f_t, ω_t)]``; DP3: ``f_t = N``, ``ω_t = 1``."""
        return [(t, self.cfg.horizon, 1.0) for t in timesteps]

    def _initial_noise(
        self, b: int, generator: torch.Generator | None, initial_noise: torch.Tensor | None
    ) -> torch.Tensor:
        """``x_T (B, N, Da)``: ``initial_noise`` as float32 on the policy's device when given (its shape
        checked), else ``generator``'s next standard normal draw (so equally seeded methods share it)."""
        shape = (b, self.cfg.horizon, self.cfg.action_dim)
        if initial_noise is None:
            return torch.randn(shape, generator=generator, device=self.device)
        x = torch.as_tensor(initial_noise, device=self.device).float()
        if tuple(x.shape) != shape:
            raise ObservationError(f"initial_noise must have shape {shape}, got {tuple(x.shape)}")
        return x

    @torch.no_grad()
    def predict_action(
        self,
        obs: Mapping[str, Any],
        generator: torch.Generator | None = None,
        trace: bool = False,
        initial_noise: torch.Tensor | None = None,
    ) -> PolicyOutput:
        """Sample an action chunk.

        Args:
            obs: ``{key: (B, To, *shape)}`` raw units (numpy or torch).
            generator: torch RNG on the policy's device; the initial noise is its first draw, so
                DP3 and FGO given equally seeded generators start from the same ``x_T``.
            trace: also return a :class:`DenoiseTrace` (does not change the result).
            initial_noise: optional ``(B, N, Da)`` ``x_T`` to start from instead of drawing one.
        """
        cond = self.encode_obs(obs)
        b = cond.shape[0]
        x = self._initial_noise(b, generator, initial_noise)
        with self._sample_lock, batch_folded_conv(self._folds(b)):
            sched = self._sample_scheduler
            # set_timesteps before reading the schedule: the reference code read it first, so its
            # first call after construction ran the wrong number of steps.
            sched.set_timesteps(self.cfg.scheduler.num_inference_steps, device=self.device)
            timesteps = [int(t) for t in sched.timesteps]
            plan = self._step_schedule(timesteps)
            record = DenoiseTrace(self.cfg.policy, self.cfg.horizon, self.display_f_base, x.cpu().numpy().copy(),
                                  branch_labels=self.branch_labels) if trace else None
            for i, (t, f_t, w_t) in enumerate(plan):
                t_t = torch.tensor([t], device=self.device, dtype=torch.long)
                out, fields = self._denoise_output(x, t_t, cond, f_t, w_t, trace)
                step = sched.step(out, t, x, generator=generator)
                if record is not None:
                    record.steps.append(DenoiseStep(
                        index=i, timestep=t, sample=x.cpu().numpy(), output=out.cpu().numpy(),
                        pred_original=step.pred_original_sample.cpu().numpy(), **fields))
                x = step.prev_sample
        chunk = self.normalizer.unnormalize("action", x)
        if record is not None:
            object.__setattr__(record, "final_normalized", x.cpu().numpy())
            object.__setattr__(record, "final_action", chunk.cpu().numpy())
        start = self.cfg.n_obs_steps - 1
        return PolicyOutput(action=chunk[:, start:start + self.cfg.n_action_steps], action_pred=chunk, trace=record)

    def n_parameters(self, module: str = "all") -> int:
        """Parameter count of 'all', 'unet' or 'encoder'."""
        m = {"all": self, "unet": self.unet, "encoder": self.encoder}[module]
        return sum(p.numel() for p in m.parameters())


def to_numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()
