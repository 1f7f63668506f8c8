"""``fgo-studio log trace | dataset | eval``: write ``.rrd`` files headlessly (open them with ``rerun FILE.rrd``).

Entity paths and timelines: ``docs/rerun.md``. Every file is written atomically (a temporary file
renamed at the end), so bad input or an error leaves no partial ``.rrd`` behind.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import tyro

from fgo_studio.errors import ConfigError


@dataclass(frozen=True)
class LogTraceArgs:
    """Trace checkpoints of any registered methods from the same x_T on one observation and log every reverse step."""

    out: str = "trace.rrd"
    """Output .rrd file."""
    ckpt: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """NAME=PATH, repeated, in display order (the first is the reference): a checkpoint (.pt) of
    any registered method under the entry name NAME; NAME=untrained gives freshly initialised
    weights of the registered method NAME. Without --ckpt: DP3 beside FGO (--dp3 / --fgo)."""
    dp3: str | None = None
    """Shorthand for --ckpt dp3=PATH (DP3 checkpoint; omitted = untrained weights)."""
    fgo: str | None = None
    """Shorthand for --ckpt fgo=PATH (FGO checkpoint; omitted = untrained weights)."""
    dataset: str | None = None
    """Take the observation from this dataset (with --episode and --frame)."""
    episode: int = 0
    frame: int = 0
    task: str | None = None
    """Or take it from a fresh simulator scene of this task, reset with --sim-seed."""
    sim_seed: int = 0
    seed: int = 0
    """Seed of the initial noise x_T (the same for both policies)."""
    preset: Literal["cpu-small", "paper"] = "cpu-small"
    """Network size of untrained weights."""
    threads: int | None = 1
    """torch CPU threads."""


UNTRAINED_WORD = "untrained"


def checkpoint_specs(a: LogTraceArgs) -> list[tuple[str, str | None, str | None]]:
    """``(entry name, path or None, method or None)`` of every entry ``a`` names (see
    :func:`viewers.inspect.traces.load_policies`); raises ``ConfigError`` on a malformed ``--ckpt``."""
    from fgo_studio.registry import DEFAULT_BASELINE, DEFAULT_METHOD, get_method

    specs: list[tuple[str, str | None, str | None]] = []
    for item in a.ckpt:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"--ckpt takes NAME=PATH (or NAME=untrained for a registered method), got {item!r}")
        if path == UNTRAINED_WORD:
            specs.append((name, None, get_method(name).name))
        else:
            specs.append((name, path, None))
    if a.dp3 is not None or a.fgo is not None or not specs:
        pair = [(DEFAULT_BASELINE, a.dp3, DEFAULT_BASELINE), (DEFAULT_METHOD, a.fgo, DEFAULT_METHOD)]
        taken = {n for n, _, _ in specs}
        specs = [s for s in pair if s[0] not in taken and (s[1] is not None or not specs)] + specs
    return specs


def trace_pair_from_args(a: LogTraceArgs):
    """Load the policies and the observation named by ``a`` and trace them all from one x_T
    (returns a :class:`~viewers.inspect.traces.TraceSet`)."""
    import torch

    from fgo_studio.config import is_point_cloud_key
    from viewers.inspect import traces as ins

    if a.threads:
        torch.set_num_threads(a.threads)
    if (a.dataset is None) == (a.task is None):
        raise ConfigError("give exactly one observation source: --dataset PATH (--episode E --frame F) or --task NAME (--sim-seed S)")
    env = None
    try:
        shapes = stats = None
        action_dim = 10
        specs = checkpoint_specs(a)
        if all(path is None for _, path, _ in specs):
            if a.dataset is not None:
                shapes, stats, action_dim = ins.untrained_inputs_from_dataset(a.dataset)
            else:
                from fgo_studio.sim import make_env

                env = make_env(a.task, obs_mode="lowdim", seed=a.sim_seed)
                env.reset(seed=a.sim_seed)
                shapes, stats, action_dim = ins.untrained_inputs_from_env(env)
        pair = ins.load_policies(specs, obs_shapes=shapes, action_dim=action_dim, stats=stats, preset=a.preset)
        keys = list(pair.cfg.obs_shape_dict)
        if a.dataset is not None:
            obs = ins.observation_from_dataset(a.dataset, a.episode, a.frame, keys, pair.cfg.n_obs_steps)
        else:
            if env is None:
                from fgo_studio.sim import make_env

                mode = "pointcloud" if any(is_point_cloud_key(k) for k in keys) else "lowdim"
                env = make_env(a.task, obs_mode=mode, seed=a.sim_seed)
                env.reset(seed=a.sim_seed)
            obs = ins.observation_from_env(env, keys, pair.cfg.n_obs_steps, f"sim {a.task} seed {a.sim_seed}")
        return ins.compute_traces(pair, obs, a.seed)
    finally:
        if env is not None:
            env.close()


def trace_main(argv: list[str], prog: str) -> int:
    a = tyro.cli(LogTraceArgs, args=argv, prog=prog)
    from viewers.rerun.log import atomic_rrd_check, write_trace_rrd

    atomic_rrd_check(a.out)  # a bad --out fails before minutes of work
    pair = trace_pair_from_args(a)
    path = write_trace_rrd(a.out, pair)
    ts = list(pair.traces.values())
    print(f"wrote {path}: " + ", ".join(f"{t.name.upper()} {t.n_steps} reverse steps ({t.n_network_evaluations} network evaluations, "
                                        f"{t.seconds:.2f} s)" for t in ts) + f"; open it with: rerun {path}")
    return 0


@dataclass(frozen=True)
class LogDatasetArgs:
    """Log a dataset's episodes: point clouds, end-effector path, actions, per-episode DCT spectrum, ATV, JerkRMS."""

    path: tyro.conf.Positional[str]
    """The zarr dataset."""
    out: str = "data.rrd"
    episodes: tuple[int, ...] | None = None
    """Episode indices to log (default: all)."""
    max_points: int | None = None
    """Log at most this many points per cloud (default: all)."""


@dataclass(frozen=True)
class LogEvalArgs:
    """Log an evaluation results file (fgo-studio eval --out RESULTS): per-episode metrics per checkpoint."""

    results: tyro.conf.Positional[str]
    """The results JSON written by fgo-studio eval --out."""
    out: str = "eval.rrd"


def dataset_main(argv: list[str], prog: str) -> int:
    a = tyro.cli(LogDatasetArgs, args=argv, prog=prog)
    from viewers.rerun.log import atomic_rrd_check
    from viewers.rerun.data import write_dataset_rrd

    atomic_rrd_check(a.out)
    info = write_dataset_rrd(a.out, a.path, episodes=a.episodes, max_points=a.max_points)
    print(f"wrote {a.out}: {info['episodes']} episodes, {info['frames']} frames, {info['bytes'] / 1e6:.1f} MB "
          f"in {info['seconds']:.2f} s; open it with: rerun {a.out}")
    return 0


def eval_main(argv: list[str], prog: str) -> int:
    a = tyro.cli(LogEvalArgs, args=argv, prog=prog)
    from viewers.rerun.log import atomic_rrd_check
    from viewers.rerun.data import write_eval_rrd

    atomic_rrd_check(a.out)
    info = write_eval_rrd(a.out, a.results)
    print(f"wrote {a.out}: {info['checkpoints']} checkpoints x {info['episodes']} episodes; open it with: rerun {a.out}")
    return 0
