"""What the Inspect tab and ``fgo-studio log trace`` both show: traces of several methods from the same ``x_T``.

Inputs are a :class:`PolicySet` (checkpoints of any registered methods that agree on horizon,
action dimension, observation steps and observation keys, or freshly initialised "untrained
weights"; DP3 beside FGO by default), an :class:`Observation` (a dataset frame or the
simulator's current state) and a seed. Every sampler starts from one ``x_T`` drawn from
``torch.Generator().manual_seed(seed)``.

:class:`PolicyTrace` keeps the four chunks of every reverse step (``x_t``, ``L_{f_base}(x_t)``,
``L_{f_t}(x_t)``, ``x̂_0``) in normalised units (where the sampler filters; spectra, energy above
``f_t`` and Haar levels are computed there) and in action units (world-frame metres for dims 0–2;
the 3-D paths and per-dimension plots). The per-step views are plain numpy functions in
:mod:`viewers.inspect.chunk_views`.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from fgo_studio.errors import CheckpointError, DatasetError, ObservationError

CHUNKS = ("x_t", "x_base", "x_fine", "x0_hat")
"""Chunk names of a reverse step, in drawing order (entity names in the .rrd)."""
CHUNK_LABELS = {"x_t": "x_t", "x_base": "L_fbase(x_t)", "x_fine": "L_ft(x_t)", "x0_hat": "x̂0"}


def chunk_labels(method: str) -> dict[str, str]:
    """What the views call each chunk of ``method``'s trace: :data:`CHUNK_LABELS`, except that a
    method with branches that does not filter (``has_branches`` without ``uses_cutoff``, e.g. CFG)
    feeds ``x_t`` itself to both branches, so ``x_base``/``x_fine`` are named "<branch> input (x_t)"
    after its ``branch_labels``; a method whose steps are ladder iterations
    (:func:`viewers.inspect.ladder.is_ladder_method`, FreqPolicy) names ``x_t`` the tokens entering
    the iteration and ``x̂0`` the low-passed chunk it hands on."""
    from fgo_studio.registry import METHODS
    from viewers.inspect.ladder import is_ladder_method

    m = METHODS.get(method)
    if is_ladder_method(method):  # steps are ladder iterations: x_t = the known tokens, x̂0 = the chunk handed on
        return {"x_t": "tokens in (x_t)", "x_base": "tokens in (no base view)", "x_fine": "tokens in (no fine view)",
                "x0_hat": "handed on L_core[s+1]"}
    if m is None or not m.has_branches or m.uses_cutoff:
        return dict(CHUNK_LABELS)
    a, b = getattr(m, "branch_labels", ("base", "fine"))
    return {**CHUNK_LABELS, "x_base": f"{a} input (x_t)", "x_fine": f"{b} input (x_t)"}


ACTION_DIM_NAMES_10 = ("x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "gripper")
"""The 10-D absolute action: world position [m], first two rotation-matrix columns, gripper."""
UNTRAINED = "untrained weights"


def action_dim_names(action_dim: int) -> list[str]:
    """Names of the action dimensions (the 10-D absolute action's, else ``a0, a1, ...``)."""
    return list(ACTION_DIM_NAMES_10) if action_dim == 10 else [f"a{i}" for i in range(action_dim)]


# --------------------------------------------------------------------------------- policies
COMPARED_FIELDS = ("horizon", "action_dim", "n_obs_steps", "obs_keys")


def _field(cfg: Any, name: str) -> Any:
    return sorted(cfg.obs_shape_dict) if name == "obs_keys" else getattr(cfg, name)


def check_compatible(a_cfg: Any, b_cfg: Any, a_label: str, b_label: str) -> None:
    """Raise :class:`CheckpointError` naming the first field two policies' configs disagree on."""
    for name in COMPARED_FIELDS:
        a, b = _field(a_cfg, name), _field(b_cfg, name)
        if a != b:
            raise CheckpointError(
                f"the checkpoints disagree on {name}: {a_label} has {a}, {b_label} has {b}; "
                "pick checkpoints trained on the same data and chunk settings")
    shapes_a, shapes_b = a_cfg.obs_shape_dict, b_cfg.obs_shape_dict
    for k in shapes_a:
        if shapes_a[k] != shapes_b[k]:
            raise CheckpointError(f"the checkpoints disagree on the shape of observation {k!r}: "
                                  f"{a_label} has {shapes_a[k]}, {b_label} has {shapes_b[k]}")


@dataclass
class PolicySet:
    """Policies of any registered methods that can be traced side by side, in display order (the
    first is the reference the others are compared with; DP3 beside FGO by default).

    ``policies`` maps an entry name (a registered method name, or the ``NAME`` of
    ``log trace --ckpt NAME=PATH``) to its policy; ``labels`` to its checkpoint path or
    ``"untrained weights"``. An entry is also an attribute: ``policies.fgo``.
    """

    policies: dict[str, Any]
    labels: dict[str, str]
    key: tuple = ()
    """Identifies the weights (paths and modification times) for caching traces."""

    @property
    def cfg(self) -> Any:
        """The reference policy's config (all entries agree on the fields of :data:`COMPARED_FIELDS`)."""
        return next(iter(self.policies.values())).cfg

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.policies)

    def label(self, name: str) -> str:
        return self.labels[name]

    def method(self, name: str) -> str:
        """The registered method of entry ``name``."""
        return self.policies[name].cfg.policy

    def __getattr__(self, name: str) -> Any:
        policies = self.__dict__.get("policies", {})
        if name in policies:
            return policies[name]
        raise AttributeError(name)


PolicyPair = PolicySet
"""The Inspect tab's default view (DP3 beside FGO): a :class:`PolicySet` of two."""


def default_stats(obs_shapes: Mapping[str, tuple[int, ...]], action_dim: int, obs: Mapping[str, np.ndarray] | None = None,
                  position_box: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Normaliser statistics for untrained weights with no dataset at hand.

    Actions: ``position_box`` (world [m], e.g. the task's crop box) for dims 0–2, [−1, 1] for the
    rest. Observations: the given frame ±1 (or [−1, 1]).
    """
    lo, hi = -np.ones(action_dim, np.float32), np.ones(action_dim, np.float32)
    if position_box is not None and action_dim >= 3:
        lo[:3], hi[:3] = np.asarray(position_box[0], np.float32), np.asarray(position_box[1], np.float32)
    stats = {"action": {"min": lo, "max": hi}}
    for k, shape in obs_shapes.items():
        d = shape[-1]
        if obs is not None and k in obs:
            x = np.asarray(obs[k], np.float32).reshape(-1, d)
            stats[k] = {"min": x.min(0) - 1.0, "max": x.max(0) + 1.0}
        else:
            stats[k] = {"min": -np.ones(d, np.float32), "max": np.ones(d, np.float32)}
    return stats


def _file_key(path: str | os.PathLike) -> tuple[str, float]:
    p = Path(path).resolve()
    return (str(p), p.stat().st_mtime if p.exists() else 0.0)


def make_untrained(policy: str, obs_shapes: Mapping[str, tuple[int, ...]], action_dim: int, stats: Mapping[str, Any],
                   preset: str = "cpu-small", seed: int = 0, like: Any = None) -> Any:
    """A freshly initialised policy (weights from ``torch.manual_seed(seed)``); ``like`` copies a config."""

    import torch

    from fgo_studio.config import make_policy_config
    from fgo_studio.policies import make_policy

    if like is not None:
        cfg = like.with_method(policy, preset=preset)
    else:
        cfg = make_policy_config(policy, dict(obs_shapes), action_dim, preset=preset)
    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        p = make_policy(cfg)
    finally:
        torch.random.set_rng_state(state)
    p.set_normalizer_stats(stats)
    return p.eval()


CheckpointSpec = tuple[str, "str | os.PathLike | None", "str | None"]
"""``(entry name, checkpoint path or None, method)``: a path names a checkpoint (its own method
is used and, when ``method`` is given, checked); None stands for freshly initialised weights of
``method``."""


def load_policies(specs: list[CheckpointSpec], *, obs_shapes: Mapping[str, tuple[int, ...]] | None = None,
                  action_dim: int = 10, stats: Mapping[str, Any] | None = None, preset: str = "cpu-small") -> PolicySet:
    """Load every checkpoint of ``specs`` and build the untrained entries, in order.

    Untrained entries copy the first loaded checkpoint's config and normaliser; with no checkpoint
    at all, ``obs_shapes`` and ``stats`` are needed. Raises :class:`CheckpointError` on a missing
    or corrupt file, a checkpoint of another method than the one asked for, an entry name given
    twice, or a field an entry disagrees on with the first checkpoint.
    """
    from fgo_studio.checkpoint import load_checkpoint
    from fgo_studio.registry import get_method, method_label

    names = [n for n, _, _ in specs]
    if not specs:
        raise CheckpointError("give at least one checkpoint or method to trace")
    if len(set(names)) != len(names):
        raise CheckpointError(f"each traced entry needs its own name; got {names}")
    loaded: dict[str, Any] = {}
    for name, path, method in specs:
        if path is None or str(path) == "":
            get_method(method or name)  # an untrained entry must name a registered method
            continue
        ck = load_checkpoint(path)
        if method is not None and ck.config.policy != method:
            raise CheckpointError(f"the {method_label(method)} checkpoint {path} holds a {ck.config.policy!r} policy; "
                                  f"expected {method!r} (swap the two paths?)")
        loaded[name] = ck
    if loaded:
        (ref_name, ref), *rest = loaded.items()
        for name, ck in rest:
            check_compatible(ref.config, ck.config, f"{method_label(ref.config.policy)} ({ref.path})",
                             f"{method_label(ck.config.policy)} ({ck.path})")
    elif obs_shapes is None or stats is None:
        raise CheckpointError("without checkpoints the inspector needs observation shapes and normaliser stats "
                              "(pass a dataset or a task)")
    policies: dict[str, Any] = {}
    labels: dict[str, str] = {}
    ref = next(iter(loaded.values()), None)
    for name, path, method in specs:
        if name in loaded:
            policies[name], labels[name] = loaded[name].policy.eval(), str(loaded[name].path)
        elif ref is not None:
            policies[name] = make_untrained(method or name, {}, 0, ref.policy.normalizer.stats(), like=ref.config)
            labels[name] = UNTRAINED
        else:
            policies[name] = make_untrained(method or name, obs_shapes, action_dim, stats, preset=preset)
            labels[name] = UNTRAINED
    key = tuple((name, _file_key(path) if path else (UNTRAINED, method or name, preset)) for name, path, method in specs)
    return PolicySet(policies, labels, key=key)


# ------------------------------------------------------------------------------ observations
@dataclass
class Observation:
    """An observation history for the policies and where it came from."""

    obs: dict[str, np.ndarray]
    """``{key: (To, *shape)}`` raw units."""
    label: str
    """E.g. "data/lift.zarr episode 0 frame 12" or "sim lift seed 3"."""
    state: np.ndarray | None = None
    """Flattened MuJoCo state of the last frame (the robot is shown there), if known."""
    eef_pos: np.ndarray | None = None
    """(3,) world end-effector position of the last frame [m], if known."""
    task: str | None = None
    """The task the state belongs to (a dataset's ``task`` attribute, or the env's task)."""
    key: tuple = ()
    """Identifies the observation for caching traces."""

    def batch(self) -> dict[str, np.ndarray]:
        """``{key: (1, To, *shape)}`` float32."""
        return {k: np.asarray(v, np.float32)[None] for k, v in self.obs.items()}


def observation_from_dataset(path: str | os.PathLike, episode: int, frame: int, keys: list[str], n_obs_steps: int) -> Observation:
    """Frames ``frame−To+1 … frame`` of ``episode`` (the first frame repeated before the start, as in training)."""
    from fgo_studio.data.schema import SIM_STATE_KEY
    from fgo_studio.data.store import ReplayStore

    with ReplayStore.open(path, mode="r") as store:
        if not 0 <= episode < store.n_episodes:
            raise DatasetError(f"episode {episode} out of range; {path} has {store.n_episodes} episodes (0..{store.n_episodes - 1})")
        sl = store.episode_slice(episode)
        T = sl.stop - sl.start
        if not 0 <= frame < T:
            raise DatasetError(f"frame {frame} out of range; episode {episode} of {path} has {T} frames (0..{T - 1})")
        missing = [k for k in keys if k not in store.keys()]
        if missing:
            raise DatasetError(f"the dataset {path} has no observation keys {missing} the checkpoints need; it has {sorted(store.keys())}")
        idx = [sl.start + max(0, frame - n_obs_steps + 1 + i) for i in range(n_obs_steps)]
        obs = {k: np.stack([store.read(k, i, i + 1)[0] for i in idx]) for k in keys}
        g = sl.start + frame
        state = store.read(SIM_STATE_KEY, g, g + 1)[0] if SIM_STATE_KEY in store.keys() else None
        eef = store.read("agent_pos", g, g + 1)[0][:3] if "agent_pos" in store.keys() else None
        task = store.attrs.get("task")
        key = ("dataset", *_file_key(path), store.n_steps, episode, frame, tuple(keys))
    return Observation(obs, f"{Path(path).name} episode {episode} frame {frame}", state=state, eef_pos=eef, task=task, key=key)


def observation_from_env(env: Any, keys: list[str], n_obs_steps: int, label: str) -> Observation:
    """The env's current observation repeated ``To`` times (call on the thread that owns the env)."""
    frame = env.observe()
    missing = [k for k in keys if k not in frame]
    if missing:
        raise ObservationError(f"the simulator gives no observation keys {missing}; it gives {sorted(frame)} "
                               "(a point-cloud checkpoint needs a point-cloud scene)")
    obs = {k: np.repeat(np.asarray(frame[k])[None], n_obs_steps, axis=0) for k in keys}
    state = np.asarray(env.get_state()).copy()
    key = ("sim", env.spec.name, hash(state.tobytes()), n_obs_steps, tuple(keys))
    return Observation(obs, label, state=state, eef_pos=np.asarray(env.eef_pose()[0]).copy(), task=env.spec.name, key=key)


# ---------------------------------------------------------------------------------- traces
@dataclass
class PolicyTrace:
    """One policy's trace, row 0, with every chunk in both units."""

    name: str
    """Entry name (the method's name, or the NAME of ``log trace --ckpt NAME=PATH``)."""
    label: str
    trace: Any
    """The :class:`fgo_studio.trace.DenoiseTrace`."""
    normalised: dict[str, np.ndarray]
    """``{chunk: (S, N, Da)}`` in [−1, 1] units, S = reverse steps."""
    action: dict[str, np.ndarray]
    """``{chunk: (S, N, Da)}`` in action units."""
    final_action: np.ndarray
    """(N, Da) x_0 in action units."""
    final_normalised: np.ndarray
    seconds: float
    """Wall time of the traced sampling [s]."""
    n_obs_steps: int
    n_action_steps: int
    f_base: int
    config: Any = None
    """The policy's :class:`~fgo_studio.config.PolicyConfig`."""
    timesteps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    cutoffs: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))

    @property
    def n_steps(self) -> int:
        return len(self.timesteps)

    @property
    def horizon(self) -> int:
        return self.final_action.shape[0]

    @property
    def executed(self) -> slice:
        """Chunk indices executed by the controller, ``[To−1, To−1+Ta)``."""
        return slice(self.n_obs_steps - 1, self.n_obs_steps - 1 + self.n_action_steps)

    @property
    def n_network_evaluations(self) -> int:
        return self.trace.n_network_evaluations

    @functools.cached_property
    def final_metrics(self) -> dict[str, float]:
        """:func:`viewers.inspect.chunk_views.chunk_metrics` of the final chunk (computed once)."""
        from viewers.inspect.chunk_views import chunk_metrics

        return chunk_metrics(self.final_action)


@dataclass
class TraceSet:
    """Traces of several policies from the same ``x_T`` on one observation, in display order
    (the first is the reference). A trace is also an attribute by its entry name: ``traces.fgo``."""

    traces: dict[str, PolicyTrace]
    seed: int
    observation: Observation
    x_T: np.ndarray
    """(N, Da) the initial noise every sampler started from (normalised units)."""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.traces)

    @property
    def reference(self) -> PolicyTrace:
        return next(iter(self.traces.values()))

    @property
    def n_steps(self) -> int:
        return max(t.n_steps for t in self.traces.values())

    def __getattr__(self, name: str) -> Any:
        traces = self.__dict__.get("traces", {})
        if name in traces:
            return traces[name]
        raise AttributeError(name)


TracePair = TraceSet
"""The Inspect tab's DP3 and FGO traces: a :class:`TraceSet` of two."""


def _policy_trace(name: str, label: str, policy: Any, trace: Any, seconds: float) -> PolicyTrace:
    import torch

    fields = {"x_t": "sample", "x_base": "sample_base", "x_fine": "sample_fine", "x0_hat": "pred_original"}
    norm = {c: np.stack([getattr(s, f)[0] for s in trace.steps]).astype(np.float32) for c, f in fields.items()}
    with torch.no_grad():
        act = {c: policy.normalizer.unnormalize("action", torch.from_numpy(v).to(policy.device)).cpu().numpy().astype(np.float32)
               for c, v in norm.items()}
    cfg = policy.cfg
    return PolicyTrace(name=name, label=label, trace=trace, normalised=norm, action=act,
                       final_action=np.asarray(trace.final_action[0], np.float32),
                       final_normalised=np.asarray(trace.final_normalized[0], np.float32), seconds=seconds,
                       n_obs_steps=cfg.n_obs_steps, n_action_steps=cfg.n_action_steps, f_base=trace.f_base, config=cfg,
                       timesteps=np.asarray(trace.timesteps, np.int64), cutoffs=np.asarray(trace.cutoffs, np.int64),
                       weights=np.asarray(trace.weights, np.float64))


def initial_noise(seed: int, horizon: int, action_dim: int) -> "Any":
    """``x_T`` of shape (1, N, Da): the first draw of ``torch.Generator().manual_seed(seed)`` (CPU)."""
    import torch

    g = torch.Generator().manual_seed(int(seed))
    return torch.randn((1, horizon, action_dim), generator=g)


def compute_traces(pair: PolicySet, observation: Observation, seed: int,
                   progress: Callable[[float, str], None] | None = None) -> TraceSet:
    """Trace every policy of ``pair``, in order, from the same ``x_T``; ``progress(fraction, message)`` before each."""
    import torch

    cfg = pair.cfg
    x_T = initial_noise(seed, cfg.horizon, cfg.action_dim)
    out: dict[str, PolicyTrace] = {}
    for i, (name, policy) in enumerate(pair.policies.items()):
        if progress is not None:
            progress(i / len(pair.policies), f"tracing {name.upper()}")
        t0 = time.perf_counter()
        with torch.no_grad():
            res = policy.predict_action(observation.batch(), trace=True, initial_noise=x_T.to(policy.device),
                                        generator=torch.Generator(device=policy.device).manual_seed(int(seed)))
        out[name] = _policy_trace(name, pair.label(name), policy, res.trace, time.perf_counter() - t0)
    if progress is not None:
        progress(1.0, "done")
    return TraceSet(out, int(seed), observation, x_T[0].numpy())


# ------------------------------------------------------------------ untrained-weight inputs
LOWDIM_KEYS = ("agent_pos", "object_state")
"""Observation keys untrained policies are built on (what ``fgo-studio train --obs lowdim`` uses)."""


def untrained_inputs_from_dataset(path: str | os.PathLike) -> tuple[dict[str, tuple[int, ...]], dict[str, Any], int]:
    """``(obs_shapes, stats, action_dim)`` for untrained policies on a dataset's low-dim keys."""
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.data.windows import compute_stats

    with ReplayStore.open(path, mode="r") as store:
        keys = [k for k in LOWDIM_KEYS if k in store.keys()]
        if not keys:
            raise DatasetError(f"{path} has none of the low-dimensional keys {list(LOWDIM_KEYS)} untrained policies use; "
                               f"it has {sorted(store.keys())}")
        shapes = {k: tuple(store.key_info(k)[0]) for k in keys}
        stats = compute_stats(store, ["action", *keys])
        action_dim = int(stats["action"]["min"].shape[0])
    return shapes, stats, action_dim


def untrained_inputs_from_env(env: Any) -> tuple[dict[str, tuple[int, ...]], dict[str, Any], int]:
    """``(obs_shapes, stats, action_dim)`` for untrained policies on the env's low-dim keys (call on the env's thread)."""
    keys = [k for k in LOWDIM_KEYS if k in env.obs_shapes]
    shapes = {k: tuple(env.obs_shapes[k]) for k in keys}
    frame = env.observe()
    box = (np.asarray(env.spec.crop_min), np.asarray(env.spec.crop_max))
    return shapes, default_stats(shapes, 10, {k: frame[k] for k in keys}, box), 10
