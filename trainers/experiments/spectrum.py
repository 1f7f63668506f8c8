"""``fgo-studio experiment spectrum``: how much of each policy's chunks lies in the high band.

The DCT energy spectrum of sampled action chunks against the demonstrations' own chunks, on
the same observations and the same initial noise for every checkpoint. It tells whether a policy
copies the demonstrations' jitter (DP3 trained long) or strips the band above a cut-off (FGO).

* Windows: ``--windows`` of the dataset's ``WindowDataset`` (the checkpoint's observation keys,
  horizon N and To), spread evenly over all its windows.
* Energy: orthonormal DCT-II along the N steps of each chunk (:func:`fgo_studio.frequency.dct`),
  per action dimension in z-scores of the dataset's actions, squared, summed over the
  ``--dims`` and averaged over the windows: ``(N,)`` in std², coefficient 0 (the chunk's mean) kept
  in the output but left out of every share.
* Share at ``f``: the energy in coefficients ``f .. N-1`` over that in ``1 .. N-1``.

Written by hand: no library computes a per-coefficient energy of sampled chunks; the pieces
(DCT, windows, checkpoints) are the project's own.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import tyro

from fgo_studio.errors import ConfigError


@dataclass
class SpectrumArgs:
    """Energy per DCT coefficient of each checkpoint's sampled chunks and of the demonstrations."""

    dataset: str
    """Zarr dataset whose windows give the observations (and the demonstrations' chunks)."""
    checkpoints: tuple[str, ...]
    """Checkpoint files (EMA weights when present); all must share observation keys and horizon."""
    windows: int = 96
    """Windows spread evenly over the dataset."""
    dims: tuple[int, ...] = ()
    """Action dimensions to sum over (default: all); e.g. 0 .. 8 for pose without the gripper."""
    shares_at: tuple[int, ...] = (4, 8)
    """Cut-offs f of the reported shares (energy in coefficients >= f)."""
    sample_f_base: int | None = None
    """Also sample every FGO checkpoint with this f_base, as one more row (N: every step at
    f = N, FGO's network sampled like DP3)."""
    seed: int = 0
    """Seed of the initial noise (the same for every checkpoint)."""
    batch: int = 8
    """Windows per sampling call."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int | None = None
    """torch CPU threads (None: a fair share of the cores, given the other fgo-studio processes)."""
    out: str | None = None
    """Also write the result as JSON to this file (atomically)."""

    def __post_init__(self) -> None:
        if not self.checkpoints:
            raise ConfigError("--checkpoints needs at least one checkpoint file")
        for name in ("windows", "batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name} must be >= 1, got {getattr(self, name)}")


def chunk_energy(chunks: np.ndarray, mean: np.ndarray, std: np.ndarray, dims: tuple[int, ...] = ()) -> np.ndarray:
    """``(B, N, D)`` chunks in action units → ``(N,)`` mean energy per DCT coefficient (std²).

    ``mean`` and ``std`` are ``(D,)`` (the dataset's, per dimension: the chunks are taken in
    z-scores); ``dims`` selects the dimensions summed (all when empty)."""
    from fgo_studio.frequency import dct

    chunks = np.asarray(chunks, dtype=np.float64)
    if chunks.ndim != 3:
        raise ConfigError(f"chunks must be (B, N, D), got shape {chunks.shape}")
    z = (chunks - np.asarray(mean, dtype=np.float64)) / np.asarray(std, dtype=np.float64)
    if dims:
        z = z[..., list(dims)]
    return (dct(z) ** 2).sum(-1).mean(0)


def band_share(energy: np.ndarray, f: int) -> float:
    """Share of the energy in coefficients ``f .. N-1`` among ``1 .. N-1`` (0 when there is none)."""
    e = np.asarray(energy, dtype=np.float64)
    if not 1 <= f <= len(e):
        raise ConfigError(f"a share's cut-off must be in 1..{len(e)}, got {f}")
    total = e[1:].sum()
    return float(e[f:].sum() / total) if total > 0 else 0.0


def _windows(args: SpectrumArgs, cfg) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """Observations ``{key: (W, To, *shape)}``, demonstration chunks ``(W, N, D)`` and the
    dataset's action mean and std ``(D,)``."""
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.data.windows import WindowDataset
    from fgo_studio.errors import DatasetError

    if not os.path.exists(args.dataset):
        raise DatasetError(f"--dataset {args.dataset!r} does not exist; expected a zarr dataset folder")
    keys = [k for k, _ in cfg.obs_shapes]
    store = ReplayStore.open(args.dataset)
    try:
        ds = WindowDataset(store, keys, cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps)
        actions = store.read(ds.action_key).astype(np.float32)
    finally:
        store.close()
    if len(ds) == 0:
        raise DatasetError(f"{args.dataset!r} has no windows of {cfg.horizon} steps")
    idx = np.unique(np.linspace(0, len(ds) - 1, min(args.windows, len(ds))).round().astype(int))
    items = [ds[int(i)] for i in idx]
    obs = {k: np.stack([it["obs"][k] for it in items]) for k in keys}
    demos = np.stack([it["action"] for it in items])
    if actions.shape[-1] != cfg.action_dim:
        raise DatasetError(f"{args.dataset!r} has actions of {actions.shape[-1]} dimensions; the checkpoint expects {cfg.action_dim}")
    return obs, demos, actions.mean(0), actions.std(0) + 1e-8


def sampled_chunks(policy, obs: dict[str, np.ndarray], seed: int, batch: int) -> np.ndarray:
    """``(W, N, D)`` chunks sampled by ``policy`` on ``obs``; batch ``j`` draws its initial noise
    from a generator seeded ``seed + j``, so every policy starts from the same ``x_T``."""
    import torch

    n = len(next(iter(obs.values())))
    out = []
    with torch.no_grad():
        for j, s in enumerate(range(0, n, batch)):
            g = torch.Generator(device=policy.device).manual_seed(seed + j)
            part = {k: v[s:s + batch] for k, v in obs.items()}
            out.append(policy.predict_action(part, generator=g).action_pred.cpu().numpy())
    return np.concatenate(out)


def run_spectrum(args: SpectrumArgs) -> dict[str, Any]:
    """Spectra of the demonstrations and of every checkpoint; returns the JSON-ready result."""
    from fgo_studio.checkpoint import load_checkpoint
    from fgo_studio.cpu import ThreadBudget
    from trainers.train.distributed import resolve_device
    from trainers.evaluate.runner import apply_sampling_overrides

    budget = ThreadBudget(args.threads, label="spectrum")
    budget.apply()
    device = resolve_device(args.device)
    loaded = [load_checkpoint(c, map_location=device) for c in args.checkpoints]
    first = loaded[0].config
    for c, ck in zip(args.checkpoints, loaded):
        if [k for k, _ in ck.config.obs_shapes] != [k for k, _ in first.obs_shapes] or ck.config.horizon != first.horizon:
            raise ConfigError(f"{c} has observation keys {[k for k, _ in ck.config.obs_shapes]} and horizon {ck.config.horizon}; "
                              f"{args.checkpoints[0]} has {[k for k, _ in first.obs_shapes]} and {first.horizon}: spectra need the same windows")
    bad = [d for d in args.dims if not 0 <= d < first.action_dim]
    if bad:
        raise ConfigError(f"--dims must be action dimensions 0..{first.action_dim - 1}, got {bad}")
    runs = list(zip(args.checkpoints, loaded))
    if args.sample_f_base is not None:
        from fgo_studio.registry import get_method

        with_cutoff = [c for c, ck in runs if get_method(ck.config.policy).uses_cutoff]
        if not with_cutoff:
            raise ConfigError(f"--sample-f-base applies to checkpoints of methods with a cut-off (FGO); "
                              f"none of {list(args.checkpoints)} is one")
        for c in with_cutoff:
            ck = load_checkpoint(c, map_location=device)  # a fresh copy: the policy holds locks, so no deepcopy
            apply_sampling_overrides([ck], {"f_base": args.sample_f_base})
            runs.append((f"{c} (f_base = {args.sample_f_base})", ck))
    obs, demos, mean, std = _windows(args, first)
    rows = [("demonstrations", chunk_energy(demos, mean, std, args.dims))]
    for name, ck in runs:
        ck.policy.eval()
        rows.append((name, chunk_energy(sampled_chunks(ck.policy, obs, args.seed, args.batch), mean, std, args.dims)))
    budget.release()
    return {"dataset": args.dataset, "windows": int(len(demos)), "dims": list(args.dims) or list(range(first.action_dim)),
            "sample_f_base": args.sample_f_base, "seed": args.seed,
            "rows": [{"name": name, "energy": [round(float(x), 6) for x in e],
                      "total": float(e[1:].sum()), "shares": {str(f): band_share(e, f) for f in args.shares_at}}
                     for name, e in rows]}


def format_table(result: dict[str, Any]) -> str:
    """The result as a Markdown table: total energy and each share, one row per source."""
    fs = list(result["rows"][0]["shares"])
    lines = ["| chunks | energy in 1..N-1 (std²) | " + " | ".join(f"share at >= {f}" for f in fs) + " |",
             "|---|---|" + "---|" * len(fs)]
    for r in result["rows"]:
        lines.append(f"| {r['name']} | {r['total']:.4f} | " + " | ".join(f"{100 * r['shares'][f]:.1f} %" for f in fs) + " |")
    return "\n".join(lines)


def main(argv: list[str], prog: str) -> int:
    from fgo_studio.atomic import atomic_write_bytes

    args = tyro.cli(SpectrumArgs, args=argv, prog=prog)
    result = run_spectrum(args)
    print(f"{result['windows']} windows of {args.dataset}, dims {result['dims']}, noise seed {args.seed}")
    print(format_table(result))
    if args.out:
        atomic_write_bytes(args.out, json.dumps(result, indent=1).encode())
    print(json.dumps(result))
    return 0
