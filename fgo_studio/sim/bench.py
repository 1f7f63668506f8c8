"""``fgo-studio bench sim``: simulation, rendering and point-cloud throughput on this machine.

Prints a table, then (with ``--json``) one JSON line as the last stdout line (table on stderr).
Figures: control steps/s without rendering, with low-dim observations and with point-cloud
observations (depth-only, all task cameras); per-camera depth render, back-projection + crop
and farthest-point-sampling times; optionally robosuite's own camera observations (RGB + depth,
reflections on) for comparison; and the time to record noisy expert episodes with point clouds.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass

from fgo_studio.sim.tasks import DEFAULT_TASK


@dataclass(frozen=True)
class SimBenchConfig:
    """Benchmark the simulator and the observation pipeline."""

    task: str = DEFAULT_TASK
    """Task registry key (see fgo_studio.sim.TASKS)."""
    steps: int = 100
    """Control steps per stepping measurement."""
    episodes: int = 2
    """Noisy expert episodes recorded with point clouds (0 skips); also extrapolated to 50."""
    robosuite_cameras: bool = False
    """Also time robosuite's own camera observations (RGB + depth, reflections on, 84x84)."""
    json: bool = False
    """Print one machine-readable JSON line last (the table then goes to stderr)."""


def _rate(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t)


def _ms(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return 1e3 * (time.perf_counter() - t) / n


def _robosuite_camera_step_s(spec, n: int, reflections: bool = True) -> float:
    """Seconds per step of robosuite with its own camera observations (the original smoke test:
    84x84 depth from every task camera, RGB too, floor reflection on)."""
    import numpy as np
    import robosuite as suite

    from fgo_studio.sim.env import osc_absolute_controller_config

    env = suite.make(
        spec.import_env(), robots="Panda", controller_configs=osc_absolute_controller_config(),
        has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True, camera_names=list(spec.cameras),
        camera_depths=True, camera_heights=84, camera_widths=84, control_freq=int(spec.control_freq), hard_reset=False,
    )
    obs = env.reset()
    if not reflections:
        env.sim.model._model.mat_reflectance[:] = 0.0
    from scipy.spatial.transform import Rotation

    a = np.r_[obs["robot0_eef_pos"], Rotation.from_quat(obs["robot0_eef_quat_site"]).as_rotvec(), -1.0]
    env.step(a)
    t = time.perf_counter()
    for _ in range(n):
        env.step(a)
    dt = (time.perf_counter() - t) / n
    env.close()
    return dt


def main(argv: list[str], prog: str) -> int:
    import tyro

    cfg = tyro.cli(SimBenchConfig, args=argv, prog=prog)
    import numpy as np
    from tqdm import tqdm

    from fgo_studio.sim import get_task, make_env
    from fgo_studio.sim.experts import expert_tasks, make_expert
    from fgo_studio.sim.gl import ensure_headless_gl
    from fgo_studio.sim.human_noise import HumanNoise
    from fgo_studio.sim.pointcloud import crop_to_box, farthest_point_sample
    from fgo_studio.sim.rollout import record_episode

    spec = get_task(cfg.task)
    backend = ensure_headless_gl()
    res: dict = {"task": spec.name, "gl": backend, "camera_sizes": {c: spec.size_of(c) for c in spec.cameras}, "cameras": list(spec.cameras),
                 "n_points": spec.n_points}
    bar = tqdm(total=5 + (1 if cfg.robosuite_cameras else 0) + cfg.episodes, desc="bench sim", file=sys.stderr)

    t = time.perf_counter()
    env = make_env(spec.name, obs_mode="pointcloud", seed=0)
    res["make_env_s"] = time.perf_counter() - t
    res["reset_ms"] = _ms(lambda: env.reset(seed=1), 5)
    hold = env.current_action()
    res["steps_per_s_no_render"] = _rate(lambda: env.step(hold, observe=False), cfg.steps)
    bar.update()
    res["steps_per_s_lowdim_obs"] = _rate(
        lambda: (env.step(hold, observe=False), env.pipeline.agent_pos(), env.pipeline.object_state()), cfg.steps
    )
    bar.update()
    res["steps_per_s_pointcloud"] = _rate(lambda: env.step(hold), max(10, cfg.steps // 2))
    bar.update()
    cams = env.pipeline.cameras
    lo, hi = spec.crop_box
    per_cam = {}
    for c in spec.cameras:
        render = _ms(lambda: cams.depth(c), 10)
        world = cams.world_points(c)
        crop = _ms(lambda: crop_to_box(cams.world_points(c), lo, hi), 10) - render
        pts = crop_to_box(world, lo, hi)
        fps = _ms(lambda: farthest_point_sample(pts, spec.n_points), 10)
        per_cam[c] = {"render_ms": render, "backproject_crop_ms": max(crop, 0.0), "fps_ms": fps, "points_in_box": int(len(pts))}
    res["per_camera"] = per_cam
    res["fps_ms_total"] = sum(v["fps_ms"] for v in per_cam.values())
    bar.update()
    env.close()
    bar.update()
    if cfg.robosuite_cameras and not spec.env_factory:  # robosuite's own camera observations (robosuite tasks only)
        res["robosuite_camera_obs_step_s"] = _robosuite_camera_step_s(spec, 10)
        res["robosuite_camera_obs_no_reflection_step_s"] = _robosuite_camera_step_s(spec, 10, reflections=False)
        bar.update()
    if cfg.episodes > 0 and spec.name in expert_tasks():
        env = make_env(spec.name, obs_mode="lowdim", seed=0)
        expert = make_expert(spec.name)
        t = time.perf_counter()
        steps, wins = 0, 0
        for i in range(cfg.episodes):
            noise = HumanNoise() if not spec.env_factory else None  # the noise acts on the arm's 10-D action
            ep, ok = record_episode(env, expert, noise=noise, rng=np.random.default_rng(i), render=True, seed=i)
            steps += len(ep["action"])
            wins += ok
            bar.update()
        dt = time.perf_counter() - t
        env.close()
        res.update(episodes=cfg.episodes, episodes_success=wins, episode_steps_mean=steps / cfg.episodes,
                   record_pc_s_per_episode=dt / cfg.episodes, record_pc_50_episodes_min=50 * dt / cfg.episodes / 60)
    bar.close()

    out = sys.stderr if cfg.json else sys.stdout
    rows = [
        ("GL backend", res["gl"]),
        ("make_env [s]", f"{res['make_env_s']:.2f}"),
        ("reset (hard_reset=False) [ms]", f"{res['reset_ms']:.1f}"),
        ("steps/s, no rendering (target >= 60)", f"{res['steps_per_s_no_render']:.1f}"),
        ("steps/s, low-dim observations", f"{res['steps_per_s_lowdim_obs']:.1f}"),
        (f"steps/s, point clouds, {len(spec.cameras)} cameras (target >= 10)", f"{res['steps_per_s_pointcloud']:.1f}"),
    ]
    for c, v in per_cam.items():
        rows.append((f"  {c} {spec.size_of(c)}px: depth render / crop / FPS [ms], points in box",
                     f"{v['render_ms']:.1f} / {v['backproject_crop_ms']:.1f} / {v['fps_ms']:.1f}, {v['points_in_box']}"))
    if "robosuite_camera_obs_step_s" in res:
        rows.append(("robosuite camera obs (RGB+depth 84px, reflections) [s/step]", f"{res['robosuite_camera_obs_step_s']:.3f}"))
        rows.append(("robosuite camera obs (RGB+depth 84px, no reflection) [s/step]",
                     f"{res['robosuite_camera_obs_no_reflection_step_s']:.3f}"))
    if "record_pc_s_per_episode" in res:
        rows.append((f"noisy expert episode with point clouds [s] ({wins}/{cfg.episodes} ok)", f"{res['record_pc_s_per_episode']:.1f}"))
        how = "measured" if cfg.episodes == 50 else f"extrapolated from {cfg.episodes}"
        rows.append((f"  50 such episodes, {how} [min] (target < 30)", f"{res['record_pc_50_episodes_min']:.1f}"))
    w = max(len(r[0]) for r in rows)
    print(f"bench sim: task {spec.name}", file=out)
    for k, v in rows:
        print(f"  {k.ljust(w)}  {v}", file=out)
    if cfg.json:
        print(json.dumps(res))
    return 0
