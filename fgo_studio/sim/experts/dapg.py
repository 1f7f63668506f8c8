"""DAPG experts: convert a user's ``mjrl`` policy pickle to plain arrays and run its mean action.

The DAPG policies of aravindr93/hand_dapg (``dapg/policies/{hammer,door,pen}-v0.pickle``) are
pickled ``mjrl.policies.gaussian_mlp.MLP`` objects: a Gaussian policy whose mean is
``mjrl.utils.fc_network.FCNetwork``, an MLP with tanh between its ``torch.nn.Linear`` layers and
an input/output transformation::

    h = (obs - in_shift) / (in_scale + 1e-8)
    h = tanh(W_i h + b_i)            for every layer but the last
    mean = (W_L h + b_L) * out_scale + out_shift

with sizes 46→32→32→26 (Hammer), 39→32→32→28 (Door), 45→64→64→24 (Pen). mjrl's evaluation mode
uses ``mean`` (its ``get_action`` returns it as ``evaluation``); exploration adds
``exp(log_std) * N(0, 1)``.

:func:`read_dapg_pickle` (:mod:`fgo_studio.sim.experts.dapg_pickle`) reads the user's pickle
without running any of its code (``fgo-studio experts import-dapg FILE --out X.npz``).

The converted file (:func:`save_npz`) is an ``.npz`` without object arrays: ``weight_<i>``
``(out, in)``, ``bias_<i>`` ``(out,)``, ``in_shift``/``in_scale`` ``(obs_dim,)``,
``out_shift``/``out_scale``/``log_std`` ``(act_dim,)``, ``nonlinearity`` and ``format``.
:class:`DapgPolicy` reads it (``allow_pickle=False``) and :class:`DapgExpert` drives an Adroit
environment with it.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from fgo_studio.errors import ConfigError
from fgo_studio.sim.experts.dapg_pickle import (
    ALLOWED_GLOBALS,
    DapgImportError,
    DapgWeights,
    convert_dapg_bytes,
    read_dapg_pickle,
)

__all__ = [
    "ALLOWED_GLOBALS", "DAPG_TASKS", "FORMAT", "DapgExpert", "DapgImportError", "DapgPolicy", "DapgWeights",
    "check_task", "convert_dapg_bytes", "evaluate", "load_npz", "parse_expert", "read_dapg_pickle", "save_npz",
]

FORMAT = "fgo_studio.dapg_mlp/1"
"""Value of the ``format`` entry of a converted file."""

DAPG_TASKS: dict[str, dict[str, Any]] = {
    "adroit_hammer": {"gym_id": "AdroitHandHammer-v1", "obs_dim": 46, "act_dim": 26, "horizon": 200, "success_steps": 25},
    "adroit_door": {"gym_id": "AdroitHandDoor-v1", "obs_dim": 39, "act_dim": 28, "horizon": 200, "success_steps": 25},
    "adroit_pen": {"gym_id": "AdroitHandPen-v1", "obs_dim": 45, "act_dim": 24, "horizon": 100, "success_steps": 20},
}
"""Per Adroit task: the gymnasium-robotics 1.4.2 environment, the DAPG policy's sizes, and mj_envs'
evaluation rule for its ``*-v0`` task (``max_episode_steps`` of its registration; an episode
succeeds when ``goal_achieved`` held on more than ``success_steps`` steps, its
``evaluate_success``). The v1 observations have the v0 layout and sizes (same ``_get_obs``)."""


def save_npz(w: DapgWeights, path: str | os.PathLike, source: str = "") -> Path:
    """Write ``w`` as a plain ``.npz`` (no object arrays) through :mod:`fgo_studio.atomic`."""
    from fgo_studio.atomic import atomic_write_bytes

    w.validate()
    buf = io.BytesIO()
    np.savez(buf, format=np.array(FORMAT), nonlinearity=np.array(w.nonlinearity), source=np.array(source), **w.arrays())
    return atomic_write_bytes(path, buf.getvalue())


def load_npz(path: str | os.PathLike) -> DapgWeights:
    """Read a file written by :func:`save_npz` (raises ``DapgImportError`` naming what is wrong)."""
    p = Path(path)
    if not p.is_file():
        raise DapgImportError(f"{str(p)!r} is not a file; convert a DAPG pickle first: fgo-studio experts import-dapg FILE --out {p}")
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as e:
        raise DapgImportError(f"{str(p)!r} is not a readable .npz ({e})") from None
    if str(d.get("format", "")) != FORMAT:
        raise DapgImportError(f"{str(p)!r} is not a converted DAPG policy (format {str(d.get('format', 'missing'))!r}, expected {FORMAT!r})")
    n = sum(1 for k in d if k.startswith("weight_"))
    try:
        w = DapgWeights(
            weights=[d[f"weight_{i}"] for i in range(n)], biases=[d[f"bias_{i}"] for i in range(n)],
            in_shift=d["in_shift"], in_scale=d["in_scale"], out_shift=d["out_shift"], out_scale=d["out_scale"],
            log_std=d["log_std"], nonlinearity=str(d["nonlinearity"]),
        )
    except KeyError as e:
        raise DapgImportError(f"{str(p)!r} lacks the array {e}") from None
    try:
        return w.validate()
    except DapgImportError as e:
        raise DapgImportError(f"{str(p)!r}: {e}") from None


class DapgPolicy:
    """The mean action of a converted DAPG policy, in numpy (float64).

    ``policy(obs)`` maps ``(obs_dim,)`` or ``(B, obs_dim)`` observations (the Adroit ``*-v0``/``-v1``
    observation vector) to actions of shape ``(act_dim,)`` or ``(B, act_dim)``, in the
    environments' normalised action range (they clip to [-1, 1]).
    """

    def __init__(self, w: DapgWeights) -> None:
        self.w = w.validate()
        self._W = [a.astype(np.float64) for a in w.weights]
        self._b = [a.astype(np.float64) for a in w.biases]
        self._act = np.tanh if w.nonlinearity == "tanh" else (lambda x: np.maximum(x, 0.0))

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> DapgPolicy:
        return cls(load_npz(path))

    @property
    def obs_dim(self) -> int:
        return self.w.obs_dim

    @property
    def act_dim(self) -> int:
        return self.w.act_dim

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float64)
        if x.shape[-1:] != (self.obs_dim,):
            raise ConfigError(f"the DAPG policy expects observations of {self.obs_dim} values, got shape {x.shape}")
        h = (x - self.w.in_shift) / (self.w.in_scale.astype(np.float64) + 1e-8)
        for W, b in zip(self._W[:-1], self._b[:-1]):
            h = self._act(h @ W.T + b)
        out = h @ self._W[-1].T + self._b[-1]
        return out * self.w.out_scale + self.w.out_shift

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """mjrl's exploration action: the mean plus ``exp(log_std) * N(0, 1)``."""
        mean = self(obs)
        return mean + np.exp(self.w.log_std.astype(np.float64)) * rng.standard_normal(mean.shape)


def _raw_observation(env: Any) -> np.ndarray:
    """The Adroit observation vector ``(obs_dim,)`` of ``env``: gymnasium-robotics' ``_get_obs()``
    of :class:`~fgo_studio.sim.envs.adroit.AdroitEnv`'s ``raw`` env, or of a gymnasium env's ``unwrapped``."""
    for holder in (getattr(env, "raw", None), env):
        raw = getattr(holder, "unwrapped", holder)
        if raw is not None and hasattr(raw, "_get_obs"):
            return np.asarray(raw._get_obs())
    raise ConfigError("a DAPG expert needs an Adroit environment (gymnasium-robotics AdroitHand*-v1) to read its observation")


class DapgExpert:
    """A converted DAPG policy as a demonstrator, with the scripted experts' interface.

    ``reset(env, rng)``, then ``act(env)`` returns the next ``(act_dim,)`` action in [-1, 1] (the
    mean action, clipped; ``explore=True`` samples mjrl's Gaussian instead). ``done`` stays False:
    the episode ends at the task's horizon or by its success rule.
    """

    task = ""
    done = False

    def __init__(self, path: str | os.PathLike, task: str = "", explore: bool = False) -> None:
        self.policy = DapgPolicy.from_npz(path)
        self.path = os.fspath(path)
        self.explore = explore
        if task:
            check_task(self.policy, task)
            self.task = task
        self.rng = np.random.default_rng(0)

    @property
    def phase_name(self) -> str:
        return "dapg"

    def reset(self, env: Any, rng: np.random.Generator | None = None) -> None:
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def act(self, env: Any) -> np.ndarray:
        obs = _raw_observation(env)
        a = self.policy.sample(obs, self.rng) if self.explore else self.policy(obs)
        return np.clip(a, -1.0, 1.0)


def check_task(policy: DapgPolicy, task: str) -> dict[str, Any]:
    """The :data:`DAPG_TASKS` entry of ``task``, after checking the policy's sizes fit it."""
    if task not in DAPG_TASKS:
        raise ConfigError(f"DAPG policies exist for {', '.join(DAPG_TASKS)}; got task {task!r}")
    t = DAPG_TASKS[task]
    if (policy.obs_dim, policy.act_dim) != (t["obs_dim"], t["act_dim"]):
        raise ConfigError(
            f"this DAPG policy maps {policy.obs_dim} observations to {policy.act_dim} actions; "
            f"{task} has {t['obs_dim']} and {t['act_dim']} (is it the policy of another task?)"
        )
    return t


def parse_expert(spec: str, task: str) -> DapgExpert:
    """``"dapg:PATH.npz"`` (the ``generate --expert`` value) as a :class:`DapgExpert` for ``task``."""
    kind, sep, path = spec.partition(":")
    if kind != "dapg" or not sep or not path:
        raise ConfigError(f"expert must be 'dapg:PATH.npz' (a converted DAPG policy), got {spec!r}")
    return DapgExpert(path, task=task)


def evaluate(policy: DapgPolicy, task: str, episodes: int = 20, seed: int = 0) -> dict[str, Any]:
    """Success of ``policy``'s mean action on the gymnasium-robotics 1.4.2 env of ``task`` (MuJoCo 3).

    Episode ``i`` resets with seed ``seed + i`` and runs the DAPG horizon of :data:`DAPG_TASKS`.
    Returns ``{"task", "episodes", "success_dapg", "success_any", "mean_success_steps", ...}``:
    ``success_dapg`` is the fraction by mj_envs' rule (``info["success"]`` on more than
    ``success_steps`` steps), ``success_any`` the fraction with success on at least one step.
    """
    import gymnasium as gym
    import gymnasium_robotics

    t = check_task(policy, task)
    if episodes < 1:
        raise ConfigError(f"episodes must be >= 1, got {episodes}")
    gym.register_envs(gymnasium_robotics)
    env = gym.make(t["gym_id"], max_episode_steps=t["horizon"])
    if env.observation_space.shape != (t["obs_dim"],) or env.action_space.shape != (t["act_dim"],):
        raise ConfigError(f"{t['gym_id']} has observations {env.observation_space.shape} and actions "
                          f"{env.action_space.shape}; the DAPG policy needs ({t['obs_dim']},) and ({t['act_dim']},)")
    counts = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            n = 0
            for _ in range(t["horizon"]):
                obs, _, terminated, truncated, info = env.step(np.clip(policy(obs), -1.0, 1.0))
                n += bool(info.get("success", False))
                if terminated or truncated:
                    break
            counts.append(n)
    finally:
        env.close()
    c = np.asarray(counts)
    return {"task": task, "gym_id": t["gym_id"], "episodes": episodes, "seed": seed, "horizon": t["horizon"],
            "success_dapg": float(np.mean(c > t["success_steps"])), "success_any": float(np.mean(c > 0)),
            "mean_success_steps": float(c.mean()), "success_steps_rule": t["success_steps"]}


def sha256_of(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
