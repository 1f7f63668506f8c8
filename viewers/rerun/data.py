"""Rerun logs of datasets (timeline ``frame``) and evaluation results (timeline ``episode``).

Dataset layout (``frame`` = the dataset's global step index, so episodes follow one another):

- ``dataset/point_cloud/<camera>``: ``Points3D`` (world frame, m) per frame;
- ``dataset/eef``: ``Points3D`` of the end-effector position (``agent_pos[:3]``) per frame;
- ``dataset/eef/pose``: ``Transform3D`` (position and quaternion ``agent_pos[3:7]``, xyzw) with axes;
- ``dataset/action/<dim>``: ``Scalars`` per named action dimension;
- ``dataset/episode_index``: ``Scalars``, the episode each frame belongs to;
- timeline ``episode``: ``dataset/dct`` (``BarChart`` of the episode's action DCT energy per
  frequency, summed over dimensions, mean removed), ``dataset/metrics/{atv, jerk_rms}`` (``Scalars``).

Eval layout (timeline ``episode`` = index into the results' seeds): ``eval/<label>/<metric>``
``Scalars`` for ``success, length, atv, jerk_rms, latency_ms``; ``eval/summary`` a Markdown table.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fgo_studio.errors import DatasetError, FGOStudioError
from viewers.rerun.log import FRAME_TIMELINE, atomic_rrd

EPISODE_TIMELINE = "episode"
EVAL_METRICS = ("success", "length", "atv", "jerk_rms", "latency_ms")


def camera_name(key: str) -> str:
    """``point_cloud_frontview`` → ``frontview`` (``point_cloud`` → ``default``)."""
    return key[len("point_cloud_"):] if key.startswith("point_cloud_") else "default"


def dataset_blueprint(cameras: list[str], dims: list[str]) -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="dataset", contents=["dataset/point_cloud/**", "dataset/eef/**"], name="point clouds"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="dataset/action", name="actions"),
                rrb.BarChartView(origin="dataset/dct", name="episode DCT energy"),
                rrb.TimeSeriesView(origin="dataset/metrics", name="ATV, JerkRMS per episode"),
            ),
        ),
        rrb.TimePanel(timeline=FRAME_TIMELINE, expanded=True),
    )


def write_dataset_rrd(out: str | os.PathLike, path: str | os.PathLike, episodes: Sequence[int] | None = None,
                      max_points: int | None = None) -> dict[str, Any]:
    """Log the dataset at ``path`` to ``out``; returns ``{"episodes", "frames", "bytes", "seconds"}``."""
    import rerun as rr

    from fgo_studio.config import is_point_cloud_key
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.metrics import APPROACH_STEPS, atv, jerk_rms
    from viewers.inspect.chunk_views import dct_energy
    from viewers.inspect.traces import action_dim_names

    t0 = time.perf_counter()
    if max_points is not None and max_points < 1:
        raise DatasetError(f"--max-points must be >= 1, got {max_points}")
    with ReplayStore.open(path, mode="r") as store:
        n = store.n_episodes
        eps = list(range(n)) if episodes is None else [int(e) for e in episodes]
        bad = [e for e in eps if not 0 <= e < n]
        if bad:
            raise DatasetError(f"episodes {bad} out of range; {path} has {n} episodes (0..{n - 1})")
        if not eps:
            raise DatasetError(f"no episodes to log; {path} has {n}")
        keys = store.keys()
        clouds = sorted(k for k in keys if is_point_cloud_key(k))
        dims = action_dim_names(store.key_info("action")[0][0])
        frames = 0
        with atomic_rrd(out, blueprint=dataset_blueprint([camera_name(k) for k in clouds], dims)) as rec:
            rec.log("dataset/eef/pose", rr.TransformAxes3D(0.05), static=True)
            for e in eps:
                sl = store.episode_slice(e)
                T = sl.stop - sl.start
                frames += T
                idx = [rr.TimeColumn(FRAME_TIMELINE, sequence=np.arange(sl.start, sl.stop))]
                for k in clouds:
                    pts = store.read(k, sl.start, sl.stop)[:, :max_points]
                    rec.send_columns(f"dataset/point_cloud/{camera_name(k)}", indexes=idx,
                                     columns=rr.Points3D.columns(positions=pts.reshape(-1, 3).astype(np.float32)).partition([pts.shape[1]] * T))
                if "agent_pos" in keys:
                    ap = store.read("agent_pos", sl.start, sl.stop).astype(np.float32)
                    rec.send_columns("dataset/eef", indexes=idx, columns=rr.Points3D.columns(positions=ap[:, :3]).partition([1] * T))
                    if ap.shape[1] >= 7:  # agent_pos = eef position (3), eef quaternion xyzw (4), ...
                        rec.send_columns("dataset/eef/pose", indexes=idx,
                                         columns=rr.Transform3D.columns(translation=ap[:, :3], quaternion=ap[:, 3:7]))
                action = store.read("action", sl.start, sl.stop).astype(np.float64)
                for d, name in enumerate(dims):
                    rec.send_columns(f"dataset/action/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=action[:, d]))
                rec.send_columns("dataset/episode_index", indexes=idx, columns=rr.Scalars.columns(scalars=np.full(T, float(e))))
                rec.reset_time()
                rec.set_time(EPISODE_TIMELINE, sequence=e)
                rec.log("dataset/dct", rr.BarChart(dct_energy(action - action.mean(axis=0))))
                rec.log("dataset/metrics/atv", rr.Scalars(atv(action, window=APPROACH_STEPS)))
                if "joint_pos" in keys:
                    rec.log("dataset/metrics/jerk_rms", rr.Scalars(jerk_rms(store.read("joint_pos", sl.start, sl.stop), window=APPROACH_STEPS)))
                rec.reset_time()
    return {"episodes": len(eps), "frames": frames, "bytes": Path(out).stat().st_size, "seconds": time.perf_counter() - t0}


def _label(i: int, entry: dict[str, Any]) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(str(entry.get("checkpoint", "checkpoint"))).stem)
    return f"{i:02d}_{entry.get('policy', 'policy')}_{stem}"


def write_eval_rrd(out: str | os.PathLike, results_path: str | os.PathLike) -> dict[str, Any]:
    """Log an evaluation results file to ``out``; returns ``{"checkpoints", "episodes"}``."""
    import rerun as rr
    import rerun.blueprint as rrb

    from trainers.evaluate.runner import format_table, results_rows
    from trainers.run_folder import read_json

    results = read_json(results_path, "evaluation results file")
    if not isinstance(results, dict) or not isinstance(results.get("checkpoints"), list) or not results["checkpoints"]:
        raise FGOStudioError(f"{results_path} is not an evaluation results file: expected a 'checkpoints' list "
                             "(written by fgo-studio eval --out)")
    entries = results["checkpoints"]
    for i, c in enumerate(entries):
        if not isinstance(c, dict) or not isinstance(c.get("episodes"), list):
            raise FGOStudioError(f"{results_path}: checkpoint entry {i} has no 'episodes' list")
    labels = [_label(i, c) for i, c in enumerate(entries)]
    bp = rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(*[rrb.TimeSeriesView(contents=[f"eval/{lb}/{m}" for lb in labels], name=m) for m in EVAL_METRICS]),
        rrb.TextDocumentView(origin="eval/summary", name="summary")), rrb.TimePanel(timeline=EPISODE_TIMELINE))
    with atomic_rrd(out, blueprint=bp) as rec:
        for lb, c in zip(labels, entries):
            eps = c["episodes"]
            idx = [rr.TimeColumn(EPISODE_TIMELINE, sequence=np.arange(len(eps)))]
            for m in EVAL_METRICS:
                try:
                    vals = np.asarray([float(ep[m]) for ep in eps], dtype=np.float64)
                except (KeyError, TypeError, ValueError) as e:
                    raise FGOStudioError(f"{results_path}: an episode of {c.get('checkpoint')} lacks a numeric {m!r} ({e})") from e
                rec.send_columns(f"eval/{lb}/{m}", indexes=idx, columns=rr.Scalars.columns(scalars=vals))
        try:
            table = format_table(results_rows(results))
        except (KeyError, TypeError) as e:
            raise FGOStudioError(f"{results_path}: the aggregate metrics are missing or malformed ({e})") from e
        rec.log("eval/summary", rr.TextDocument(table, media_type=rr.MediaType.MARKDOWN), static=True)
    return {"checkpoints": len(entries), "episodes": max(len(c["episodes"]) for c in entries)}
