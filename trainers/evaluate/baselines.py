"""Evaluation-time baselines around any policy (docs/method.md, "Baselines the paper compares against").

A *controller* turns observation histories into the action commands executed next; the
evaluation runner (``trainers.evaluate.runner``) only talks to controllers:

- :class:`ChunkController`: the plain policy. Predicts a chunk of ``N`` actions and executes
  ``Ta = n_action_steps`` of them, starting at index ``To − 1``.
- :class:`LowPassPolicy`: a post-hoc DCT low-pass ``L_f`` (``fgo_studio.frequency.low_pass``)
  applied to the whole predicted chunk (``f = 4`` or ``f = 8``), then executed as above.
- :class:`TemporalEnsemble`: ACT-style temporal ensembling. It re-plans every step and executes
  the weighted average of every earlier chunk's prediction for the current step, with weights
  ``w_i = exp(−m · i)``, ``i = 0`` for the oldest prediction (as in ACT).

Observations passed to :meth:`Controller.plan` are ``{key: (1, To, *shape)}`` tensors in raw
units; returned actions are a numpy array ``(k, Da)`` in action units, ``k ≥ 1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from fgo_studio.errors import ConfigError

BASELINES = ("none", "lowpass2", "lowpass4", "lowpass8", "ensemble")
"""Common baselines; any ``lowpass<f>`` with an integer cut-off ``1 <= f`` is accepted."""


def check_baseline(name: str) -> str:
    """Return ``name`` if it names a baseline (``none``, ``ensemble`` or ``lowpass<f>``), else raise."""
    if name in ("none", "ensemble"):
        return name
    if isinstance(name, str) and name.startswith("lowpass"):
        digits = name[len("lowpass"):]
        if digits.isdigit() and int(digits) >= 1:
            return name
    raise ConfigError(f"unknown baseline {name!r}: expected 'none', 'ensemble' or 'lowpass<f>' with an integer "
                      f"cut-off f >= 1 (for example {', '.join(BASELINES)})")


@dataclass(frozen=True)
class ChunkPrediction:
    """What :meth:`LowPassPolicy.predict_action` returns, like the core policies' output."""

    action: torch.Tensor
    """(B, Ta, Da) steps to execute, action units."""
    action_pred: torch.Tensor
    """(B, N, Da) the full (filtered) chunk."""
    trace: Any = None


def policy_config(policy: Any) -> Any:
    """The policy's config (``cfg`` on core policies, ``config`` on other wrappers)."""
    cfg = getattr(policy, "cfg", None) or getattr(policy, "config", None)
    if cfg is None:
        raise ConfigError(f"{type(policy).__name__} has no 'cfg' or 'config' with horizon/n_obs_steps/n_action_steps")
    return cfg


class PolicyLike(Protocol):
    cfg: Any

    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> Any: ...


class LowPassPolicy(torch.nn.Module):
    """Wraps a policy; its chunks are low-passed to the first ``f`` DCT coefficients.

    Args:
        policy: any policy with ``predict_action`` and ``config`` (``n_obs_steps``, ``n_action_steps``).
        f: cut-off in DCT coefficients, ``0 ≤ f ≤ N``.
    """

    def __init__(self, policy: PolicyLike, f: int) -> None:
        super().__init__()
        horizon = int(policy_config(policy).horizon)
        if not 0 <= f <= horizon:
            raise ConfigError(f"low-pass cut-off must be in [0, horizon={horizon}], got {f=}")
        self.policy = policy
        self.f = int(f)
        self.cfg = policy_config(policy)

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None, **kw: Any) -> ChunkPrediction:
        from fgo_studio.frequency import low_pass

        out = self.policy.predict_action(obs, generator=generator, **kw)
        chunk = low_pass(out.action_pred, self.f)
        start = self.cfg.n_obs_steps - 1
        return ChunkPrediction(action=chunk[:, start : start + self.cfg.n_action_steps], action_pred=chunk)


class Controller:
    """Base: ``reset()`` at episode start, ``plan(obs)`` returns the actions to execute next."""

    def reset(self) -> None:  # pragma: no cover - trivial
        pass

    def plan(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> np.ndarray:
        raise NotImplementedError


class ChunkController(Controller):
    """Executes ``n_action_steps`` of each predicted chunk (receding horizon).

    ``last_chunk`` holds the full ``(N, Da)`` chunk of the last :meth:`plan` (the rollout recorder reads it).
    """

    def __init__(self, policy: PolicyLike) -> None:
        self.policy = policy
        self.last_chunk: np.ndarray | None = None

    @torch.no_grad()
    def plan(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> np.ndarray:
        out = self.policy.predict_action(obs, generator=generator)
        self.last_chunk = out.action_pred[0].detach().cpu().numpy().astype(np.float64)
        return out.action[0].detach().cpu().numpy().astype(np.float64)


class TemporalEnsemble(Controller):
    """ACT temporal ensembling: re-plan every step, average all chunks covering this step.

    Args:
        policy: any policy.
        m: decay of the weights ``w_i = exp(−m · i)`` (``i = 0`` is the oldest chunk); ACT uses 0.01.
        span: how many future steps each chunk covers, from index ``To − 1`` (default ``N − To + 1``).
    """

    def __init__(self, policy: PolicyLike, m: float = 0.01, span: int | None = None) -> None:
        cfg = policy_config(policy)
        self.policy = policy
        self.m = float(m)
        self.start = int(cfg.n_obs_steps) - 1
        self.span = int(span or cfg.horizon - self.start)
        if not 1 <= self.span <= cfg.horizon - self.start:
            raise ConfigError(f"ensemble span must be in [1, {cfg.horizon - self.start}], got {self.span=}")
        self.reset()

    def reset(self) -> None:
        self._t = 0
        self.last_chunk: np.ndarray | None = None
        self._chunks: list[tuple[int, np.ndarray]] = []  # (time planned, (span, Da))

    @torch.no_grad()
    def plan(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> np.ndarray:
        out = self.policy.predict_action(obs, generator=generator)
        self.last_chunk = out.action_pred[0].detach().cpu().numpy().astype(np.float64)  # (N, Da), for the recorder
        chunk = self.last_chunk[self.start : self.start + self.span]
        self._chunks.append((self._t, chunk))
        self._chunks = [(t0, c) for t0, c in self._chunks if self._t - t0 < self.span]
        preds = np.stack([c[self._t - t0] for t0, c in self._chunks])  # oldest first
        w = np.exp(-self.m * np.arange(len(preds)))
        self._t += 1
        return ((w[:, None] * preds).sum(0) / w.sum())[None]


def make_controller(policy: PolicyLike, baseline: str = "none", ensemble_m: float = 0.01) -> Controller:
    """Controller for ``baseline`` in :data:`BASELINES` (``none`` = the policy itself)."""
    if baseline in ("", None):
        baseline = "none"
    check_baseline(baseline)
    if baseline == "none":
        return ChunkController(policy)
    if baseline == "ensemble":
        return TemporalEnsemble(policy, m=ensemble_m)
    return ChunkController(LowPassPolicy(policy, int(baseline[len("lowpass"):])))
