"""The training loop for any policy of the core (DP3 or FGO).

AdamW (lr 1e-4, betas (0.95, 0.999), weight decay 1e-6), a cosine learning rate with warm-up
(``diffusers.optimization.get_scheduler("cosine")``), an EMA of the weights
(:class:`fgo_studio.ema.PolicyEMA`), optional gradient clipping, a validation loss on held-out
episodes, checkpoints every ``ckpt_every`` steps plus ``latest.pt`` and ``best.pt`` (lowest
validation loss), and an ``events.jsonl`` the studio tails.

Resume restores the weights, the EMA, the optimiser, the LR schedule, the RNG states and the
step; the data order is a function of ``(seed, epoch)`` (:mod:`trainers.data_order`), so an
interrupted run that resumes ends where an uninterrupted one would.

Cancellation: pass a :class:`trainers.cancel.CancelToken`. When it is set (SIGTERM in a job),
the current step finishes, a checkpoint is written, and :func:`train` returns with status
``"cancelled"``. Under ``torchrun`` the flag is shared by all ranks; rank 0 writes checkpoints
and events.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fgo_studio.config import PolicyConfig, is_point_cloud_key, make_policy_config
from fgo_studio.errors import CheckpointError, ConfigError, DatasetError
from trainers.cancel import CancelToken
from trainers.data_order import BatchOrder, collate
from trainers.distributed import DistInfo, any_flag, setup, teardown
from trainers.run_folder import EventLog, RunFolder, write_json_atomic
from trainers.train_config import TrainConfig

LOWDIM_KEYS = ("agent_pos", "object_state")


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` returns."""

    status: str
    """'finished' or 'cancelled' (also 'stopped' when ``stop_at`` ended the run early)."""
    step: int
    run_dir: Path
    latest: Path | None
    best_val: float | None


def select_obs_keys(available: list[str], cfg: TrainConfig) -> list[str]:
    """Observation keys for ``cfg.obs`` among the dataset's keys; raises ``DatasetError`` if none fit."""
    if cfg.obs_keys:
        missing = [k for k in cfg.obs_keys if k not in available]
        if missing:
            raise DatasetError(f"observation keys {missing} are not in the dataset; available: {sorted(available)}")
        return list(cfg.obs_keys)
    if cfg.obs == "lowdim":
        keys = [k for k in LOWDIM_KEYS if k in available]
        if not keys:
            raise DatasetError(f"--obs lowdim needs 'agent_pos' or 'object_state' in the dataset; found {sorted(available)}")
        return keys
    clouds = sorted(k for k in available if is_point_cloud_key(k))
    if not clouds:
        raise DatasetError(
            f"--obs pointcloud needs point_cloud_* keys, found {sorted(available)}; "
            "render them first with 'fgo-studio dataset render'"
        )
    return [k for k in ("agent_pos",) if k in available] + clouds


def build_policy_config(cfg: TrainConfig, obs_shapes: dict[str, tuple[int, ...]], action_dim: int) -> PolicyConfig:
    """The :class:`PolicyConfig` a training config implies (preset plus overrides)."""
    pcfg = make_policy_config(
        cfg.policy, obs_shapes, action_dim, preset=cfg.preset,
        horizon=cfg.horizon, n_obs_steps=cfg.n_obs_steps, n_action_steps=cfg.n_action_steps,
    )
    if cfg.down_dims is not None:
        pcfg = dataclasses.replace(pcfg, network=dataclasses.replace(pcfg.network, down_dims=tuple(cfg.down_dims)))
    if cfg.num_inference_steps is not None:
        pcfg = dataclasses.replace(
            pcfg, scheduler=dataclasses.replace(pcfg.scheduler, num_inference_steps=cfg.num_inference_steps)
        )
    return pcfg


class _LossModule(nn.Module):
    """``forward`` = ``policy.compute_loss`` so DistributedDataParallel can wrap it."""

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict[str, Any], generator: torch.Generator | None) -> torch.Tensor:
        return self.policy.compute_loss(batch, generator=generator)


def _link_or_copy(src: Path, dst: Path) -> None:
    """Make ``dst`` the same file as ``src`` atomically (hard link to a temp name, then rename)."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.link")
    try:
        if tmp.exists():
            tmp.unlink()
        os.link(src, tmp)
    except OSError:
        import shutil

        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def make_ema(policy: nn.Module, cfg: Any) -> Any:
    """:class:`fgo_studio.ema.PolicyEMA` of ``policy`` (its ``model`` holds the averaged weights)."""
    from fgo_studio.ema import PolicyEMA

    return PolicyEMA(policy, cfg)


def _rng_state(gen: torch.Generator) -> dict[str, Any]:
    st = {"torch": torch.get_rng_state(), "generator": gen.get_state()}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def _set_rng_state(st: dict[str, Any], gen: torch.Generator) -> None:
    torch.set_rng_state(st["torch"].cpu())
    gen.set_state(st["generator"].cpu())
    if "cuda" in st and torch.cuda.is_available() and len(st["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in st["cuda"]])


def train(cfg: TrainConfig, cancel: CancelToken | None = None, stop_at: int | None = None, progress: bool = True) -> TrainResult:
    """Train ``cfg.policy`` on ``cfg.dataset`` into the run folder ``cfg.out``.

    Args:
        cfg: the training configuration.
        cancel: cooperative cancel flag (checked after every step).
        stop_at: stop (with a checkpoint) after this step although ``cfg.steps`` is larger, as an
            interruption would; the LR schedule still spans ``cfg.steps``.
        progress: show a tqdm bar on rank 0.
    """
    from diffusers.optimization import get_scheduler
    from tqdm.auto import tqdm

    from fgo_studio.checkpoint import read_checkpoint, save_checkpoint
    from fgo_studio.data.store import ReplayStore
    from fgo_studio.data.windows import WindowDataset, compute_stats, split_episodes
    from fgo_studio.policies import make_policy

    cancel = cancel or CancelToken()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    info: DistInfo = setup(cfg.device)
    dev = info.device
    run = RunFolder(cfg.out)
    if run.latest.exists() and not cfg.resume:
        raise ConfigError(
            f"run folder {run.root} already has checkpoints; pass --resume to continue it or choose another --out"
        )

    # ---- data (checked before the run folder is created)
    if not cfg.dataset:
        raise ConfigError("no dataset given; pass --dataset PATH (made by 'fgo-studio generate')")
    store = ReplayStore.open(cfg.dataset, mode="r")
    if store.n_episodes < 1:
        raise DatasetError(f"dataset {cfg.dataset!r} has no episodes")
    keys = select_obs_keys(store.keys(), cfg)
    train_eps, val_eps = split_episodes(store.n_episodes, cfg.val_ratio, cfg.seed)
    window_args = dict(horizon=cfg.horizon, n_obs_steps=cfg.n_obs_steps, n_action_steps=cfg.n_action_steps)
    ds = WindowDataset(store, keys, episodes=train_eps, **window_args)
    val_ds = WindowDataset(store, keys, episodes=val_eps, **window_args) if val_eps else None
    stats = compute_stats(store, ["action", *keys], episodes=train_eps)
    obs_shapes = {k: tuple(store.key_info(k)[0]) for k in keys}
    action_dim = int(store.key_info("action")[0][0])
    order = BatchOrder(len(ds), cfg.batch_size, cfg.seed, info.world_size, info.rank)
    if info.is_main:
        run.make()
    log = EventLog(run.events) if info.is_main else None

    # ---- model, optimiser, schedule
    pcfg = build_policy_config(cfg, obs_shapes, action_dim)
    torch.manual_seed(cfg.seed)
    policy = make_policy(pcfg)
    policy.set_normalizer_stats(stats)
    policy.to(dev).train()
    ema = make_ema(policy, pcfg.ema).to(dev) if pcfg.ema.enabled else None
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, betas=tuple(cfg.betas), weight_decay=cfg.weight_decay)
    lr_sched = get_scheduler("cosine", opt, num_warmup_steps=cfg.effective_warmup, num_training_steps=cfg.steps)
    gen = torch.Generator(device=dev).manual_seed(cfg.seed * 1_000_003 + info.rank + 1)
    step, best_val = 0, math.inf

    if cfg.resume and run.latest.exists():
        raw = read_checkpoint(run.latest, map_location=dev)
        import json

        if json.loads(raw["config"]) != json.loads(json.dumps(pcfg.to_dict())):
            raise CheckpointError(
                f"{run.latest} was trained with a different policy config than this command builds; "
                "resume with the same --policy/--preset/--obs/dataset, or choose another --out"
            )
        extra = raw.get("extra", {})
        for k in ("optimizer", "lr_scheduler", "rng", "step"):
            if k not in extra:
                raise CheckpointError(f"{run.latest} has no {k!r} in its trainer state; it cannot be resumed")
        policy.load_state_dict(raw["state_dict"])
        if ema is not None and "ema" in extra:
            ema.load_state_dict(extra["ema"])
        opt.load_state_dict(extra["optimizer"])
        lr_sched.load_state_dict(extra["lr_scheduler"])
        _set_rng_state(extra["rng"], gen)
        step = int(extra["step"])
        best_val = float(extra.get("best_val", math.inf))
        if log:
            log.write("status", step, state="resumed", checkpoint=str(run.latest))

    model: nn.Module = _LossModule(policy)
    if info.distributed:
        from torch.nn.parallel import DistributedDataParallel as DDP

        model = DDP(model, device_ids=[dev.index] if dev.type == "cuda" else None)

    if info.is_main:
        write_json_atomic(run.config, {
            "train": cfg.to_dict(), "policy": pcfg.to_dict(), "task": store.attrs.get("task"), "model_seed": store.attrs.get("model_seed"), "obs_keys": keys, "world_size": info.world_size,
            "dataset": {"path": os.path.abspath(cfg.dataset), "n_episodes": store.n_episodes,
                        "train_episodes": train_eps, "val_episodes": val_eps, "n_windows": len(ds)},
        })
        if step == 0:
            log.write("status", 0, state="started", policy=cfg.policy, world_size=info.world_size,
                      n_parameters=policy.n_parameters(), device=str(dev))

    def save(tag_best: bool = False) -> Path:
        extra = {
            "step": step, "best_val": best_val, "train_config": cfg.to_dict(), "world_size": info.world_size,
            "optimizer": opt.state_dict(), "lr_scheduler": lr_sched.state_dict(), "rng": _rng_state(gen),
            "ema": ema.state_dict() if ema is not None else None,
        }
        path = save_checkpoint(run.step_checkpoint(step), policy, ema_model=ema.model if ema else None, extra=extra)
        _link_or_copy(path, run.latest)
        if tag_best:
            _link_or_copy(path, run.best)
        log.write("checkpoint", step, path=str(path), best=tag_best)
        return path

    @torch.no_grad()
    def validate() -> float | None:
        if val_ds is None or len(val_ds) == 0 or cfg.val_batches == 0:
            return None
        net = ema.model if ema is not None else policy
        g = torch.Generator(device=dev).manual_seed(cfg.seed + 7919)
        losses = []
        for b in range(cfg.val_batches):
            idx = list(range(b * cfg.batch_size, min(len(val_ds), (b + 1) * cfg.batch_size)))
            if not idx:
                break
            losses.append(float(net.compute_loss(collate(val_ds, idx, dev), generator=g)))
        return sum(losses) / len(losses)

    sim: dict[str, Any] = {}

    def evaluate_now() -> None:
        """Roll out the EMA policy in the simulator and log an 'eval' event (rank 0)."""
        from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
        from trainers.evaluate import aggregate, evaluate_policy

        if "env" not in sim:
            task = store.attrs.get("task", "lift")
            ms = store.attrs.get("model_seed", MODEL_SEED)
            sim["env"] = make_dataset_env("lift" if task == "synthetic" else task,
                                          obs_mode="pointcloud" if any(is_point_cloud_key(k) for k in keys) else "lowdim",
                                          model_seed=int(MODEL_SEED if ms is None else ms))
        net = ema.model if ema is not None else policy
        was_training = net.training
        net.eval()
        with torch.no_grad():
            eps = evaluate_policy(net, sim["env"], [10_000 + i for i in range(cfg.eval_episodes)], max_steps=cfg.eval_max_steps)
        net.train(was_training)
        agg = aggregate(eps)
        log.write("eval", step, aggregate=agg, n_episodes=len(eps), source="training")
        bar.set_postfix(success=f"{agg['success_rate']['mean']:.2f}")

    bar = tqdm(total=cfg.steps, initial=step, disable=not (progress and info.is_main) or None,
               desc=f"train {cfg.policy}", dynamic_ncols=True)
    status = "finished"
    loss_sum, loss_n, t_last, samples = 0.0, 0, time.perf_counter(), 0
    last_saved = -1
    end = cfg.steps if stop_at is None else min(cfg.steps, stop_at)
    stop = step >= end
    while not stop:
        epoch, first = order.position(step)
        for idx in order.epoch(epoch)[first:]:
            batch = collate(ds, idx, dev)
            loss = model(batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
            opt.step()
            lr_sched.step()
            if ema is not None:
                ema.step(policy)
            step += 1
            loss_sum += float(loss.detach())
            loss_n += 1
            samples += len(idx) * info.world_size
            bar.update(1)
            if info.is_main:
                if cfg.log_every and (step % cfg.log_every == 0 or step == end):
                    now = time.perf_counter()
                    rate = samples / max(now - t_last, 1e-9)
                    log.write("train", step, loss=loss_sum / loss_n, lr=lr_sched.get_last_lr()[0],
                              samples_per_s=rate, epoch=epoch)
                    bar.set_postfix(loss=f"{loss_sum / loss_n:.4f}", lr=f"{lr_sched.get_last_lr()[0]:.2e}")
                    loss_sum, loss_n, t_last, samples = 0.0, 0, now, 0
                improved = False
                if cfg.val_every and (step % cfg.val_every == 0 or step == cfg.steps):
                    v = validate()
                    if v is not None:
                        improved = v < best_val
                        best_val = min(best_val, v)
                        log.write("val", step, val_loss=v, best_val=best_val)
                if cfg.eval_every and step % cfg.eval_every == 0:
                    evaluate_now()
                if (cfg.ckpt_every and step % cfg.ckpt_every == 0) or improved:
                    save(tag_best=improved)
                    last_saved = step
            cancelled = any_flag(cancel.cancelled, info)
            if cancelled:
                status = "cancelled"
            if cancelled or step >= end:
                stop = True
                break
    bar.close()
    if "env" in sim:
        sim["env"].close()
    if status == "finished" and step < cfg.steps:
        status = "stopped"
    checksums = None
    if info.distributed:  # every rank must hold the same weights after DDP's gradient all-reduce
        import torch.distributed as dist

        mine = torch.stack([p.detach().double().sum() for p in policy.parameters()]).sum().reshape(1).to(dev)
        gathered = [torch.zeros_like(mine) for _ in range(info.world_size)]
        dist.all_gather(gathered, mine)
        checksums = [float(g.item()) for g in gathered]
    latest = None
    if info.is_main:
        if last_saved != step:
            no_val_yet = not run.best.exists() and (val_ds is None or cfg.val_every == 0)
            save(tag_best=no_val_yet)  # without a validation split, best = last
        latest = run.latest
        log.write("status", step, state=status, **({"param_checksums": checksums} if checksums else {}))
    teardown(info)
    return TrainResult(status=status, step=step, run_dir=run.root, latest=latest,
                       best_val=None if math.isinf(best_val) else best_val)
