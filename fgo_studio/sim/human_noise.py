"""A seeded model of how a teleoperator's commands differ from a scripted expert's.

:class:`HumanNoise` perturbs the expert's 10-D absolute commands with four effects, each set by
a field of :class:`HumanNoiseParams` (all amplitudes are in the world frame):

1. **Band-limited jitter.** White Gaussian noise through a 2nd-order Butterworth band-pass
   (``jitter_band_hz``, at the control rate) added to position and rotation, scaled to a
   standard deviation of ``jitter_pos_m`` [m] and ``jitter_rot_rad`` [rad]. It adds energy in
   the upper part of the action spectrum (the high DCT coefficients).
2. **Random pauses.** With probability ``pause_prob`` per step the operator stops for
   ``pause_steps`` (uniform in the range) steps: the previous command is held and the expert's
   clock stops.
3. **Sporadic jerks.** With probability ``jerk_prob`` per step a random offset of norm
   ``jerk_m`` [m] jumps into the command and decays with time constant ``jerk_tau_steps``.
4. **Overshoot and correct.** When the expert's commanded speed falls below 1 mm/step after a
   move faster than 4 mm/step (it arrives at a waypoint), with probability ``overshoot_prob`` the command runs on along the arrival
   direction by ``overshoot_m`` [m] and then comes back with time constant ``overshoot_tau_steps``.

The gripper command is only delayed (by pauses), never jittered. Parameters round-trip through
:meth:`HumanNoiseParams.to_dict` / :meth:`HumanNoiseParams.from_dict` and are stored with a
dataset's attributes. ``HumanNoiseParams()`` is the default level; ``.scaled(0)`` turns every
effect off.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation

from fgo_studio.errors import ConfigError
from fgo_studio.sim.actions import make_abs10, split_abs10

_MOVE_M_PER_STEP = 0.004
"""A commanded speed above this [m/step] counts as a move (0.08 m/s at 20 Hz)."""
_ARRIVE_M_PER_STEP = 0.001
"""After a move, a commanded speed below this [m/step] counts as arriving at a waypoint."""


@dataclass(frozen=True)
class HumanNoiseParams:
    """Parameters of :class:`HumanNoise` (see the module docstring for each effect)."""

    jitter_pos_m: float = 0.003
    """Standard deviation of the band-limited position jitter [m]."""
    jitter_rot_rad: float = 0.02
    """Standard deviation of the band-limited rotation jitter (axis-angle) [rad]."""
    jitter_band_hz: tuple[float, float] = (2.0, 8.0)
    """Pass band of the jitter [Hz]; the upper edge must stay below control_freq / 2."""
    pause_prob: float = 0.01
    """Probability per step that a pause starts."""
    pause_steps: tuple[int, int] = (3, 12)
    """Inclusive range of a pause's length [steps]."""
    jerk_prob: float = 0.01
    """Probability per step of a sporadic jerk."""
    jerk_m: float = 0.012
    """Jerk offset norm [m]."""
    jerk_tau_steps: float = 2.0
    """Decay time constant of a jerk [steps]."""
    overshoot_prob: float = 0.6
    """Probability of overshooting when the expert arrives at a waypoint."""
    overshoot_m: float = 0.012
    """Overshoot distance along the arrival direction [m]."""
    overshoot_tau_steps: float = 4.0
    """Decay time constant of the correction [steps]."""
    control_freq: float = 20.0
    """Control rate the band is defined at [Hz]."""

    def __post_init__(self) -> None:
        lo, hi = self.jitter_band_hz
        if not 0.0 < lo < hi < self.control_freq / 2:
            raise ConfigError(
                f"jitter_band_hz must satisfy 0 < low < high < control_freq/2 = {self.control_freq / 2}, got {self.jitter_band_hz}"
            )
        for name in ("pause_prob", "jerk_prob", "overshoot_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {v}")
        for name in ("jitter_pos_m", "jitter_rot_rad", "jerk_m", "overshoot_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        a, b = self.pause_steps
        if not 1 <= a <= b:
            raise ConfigError(f"pause_steps must satisfy 1 <= min <= max, got {self.pause_steps}")
        if self.jerk_tau_steps <= 0 or self.overshoot_tau_steps <= 0:
            raise ConfigError(f"time constants must be > 0, got {self.jerk_tau_steps=} {self.overshoot_tau_steps=}")

    def scaled(self, level: float) -> "HumanNoiseParams":
        """The same model with amplitudes and event probabilities times ``level`` (0 = off)."""
        if level < 0:
            raise ConfigError(f"noise level must be >= 0, got {level}")
        return dataclasses.replace(
            self,
            jitter_pos_m=self.jitter_pos_m * level,
            jitter_rot_rad=self.jitter_rot_rad * level,
            pause_prob=min(1.0, self.pause_prob * level),
            jerk_prob=min(1.0, self.jerk_prob * level),
            jerk_m=self.jerk_m * level,
            overshoot_prob=min(1.0, self.overshoot_prob * level),
            overshoot_m=self.overshoot_m * level,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "HumanNoiseParams":
        """Inverse of :meth:`to_dict`; raises ``ConfigError`` naming unknown fields."""
        from fgo_studio.config import dataclass_from_dict

        return dataclass_from_dict(HumanNoiseParams, d, "human-noise parameters")


class HumanNoise:
    """Stateful perturbation of one episode's commands, driven by ``rng``.

    Call :meth:`command` once per control step (or :meth:`pausing` / :meth:`perturb` yourself).
    """

    def __init__(self, params: HumanNoiseParams | None = None, rng: np.random.Generator | None = None) -> None:
        self.params = params if params is not None else HumanNoiseParams()
        p = self.params
        self._sos = signal.butter(2, p.jitter_band_hz, btype="bandpass", fs=p.control_freq, output="sos")
        impulse = signal.sosfilt(self._sos, np.r_[1.0, np.zeros(511)])
        self._gain = 1.0 / float(np.sqrt(np.sum(impulse**2)))  # unit-variance output for unit white input
        self.reset(rng if rng is not None else np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """Start a new episode with generator ``rng``."""
        self.rng = rng
        self._zi = np.zeros((self._sos.shape[0], 2, 6))  # filter state for 3 position + 3 rotation channels
        self._jerk = np.zeros(3)
        self._over = np.zeros(3)
        self._pause_left = 0
        self._last_out: np.ndarray | None = None
        self._last_clean_pos: np.ndarray | None = None
        self._moving_dir: np.ndarray | None = None
        self.events = {"pauses": 0, "jerks": 0, "overshoots": 0}

    def pausing(self) -> bool:
        """Whether this step is part of a pause (then hold :meth:`held_action`; the expert waits)."""
        p = self.params
        if self._last_out is None:
            return False
        if self._pause_left > 0:
            self._pause_left -= 1
            return True
        if p.pause_prob > 0 and self.rng.random() < p.pause_prob:
            self._pause_left = int(self.rng.integers(p.pause_steps[0], p.pause_steps[1] + 1)) - 1
            self.events["pauses"] += 1
            return True
        return False

    def held_action(self) -> np.ndarray:
        """The last output command ``(10,)``."""
        if self._last_out is None:
            raise ConfigError("held_action() before any perturb(); call perturb() on the first step")
        return self._last_out.copy()

    def _band_noise(self) -> np.ndarray:
        x = self.rng.standard_normal((1, 6))
        y, self._zi = signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
        return y[0] * self._gain

    def perturb(self, clean: np.ndarray) -> np.ndarray:
        """The operator's version ``(10,)`` of the expert's command ``clean`` ``(10,)``."""
        p = self.params
        pos, R, g = split_abs10(clean)
        # overshoot: an arrival is the commanded speed falling below ARRIVE after a move faster than MOVE
        if self._last_clean_pos is not None:
            vel = pos - self._last_clean_pos
            speed = float(np.linalg.norm(vel))
            if speed > _MOVE_M_PER_STEP:
                self._moving_dir = vel / speed
            elif speed < _ARRIVE_M_PER_STEP and self._moving_dir is not None:
                if p.overshoot_m > 0 and self.rng.random() < p.overshoot_prob:
                    self._over = self._over + p.overshoot_m * self._moving_dir
                    self.events["overshoots"] += 1
                self._moving_dir = None
        self._last_clean_pos = pos.copy()
        # jerk
        if p.jerk_prob > 0 and self.rng.random() < p.jerk_prob:
            d = self.rng.standard_normal(3)
            self._jerk = self._jerk + p.jerk_m * d / np.linalg.norm(d)
            self.events["jerks"] += 1
        n = self._band_noise()
        out_pos = pos + p.jitter_pos_m * n[:3] + self._jerk + self._over
        out_R = Rotation.from_rotvec(p.jitter_rot_rad * n[3:]).as_matrix() @ R
        self._jerk *= np.exp(-1.0 / p.jerk_tau_steps)
        self._over *= np.exp(-1.0 / p.overshoot_tau_steps)
        self._last_out = make_abs10(out_pos, out_R, g)
        return self._last_out.copy()

    def command(self, expert, env) -> np.ndarray:
        """One step: the held command during a pause, else the perturbed expert command."""
        if self.pausing():
            return self.held_action()
        return self.perturb(expert.act(env))
