"""Tiny DP3 and FGO checkpoints trained inside the tests, and readers of .rrd files."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

INFERENCE_STEPS = 4
"""Reverse steps of the tiny checkpoints (not the default 10, so a test sees it is read from them)."""


def train_tiny_pair(root: Path, dataset: str | None = None, steps: int = 3) -> tuple[str, str, str]:
    """Train a DP3 and an FGO policy for ``steps`` steps on a synthetic low-dim dataset.

    Returns ``(dataset, dp3_checkpoint, fgo_checkpoint)``.
    """
    from trainers.synthetic import make_synthetic_store
    from trainers.train.loop import train
    from trainers.train.config import TrainConfig

    ds = dataset or make_synthetic_store(root / "ds.zarr", n_episodes=3, T=24, seed=0)
    out = []
    for policy in ("dp3", "fgo"):
        cfg = TrainConfig(dataset=ds, out=str(root / policy), policy=policy, steps=steps, batch_size=4, down_dims=(16, 32),
                          num_inference_steps=INFERENCE_STEPS, val_every=0, ckpt_every=steps, log_every=1, warmup_steps=1,
                          seed=1, device="cpu", threads=1)
        res = train(cfg, progress=False)
        out.append(str(res.latest))
    return ds, out[0], out[1]


def read_rrd(path: str | Path) -> dict[str, dict]:
    """``{entity_path: {"static": [row values], "rows": {timeline: [(time, {component: value})]}}}``."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = defaultdict(lambda: {"static": [], "rows": defaultdict(list)})
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        data = [n for n in rb.schema.names if not n.startswith("rerun.controls") and n not in chunk.timeline_names]
        cols = {n: rb.column(n) for n in data}
        e = out[chunk.entity_path]
        if chunk.is_static:
            e["static"].append({n: c.to_pylist()[0] for n, c in cols.items()})
            continue
        for tl in chunk.timeline_names:
            if tl == "log_time":
                continue
            times = rb.column(tl).to_pylist()
            for i, t in enumerate(times):
                e["rows"][tl].append((t, {n: c[i].as_py() for n, c in cols.items()}))
    return dict(out)


def series(entity: dict, timeline: str, component: str) -> tuple[np.ndarray, list]:
    """Times (sorted) and values of one component on one timeline."""
    rows = sorted((t, v[component]) for t, v in entity["rows"][timeline] if v.get(component) is not None)
    return np.asarray([t for t, _ in rows]), [v for _, v in rows]


def bar_values(v: dict) -> np.ndarray:
    """The numbers of a logged ``BarChart:values`` tensor (one row)."""
    item = v[0] if isinstance(v, list) else v
    buf = item["buffer"]
    return np.asarray(buf if not isinstance(buf, tuple) else buf[1], dtype=np.float64)
