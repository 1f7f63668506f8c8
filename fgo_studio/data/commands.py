"""CLI commands of the data layer: ``generate``, ``dataset info``, ``dataset verify``, ``dataset render``,
``dataset import-robosuite``, ``dataset migrate``, ``dataset adopt``, ``dataset export-dp3``, ``experts import-dapg``
(entry points in ``pyproject.toml``).

Each is ``main(argv, prog) -> int`` with a frozen dataclass parsed by tyro; heavy modules are
imported inside. Bad input raises ``DatasetError``/``ConfigError``, which the front door prints
as one line (exit code 2).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Literal

import tyro

from fgo_studio.sim.tasks import DEFAULT_TASK


@dataclass(frozen=True)
class GenerateConfig:
    """Record scripted-expert demonstrations into a zarr dataset (run again to resume)."""

    task: str = DEFAULT_TASK
    """Task registry key (fgo_studio.sim.tasks; every task has a scripted expert, and the Adroit tasks take --expert dapg:FILE.npz)."""
    episodes: int = 50
    """Total successful episodes the dataset should hold."""
    noise: Literal["human", "none"] = "none"
    """'human' adds the human-likeness noise model to the expert's commands."""
    seed: int = 0
    """Base seed; episode i uses a seed derived from (seed, i, attempt)."""
    out: str = "data/lift.zarr"
    """Dataset folder (created, or resumed when it exists)."""
    obs: Literal["pointcloud", "lowdim", "none"] = "pointcloud"
    """Observations recorded live: point clouds plus the low-dim keys (DP3 is a point-cloud method), low-dim only
    (faster on a CPU), or none (render later with 'fgo-studio dataset render')."""
    points: int = 0
    """Points per camera with --obs pointcloud (0 = the task's default)."""
    camera_size: int = 0
    """Depth image side in pixels with --obs pointcloud (0 = the task's default)."""
    drop_static: bool = False
    """With --obs pointcloud: leave geoms welded to the world (table, bins, the robot's mount) out
    of the clouds, so the points fall on the arm and the objects."""
    progress: bool = True
    """Show a progress bar."""
    expert: str = ""
    """Demonstrator: empty for the task's scripted expert, or 'dapg:PATH.npz' for a DAPG policy
    converted by 'fgo-studio experts import-dapg' (Adroit tasks)."""


@dataclass(frozen=True)
class InfoConfig:
    """Show a dataset's episodes, steps, keys and shapes, task and noise."""

    path: tyro.conf.Positional[str]
    """Dataset folder."""
    json: bool = False
    """Also print one machine-readable JSON line (the last stdout line)."""
    check: bool = False
    """Also read every chunk (as 'fgo-studio dataset verify' does): one line per problem, exit code 2 when any."""


@dataclass(frozen=True)
class VerifyConfig:
    """Read every chunk of a dataset: present, decodable, no NaN/inf, arrays and episode_ends consistent (exit 2 on a problem)."""

    path: tyro.conf.Positional[str]
    """Dataset folder."""


@dataclass(frozen=True)
class RenderConfig:
    """Rebuild observations (point clouds, proprioception) of a dataset from its stored states; resumes."""

    path: tyro.conf.Positional[str]
    """Dataset folder."""
    cameras: tuple[str, ...] = ()
    """Camera names (default: the task's cameras)."""
    points: int = 0
    """Points per camera (0 = the task's default)."""
    camera_size: int = 0
    """Depth image side in pixels (0 = the task's default)."""
    obs: Literal["pointcloud", "lowdim"] = "pointcloud"
    """'pointcloud' renders agent_pos and point_cloud_<camera>; 'lowdim' agent_pos and object_state."""
    force: bool = False
    """Render again keys that are already complete with the same shape."""
    drop_static: bool | None = None
    """Leave geoms welded to the world (table, bins, the robot's mount) out of the clouds (True) or
    keep them (False); clouds recorded with the other setting are rendered again. Default: as the
    dataset's clouds were rendered (off for a dataset without clouds)."""
    progress: bool = True


@dataclass(frozen=True)
class ImportConfig:
    """Import a robosuite demo.hdf5 (collect_human_demonstrations) or a robomimic hdf5 into a zarr dataset."""

    demo: tyro.conf.Positional[str]
    """robosuite demo.hdf5 or robomimic hdf5 file."""
    out: tyro.conf.Positional[str]
    """Dataset folder to create (or resume)."""
    obs: Literal["lowdim", "pointcloud", "none"] = "lowdim"
    """Observations rebuilt while importing (point clouds can also be rendered later)."""
    progress: bool = True


@dataclass(frozen=True)
class MigrateConfig:
    """Upgrade a dataset to the current schema in place (crash-safe: a kill leaves the old or the new)."""

    path: tyro.conf.Positional[str]
    """Dataset folder."""


@dataclass(frozen=True)
class ExportDP3Config:
    """Write a dataset in DP3's key names: point_cloud, state (= proprioception), action, meta/episode_ends."""

    src: tyro.conf.Positional[str]
    """Dataset folder to read."""
    dst: tyro.conf.Positional[str]
    """DP3 zarr folder to create."""
    camera: str = ""
    """Export only this camera's cloud (default: the only one, or all merged)."""
    merge_cameras: bool = False
    """Concatenate every camera's cloud into one (the default when there are several)."""
    points: int = 0
    """Points per frame after farthest-point sampling (0 = keep all)."""
    with_rgb: bool = False
    """Write xyz + colour (T, N, 6); needs colour in the source (clouds rendered from depth have none)."""
    progress: bool = True


@dataclass(frozen=True)
class AdoptConfig:
    """Commit episodes another writer (e.g. DP3's ReplayBuffer.add_episode) appended beyond the commit point."""

    path: tyro.conf.Positional[str]
    """Dataset folder."""


def describe(path: str, check_chunks: bool = True) -> dict:
    """Summary of the dataset at ``path`` as a JSON-ready dict (raises ``DatasetError``).

    ``check_chunks=False`` opens without refusing a missing chunk (``info --check`` lists them after).
    """
    from fgo_studio.data.store import ReplayStore

    class _Store(ReplayStore):
        _check_chunks = check_chunks

    s = _Store.open(path, mode="r")
    lengths = s.episode_lengths
    keys = {}
    for k in s.keys():
        shape, dtype = s.key_info(k)
        keys[k] = {"shape": list(shape), "dtype": str(dtype)}
    a = s.attrs
    return {
        "path": path, "format": s.format, "task": a.get("task"), "source": a.get("source"), "noise": a.get("noise", {}).get("kind"),
        "control_rate": a.get("control_rate"), "action_space": a.get("action_space"),
        "schema_version": a.get("schema_version"), "n_episodes": s.n_episodes, "n_steps": s.n_steps,
        "episode_length": {"min": int(lengths.min()) if len(lengths) else 0, "max": int(lengths.max()) if len(lengths) else 0,
                           "mean": float(lengths.mean()) if len(lengths) else 0.0},
        "keys": keys, "partial_keys": s.partial_keys(),
    }


def _print_report(r) -> int:
    """Print a :class:`~fgo_studio.data.verify.VerifyReport`: one line per problem and a summary; its exit code."""
    for line in r.problems:
        print(f"{r.path}: {line}")
    if r.problems:
        print(f"{r.path}: {len(r.problems)} problem(s) found ({r.chunks} chunks read)")
        return 2
    print(f"{r.path}: ok ({r.n_episodes} episodes, {r.n_steps} steps, {len(r.keys)} arrays, {r.chunks} chunks read)")
    return 0


def verify_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(VerifyConfig, args=argv, prog=prog)
    from fgo_studio.data.verify import verify_dataset

    return _print_report(verify_dataset(cfg.path))


def info_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(InfoConfig, args=argv, prog=prog)
    d = describe(cfg.path, check_chunks=not cfg.check)
    rows = [("path", d["path"]), ("format", d["format"] + (" (read-only; no simulator state)" if d["format"] == "dp3" else "")), ("task", d["task"]), ("source", d["source"]), ("noise", d["noise"]),
            ("control rate [Hz]", d["control_rate"]), ("action space", d["action_space"]),
            ("schema version", d["schema_version"]), ("episodes", d["n_episodes"]), ("steps", d["n_steps"]),
            ("episode length min/mean/max", f"{d['episode_length']['min']} / {d['episode_length']['mean']:.1f} / {d['episode_length']['max']}")]
    w = max(len(r[0]) for r in rows)
    for name, val in rows:
        print(f"{name:<{w}}  {val}")
    print("\nkey" + " " * 29 + "shape per step      dtype")
    for k, v in d["keys"].items():
        print(f"{k:<32}{str(tuple(v['shape'])):<20}{v['dtype']}")
    for k, n in d["partial_keys"].items():
        print(f"{k:<32}(partial: {n} of {d['n_episodes']} episodes rendered)")
    rc = 0
    if cfg.check:
        from fgo_studio.data.verify import verify_dataset

        print()
        rc = _print_report(verify_dataset(cfg.path))
    if cfg.json:
        print(json.dumps(d))
    return rc


def generate_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(GenerateConfig, args=argv, prog=prog)
    from fgo_studio.data.generate import generate_dataset

    r = generate_dataset(cfg.task, cfg.episodes, cfg.noise, cfg.seed, cfg.out, cfg.obs, progress=cfg.progress,
                         n_points=cfg.points or None, camera_size=cfg.camera_size or None, drop_static=cfg.drop_static,
                         expert_spec=cfg.expert)
    print(f"{r['path']}: {r['n_episodes']} episodes ({r['new_episodes']} new, {r['failed_attempts']} failed expert attempts not saved)")
    return 0


def render_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(RenderConfig, args=argv, prog=prog)
    from fgo_studio.data.render import render_dataset

    done = render_dataset(cfg.path, cfg.cameras or None, cfg.points or None, cfg.camera_size or None, cfg.obs,
                          force=cfg.force, progress=cfg.progress, drop_static=cfg.drop_static)
    print(f"{cfg.path}: rendered " + (", ".join(f"{k} ({n} episodes)" for k, n in done.items() if n) or "nothing new (all keys complete)"))
    return 0


def migrate_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(MigrateConfig, args=argv, prog=prog)
    from fgo_studio.data.migrate import migrate_dataset

    r = migrate_dataset(cfg.path)
    if r["from"] == r["to"]:
        print(f"{cfg.path}: already schema {r['to']}" + (" (finished an interrupted migration)" if r["changed"] else ""))
    else:
        print(f"{cfg.path}: migrated schema {r['from']} -> {r['to']} (MuJoCo state 'state' -> 'sim_state')")
    return 0


def export_dp3_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(ExportDP3Config, args=argv, prog=prog)
    from fgo_studio.data.export_dp3 import export_dp3

    r = export_dp3(cfg.src, cfg.dst, camera=cfg.camera or None, merge_cameras=cfg.merge_cameras,
                   n_points=cfg.points, with_rgb=cfg.with_rgb, progress=cfg.progress)
    print(f"{r['path']}: {r['n_episodes']} episodes, {r['n_steps']} steps; point_cloud {tuple(r['point_cloud'])}, "
          f"state {tuple(r['state_dim'])} (from agent_pos), action {tuple(r['action_dim'])}")
    print(r["note"])
    print("dropped: " + (", ".join(r["dropped"]) or "nothing"))
    return 0


def adopt_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(AdoptConfig, args=argv, prog=prog)
    from fgo_studio.data.store import ReplayStore

    r = ReplayStore.adopt(cfg.path)
    print(f"{cfg.path}: adopted {r['adopted']} episodes; the dataset now holds {r['n_episodes']}")
    if r["demoted"]:
        print(f"rendered keys now partial (run 'fgo-studio dataset render {cfg.path}'): {', '.join(r['demoted'])}")
    if r["ignored_arrays"]:
        print(f"arrays FGO Studio never committed, left as they are: {', '.join(r['ignored_arrays'])}")
    return 0


def import_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(ImportConfig, args=argv, prog=prog)
    from fgo_studio.data.import_robosuite import import_robosuite

    r = import_robosuite(cfg.demo, cfg.out, obs_mode=cfg.obs, progress=cfg.progress)
    print(f"{r['path']}: {r['n_episodes']} episodes of task {r['task']!r} ({r['new_episodes']} new)")
    for what, per_demo in (("actions", r["action_source"]), ("model", r["model_notes"])):
        for note in sorted(set(per_demo.values())):
            demos = [d for d, v in per_demo.items() if v == note]
            print(f"{what}: {note} ({len(demos)} demos{': ' + ', '.join(demos[:5]) if len(demos) < len(per_demo) else ''})")
    if r["splits"]:
        print("splits: " + ", ".join(f"{k} ({len(v)} episodes)" for k, v in sorted(r["splits"].items())))
    return 0


@dataclass(frozen=True)
class ImportDapgConfig:
    """Convert a DAPG policy pickle (aravindr93/hand_dapg, mjrl MLP) to a plain .npz, never running pickled code."""

    file: tyro.conf.Positional[str]
    """The user's DAPG policy pickle, e.g. hammer-v0.pickle."""
    out: str
    """Converted policy (.npz) to write; use it as 'generate --expert dapg:OUT'."""
    task: str = ""
    """Optional: check the sizes fit this Adroit task (adroit_hammer, adroit_door, adroit_pen) and measure its success."""
    episodes: int = 0
    """With --task: episodes of mean-action rollouts to measure (0 = only check the sizes)."""
    seed: int = 0
    """With --episodes: episode i resets with seed + i."""


def import_dapg_main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(ImportDapgConfig, args=argv, prog=prog)
    from fgo_studio.errors import ConfigError
    from fgo_studio.sim.experts import dapg

    if cfg.episodes and not cfg.task:
        raise ConfigError("--episodes measures the policy on a task; add --task adroit_hammer|adroit_door|adroit_pen")
    w = dapg.read_dapg_pickle(cfg.file)
    policy = dapg.DapgPolicy(w)
    if cfg.task:
        dapg.check_task(policy, cfg.task)
    dapg.save_npz(w, cfg.out, source=f"{cfg.file} sha256:{dapg.sha256_of(cfg.file)}")
    print(f"{cfg.out}: DAPG MLP {' -> '.join(map(str, w.layer_sizes))} ({w.nonlinearity}) from {cfg.file}")
    if cfg.task and cfg.episodes:
        r = dapg.evaluate(policy, cfg.task, episodes=cfg.episodes, seed=cfg.seed)
        print(f"{cfg.task} ({r['gym_id']}, horizon {r['horizon']}): success {r['success_dapg']:.0%} over {r['episodes']} episodes "
              f"by the DAPG rule (success on more than {r['success_steps_rule']} steps), {r['success_any']:.0%} on at least one step")
    return 0
