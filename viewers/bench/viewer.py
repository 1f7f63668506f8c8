"""``fgo-studio bench viewer``: trace time, step-slider latency and .rrd logging throughput.

1. Trace time: ``predict_action(trace=True)`` of every method of ``--methods`` (default: every
   registered method; the baseline ``registry.DEFAULT_BASELINE`` is always traced), freshly
   initialised weights, Lift low-dim shapes, batch 1, for each preset, best of ``--repeats``
   after one warm-up; each method's time against the baseline's (``ratio_vs_baseline``).
2. Slider latency: an in-process studio (Lift, port 0, no browser) computes both traces in the
   Inspect tab (its default methods), then the step slider is set ``--slider-changes`` times; each change renders in
   the slider's callback. The time is from the value change until the scene and plot updates
   are handed to viser's websocket queue (server side).
3. .rrd throughput: a synthetic point-cloud dataset (``--episodes`` episodes of ``--steps``
   frames, two 512-point clouds per frame) logged with ``fgo-studio log dataset``'s writer.
4. With ``--browser`` (or ``--browser-only``): the studio in headless Chromium with software WebGL
   at ``--browser-viewport``, full and light scene (:mod:`viewers.bench.browser_frames`): the
   frame time and step-text lag while Simulation plays, and Inspect's scrub (key press → the
   new step on the page), p50/p95, and the ratios light/full of the same run.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from fgo_studio.bench.sampling import bench_methods, registered_methods
from fgo_studio.registry import DEFAULT_BASELINE, method_label, method_names


@dataclass(frozen=True)
class BenchViewerArgs:
    """Benchmark the Inspect tab and the Rerun logger."""

    presets: tuple[str, ...] = ("cpu-small", "paper")
    """Network presets whose trace time is measured."""
    methods: tuple[registered_methods(), ...] = field(default_factory=method_names)
    """Methods whose trace time is measured (default: every registered method); the baseline is always traced."""
    repeats: int = 3
    """Timed traces per policy and preset (the best is reported)."""
    slider_changes: int = 200
    """Step-slider changes timed in the studio."""
    episodes: int = 50
    """Episodes of the synthetic point-cloud dataset for the .rrd throughput."""
    steps: int = 100
    """Frames per episode of that dataset."""
    points: int = 512
    threads: int | None = 1
    """torch CPU threads."""
    skip_studio: bool = False
    """Skip the slider latency (no robosuite scene)."""
    json: bool = False
    """Also print one JSON line."""
    browser: bool = False
    """Also time the studio in headless Chromium (software WebGL), full and light scene (viewers.bench.browser_frames)."""
    browser_only: bool = False
    """Run only the browser part (no traces, slider or .rrd)."""
    browser_viewport: tuple[int, int] = (1400, 900)
    """Browser window size [px] for --browser."""
    browser_seconds: float = 15.0
    """Seconds of Simulation playback timed per scene for --browser."""
    browser_scrubs: int = 10
    """Inspect step-slider key presses timed per scene for --browser."""
    workflow: bool = False
    """Also time the studio workflow (viewers.bench.workflow): start command to a usable page, and the
    Replay frame rate alone and while two trainings (the baseline and registry.DEFAULT_METHOD) run."""


SHAPES = {"agent_pos": (16,), "object_state": (10,)}


def trace_times(preset: str, repeats: int, methods: Sequence[str] | None = None) -> dict:
    """Best-of-``repeats`` seconds of one traced sampling per method, network evaluations, and
    each method's seconds against the baseline's; ``methods`` as :func:`fgo_studio.bench.sampling.bench_methods`.

    Returns ``{"seconds": {m: s}, "evals": {m: n}, "ratio_vs_baseline": {m: r}}`` plus the flat
    ``<m>_s`` and ``<m>_evals`` of earlier versions (``dp3_s``, ``fgo_evals``, ...)."""
    from viewers.inspect import traces as ins

    names = bench_methods(methods)
    rng = np.random.default_rng(0)
    frame = {k: rng.uniform(-1, 1, s).astype(np.float32) for k, s in SHAPES.items()}
    obs = ins.Observation({k: np.stack([v, v]) for k, v in frame.items()}, "bench")
    stats = ins.default_stats(SHAPES, 10, obs.obs, (np.array([-0.3, -0.3, 0.8]), np.array([0.3, 0.3, 1.25])))
    policies = ins.load_policies([(m, None, m) for m in names], obs_shapes=SHAPES, action_dim=10, stats=stats, preset=preset)
    ins.compute_traces(policies, obs, 0)  # warm-up (a branch-mode choice, allocator)
    best = {m: float("inf") for m in names}
    evals: dict[str, int] = {}
    for r in range(repeats):
        tp = ins.compute_traces(policies, obs, r)
        for name, t in tp.traces.items():
            best[name] = min(best[name], t.seconds)
            evals[name] = t.n_network_evaluations
    out: dict = {"seconds": best, "evals": evals,
                 "ratio_vs_baseline": {m: best[m] / best[DEFAULT_BASELINE] for m in names}}
    for m in names:
        out[f"{m}_s"] = best[m]
    for m in names:
        out[f"{m}_evals"] = evals[m]
    return out


def slider_latency(changes: int) -> dict[str, float]:
    """p50 / p95 / max [ms] of step-slider changes in the Inspect tab of an in-process studio."""
    from viewers.studio.app import StudioApp

    with tempfile.TemporaryDirectory() as ws:
        app = StudioApp(task="lift", port=0, verbose=False, workspace=ws)
        try:
            ins = app.panel("Inspect")
            tp = ins.request().result(timeout=600)
            ins.render_ms.clear()
            n = tp.n_steps
            for i in range(changes):
                ins.slider.value = (i + 1) % n  # every change moves to another step
            ms = np.asarray(ins.render_ms)
        finally:
            app.close()
    return {"p50_ms": float(np.percentile(ms, 50)), "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max()),
            "changes": int(len(ms))}


def rrd_throughput(episodes: int, steps: int, points: int) -> dict[str, float]:
    """Seconds, MB/s (file bytes) and frames/s of logging a synthetic point-cloud dataset."""
    from fgo_studio.data.store import ReplayStore
    from trainers.synthetic import synthetic_episode
    from viewers.rerun.data import write_dataset_rrd

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "pc.zarr"
        rng = np.random.default_rng(0)
        store = ReplayStore.create(path, {"task": "synthetic", "control_rate": 20, "action_space": "abs_pose_6d", "source": "synthetic"})
        try:
            for _ in range(episodes):
                ep = synthetic_episode(steps, rng)
                for cam in ("frontview", "robot0_eye_in_hand"):
                    ep[f"point_cloud_{cam}"] = rng.uniform(-0.3, 0.3, (steps, points, 3)).astype(np.float32)
                store.append_episode(ep)
        finally:
            store.close()
        info = write_dataset_rrd(Path(d) / "data.rrd", path)
    return {"seconds": info["seconds"], "mb": info["bytes"] / 1e6, "mb_per_s": info["bytes"] / 1e6 / info["seconds"],
            "frames": info["frames"], "frames_per_s": info["frames"] / info["seconds"]}


def main(argv: list[str], prog: str) -> int:
    import tyro

    a = tyro.cli(BenchViewerArgs, args=argv, prog=prog)
    import torch

    from fgo_studio.config import NETWORK_PRESETS
    from fgo_studio.errors import ConfigError

    bad = [p for p in a.presets if p not in NETWORK_PRESETS]
    if bad:
        raise ConfigError(f"unknown presets {bad}; available: {sorted(NETWORK_PRESETS)}")
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.browser_only:
        return _browser_part(a)
    methods = bench_methods(a.methods)
    out: dict = {"bench": "viewer", "torch_threads": torch.get_num_threads(), "methods": list(methods),
                 "baseline": DEFAULT_BASELINE, "trace": {}}
    for p in a.presets:
        out["trace"][p] = trace_times(p, a.repeats, methods)
    if not a.skip_studio:
        out["slider"] = slider_latency(a.slider_changes)
    out["rrd"] = rrd_throughput(a.episodes, a.steps, a.points)

    print(f"bench viewer: torch threads {out['torch_threads']}, batch 1, untrained weights, Lift low-dim shapes")
    heads = [f"{method_label(m)} trace (s)" for m in methods]
    evals_head = "evals " + "/".join(method_label(m) for m in methods)
    ratio_head = [f"{method_label(m)}/{method_label(DEFAULT_BASELINE)}" for m in methods if m != DEFAULT_BASELINE]
    print(f"{'preset':<10} " + " ".join(f"{h:>14}" for h in heads) + f" {evals_head:>14} " + " ".join(f"{h:>10}" for h in ratio_head))
    for p, t in out["trace"].items():
        ev = "/".join(str(t["evals"][m]) for m in methods)
        print(f"{p:<10} " + " ".join(f"{t['seconds'][m]:>14.3f}" for m in methods) + f" {ev:>14} "
              + " ".join(f"{t['ratio_vs_baseline'][m]:>10.3f}" for m in methods if m != DEFAULT_BASELINE))
    if "slider" in out:
        s = out["slider"]
        print(f"step slider → scene and plots sent (cpu-small, {s['changes']} changes): p50 {s['p50_ms']:.1f} ms, "
              f"p95 {s['p95_ms']:.1f} ms, max {s['max_ms']:.1f} ms (target p95 <= 50 ms)")
    r = out["rrd"]
    print(f".rrd logging, {a.episodes} episodes x {a.steps} frames, 2 x {a.points}-point clouds: {r['mb']:.1f} MB in "
          f"{r['seconds']:.2f} s = {r['mb_per_s']:.1f} MB/s, {r['frames_per_s']:.0f} frames/s")
    if a.workflow:
        from viewers.bench.workflow import replay_rate_under_training, time_to_usable_page

        out["page"] = time_to_usable_page()
        out["replay"] = replay_rate_under_training()
        for i, r in enumerate(out["page"]):
            print(f"start command → URL {r['url_s']:.1f} s, → usable page (tabs shown) {r['usable_page_s']:.1f} s "
                  f"({'cold' if i == 0 else 'warm'} run {i + 1})")
        rr = out["replay"]
        print(f"Replay playback: {rr['alone_fps']:.1f} frames/s alone, {rr['two_trainings_fps']:.1f} frames/s with "
              f"{rr['trainings_running']} trainings running (ratio {rr['ratio']:.2f}; control rate 20 Hz)")
    if a.browser:
        from viewers.bench.browser_frames import browser_frames, report_lines

        out["browser"] = browser_frames(a.browser_viewport, a.browser_seconds, a.browser_scrubs)
        print("\n".join(report_lines(out["browser"])))
    if a.json:
        print(json.dumps(out))
    return 0


def _browser_part(a: BenchViewerArgs) -> int:
    """``--browser-only``: the browser figures and, with ``--json``, one JSON line."""
    from viewers.bench.browser_frames import browser_frames, report_lines

    out = {"bench": "viewer", "browser": browser_frames(a.browser_viewport, a.browser_seconds, a.browser_scrubs)}
    print("\n".join(report_lines(out["browser"])))
    if a.json:
        print(json.dumps(out))
    return 0
