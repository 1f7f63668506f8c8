"""Traces of the reverse diffusion process: plain numpy data for viewers and the Rerun logger.

A trace never reaches inside the model. All arrays are for batch row 0 unless noted, in
normalised action units ``[−1, 1]`` of shape ``(N, Da)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class DenoiseStep:
    """One reverse step ``x_t → x_{t−1}`` (paper Algorithm 2)."""

    index: int
    """0 = first (noisiest) reverse step."""
    timestep: int
    """Scheduler timestep t."""
    cutoff: int
    """f_t (FGO) or N (DP3)."""
    weight: float
    """ω_t (FGO) or 1.0 (DP3)."""
    sample: np.ndarray
    """(B, N, Da) x_t entering the step."""
    sample_base: np.ndarray
    """(B, N, Da) L_{f_base}(x_t), the base branch's input."""
    sample_fine: np.ndarray
    """(B, N, Da) L_{f_t}(x_t), the fine branch's input (x_t itself for DP3)."""
    output_base: np.ndarray
    """(B, N, Da) model output of the base branch (for DP3: the single output)."""
    output_fine: np.ndarray
    """(B, N, Da) model output of the fine branch (for DP3: the single output)."""
    output: np.ndarray
    """(B, N, Da) blended output (1 − ω_t)·base + ω_t·fine, the one given to the scheduler."""
    pred_original: np.ndarray
    """(B, N, Da) predicted clean chunk x̂_0 at this step."""
    evaluated: tuple[str, ...] = ()
    """Branches the sampler itself needed ('base', 'fine'); others were computed only for display."""
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """Method-specific arrays of this step (e.g. a token mask ``(N,)``); empty for DP3 and FGO."""


@dataclass(frozen=True)
class DenoiseTrace:
    """The whole reverse process of one ``predict_action`` call."""

    policy: str
    """Registered method name (``fgo_studio.registry``)."""
    horizon: int
    f_base: int
    """FGO's base cut-off; for other methods the cut-off their display-only base view uses."""
    initial_noise: np.ndarray
    """(B, N, Da) x_T, the same for DP3 and FGO given the same seed."""
    steps: list[DenoiseStep] = field(default_factory=list)
    final_normalized: np.ndarray | None = None
    """(B, N, Da) x_0 in normalised units."""
    final_action: np.ndarray | None = None
    """(B, N, Da) x_0 in action units."""
    branch_labels: tuple[str, str] = ("base", "fine")
    """Names of ``output_base`` / ``output_fine`` for this method (its registry entry's ``branch_labels``)."""

    @property
    def timesteps(self) -> list[int]:
        return [s.timestep for s in self.steps]

    @property
    def cutoffs(self) -> list[int]:
        return [s.cutoff for s in self.steps]

    @property
    def weights(self) -> list[float]:
        return [s.weight for s in self.steps]

    @property
    def n_network_evaluations(self) -> int:
        return sum(len(s.evaluated) for s in self.steps)
