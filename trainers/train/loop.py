"""The training loop for any policy of the core (DP3 or FGO).

AdamW (lr 1e-4, betas (0.95, 0.999), weight decay 1e-6), a cosine learning rate with warm-up
(``diffusers.optimization.get_scheduler("cosine")``), an EMA of the weights
(:class:`fgo_studio.ema.PolicyEMA`), optional gradient clipping, a validation loss on held-out
episodes, checkpoints every ``ckpt_every`` steps plus ``latest.pt`` and ``best.pt`` (lowest
validation loss), and an ``events.jsonl`` the studio tails.

Resume restores the weights, the EMA, the optimiser, the LR schedule, the RNG states and the
step; the data order is a function of ``(seed, epoch)`` (:mod:`trainers.train.data_order`), so an
interrupted run that resumes ends where an uninterrupted one would.

:func:`train` is the entry point; it builds a :class:`Trainer`, whose methods name the parts of a
run: ``setup`` (data, policy, optimiser, resume, ``config.json``), ``step``, ``validate``,
``checkpoint``, ``evaluate`` (in-training rollouts) and ``fit`` (the loop and the final status).

One writer per run folder: rank 0 holds an exclusive lock on ``RUN/.lock``
(:class:`trainers.run_folder.RunLock`) from before it touches any file of the run until
:func:`train` returns; a second ``train`` on the same ``--out`` (``--resume`` or not) is refused
with :class:`trainers.run_folder.RunFolderLocked` (a ``ConfigError``: one line naming the
holder's pid and host, exit code 2), on every rank.

Checkpoint files are never written in place: ``step_XXXXXXX.pt`` is written by
:func:`fgo_studio.checkpoint.save_checkpoint` (temporary file, fsync, ``os.replace``) and
``latest.pt`` / ``best.pt`` are hard links to it, each (re)pointed by linking a temporary name and
``os.replace``-ing it (:func:`_link_or_copy`). Beside them, ``latest.weights.pt`` and
``best.weights.pt`` hold the EMA weights without the optimiser (for evaluation and sharing; about a
quarter of the size), written the same way. A rewrite of any of these names therefore makes a
new inode and leaves the files other names point at untouched; only bit rot of the one inode
reaches all its names, and the checkpoint's content digest reports it on load.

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

from fgo_studio.atomic import atomic_path
from fgo_studio.config import PolicyConfig, is_point_cloud_key, make_policy_config
from fgo_studio.cpu import ThreadBudget, keep_freed_memory
from fgo_studio.errors import CheckpointError, ConfigError, DatasetError
from trainers.cancel import CancelToken
from trainers.train.data_order import BatchOrder, collate
from trainers.train.distributed import DistInfo, any_flag, setup, teardown
from trainers.run_folder import EventLog, RunFolder, RunFolderLocked, RunLock, write_json_atomic
from trainers.train.config import TrainConfig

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
    obs = cfg.obs
    if obs == "auto":  # point clouds when the dataset has them (DP3 is a point-cloud method)
        obs = "pointcloud" if any(is_point_cloud_key(k) for k in available) else "lowdim"
    if obs == "lowdim":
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
        settings=cfg.method_settings(),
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
    """Make ``dst`` the same file as ``src`` atomically (hard link to a temp name, fsync, then rename).

    ``dst`` is replaced, never written: whatever file it named before (another step's checkpoint)
    keeps its content. Where hard links are not supported, ``dst`` becomes a copy (same steps).
    """
    with atomic_path(dst, suffix=".link") as tmp:
        os.remove(tmp)  # atomic_path reserved the name; os.link needs it free
        try:
            os.link(src, tmp)
        except OSError:
            import shutil

            shutil.copyfile(src, tmp)


def make_optimizer(params: Any, lr: float, betas: tuple[float, float], weight_decay: float) -> torch.optim.AdamW:
    """DP3's AdamW with torch's fused kernel (one pass over all parameters per step, the same update
    rule): on the CPU the default per-parameter loop costs about 4× as much (26 vs 6 ms a step at
    cpu-small). Its state dict is the one the unfused AdamW writes, so either resumes the other."""
    return torch.optim.AdamW(params, lr=lr, betas=tuple(betas), weight_decay=weight_decay, fused=True)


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


class Trainer:
    """One training run: :meth:`setup`, then :meth:`step` per batch, :meth:`validate`,
    :meth:`checkpoint` and :meth:`evaluate` at their intervals; :meth:`fit` runs the loop.

    ``train()`` builds one, so the run folder it writes is the contract (docs/interfaces.md);
    the class only names the pieces. Every attribute is set in :meth:`setup`, before any other
    method reads it.

    Args:
        cfg: the training configuration.
        info: this process's place in a ``torchrun`` job (:func:`trainers.train.distributed.setup`).
        cancel: cooperative cancel flag (checked after every step).
        progress: show a tqdm bar on rank 0.
        threads: this process's thread claim; re-checked during the run so that jobs started or
            ended beside it change its torch thread count (:class:`fgo_studio.cpu.ThreadBudget`).
    """

    def __init__(self, cfg: TrainConfig, info: DistInfo, cancel: CancelToken | None = None, progress: bool = True,
                 threads: ThreadBudget | None = None) -> None:
        self.cfg = cfg
        self.threads = threads
        self.info = info
        self.dev = info.device
        self.cancel = cancel or CancelToken()
        self.progress = progress
        self.run = RunFolder(cfg.out)
        self.lock = RunLock(cfg.out, what="fgo-studio train" + (" --resume" if cfg.resume else ""))
        self._lock_checked = False
        self.log: EventLog | None = None
        self.step_n = 0
        self.best_val = math.inf
        self.last_saved = -1
        self._env: Any = None
        self._bar: Any = None

    # ------------------------------------------------------------------ setup
    def setup(self) -> "Trainer":
        """Lock the run folder, open the data, build the policy, EMA, optimiser and LR schedule, resume,
        write config.json. Nothing in the run folder is written before the lock is held."""
        if self.run.root.exists() and not self.info.distributed:  # (ranks take it at one place: one collective)
            self._lock_run_folder()  # refuse a second writer before anything else
        self._check_run_folder()
        self._setup_data()
        self._lock_run_folder()  # a new folder: created only now that the dataset is known to be good
        self._check_run_folder()  # again under the lock: another writer may have just finished
        if self.info.is_main:
            self.run.make()
            self.log = EventLog(self.run.events)
        self._setup_model()
        if self.cfg.resume and self.run.latest.exists():
            self._resume()
        self.model: nn.Module = _LossModule(self.policy)
        if self.info.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.model = DDP(self.model, device_ids=[self.dev.index] if self.dev.type == "cuda" else None)
        if self.info.is_main:
            self._write_config()
        return self

    def _lock_run_folder(self) -> None:
        """Rank 0 takes ``RUN/.lock``; every rank raises :class:`RunFolderLocked` when it is held elsewhere."""
        if self._lock_checked:
            return
        refused: RunFolderLocked | None = None
        if self.info.is_main:
            try:
                self.lock.acquire()
            except RunFolderLocked as e:
                refused = e
        self._lock_checked = True
        if any_flag(refused is not None, self.info):  # the other ranks stop too, not at a later collective
            raise refused or RunFolderLocked(f"run folder {self.run.root} is in use by another process (see rank 0's error)")

    def release(self) -> None:
        """Release the run folder's lock (after the last write); :func:`train` calls it."""
        self.lock.release()

    def _check_run_folder(self) -> None:
        if self.run.latest.exists() and not self.cfg.resume:
            raise ConfigError(
                f"run folder {self.run.root} already has checkpoints; pass --resume to continue it or choose another --out"
            )

    def _setup_data(self) -> None:
        """Dataset, train/val windows, statistics and batch order (reads the dataset only; checked before the run folder is created)."""
        from fgo_studio.data.schema import DP3_TASK, NO_SIM_STATE
        from fgo_studio.data.store import ReplayStore
        from fgo_studio.data.windows import WindowDataset, compute_stats, dataset_splits

        cfg = self.cfg
        if not cfg.dataset:
            raise ConfigError("no dataset given; pass --dataset PATH (made by 'fgo-studio generate')")
        store = ReplayStore.open(cfg.dataset, mode="r")
        if store.n_episodes < 1:
            raise DatasetError(f"dataset {cfg.dataset!r} has no episodes")
        if cfg.eval_every and store.attrs.get("task") == DP3_TASK:  # before any step: evaluation needs the simulator
            raise DatasetError(NO_SIM_STATE.format(what="--eval-every (evaluation in the simulator)", path=repr(cfg.dataset)))
        self.store = store
        self.keys = select_obs_keys(store.keys(), cfg)
        # the dataset's own splits (robomimic's mask/train, mask/valid) when it has them
        self.train_eps, self.val_eps = dataset_splits(store, cfg.val_ratio, cfg.seed)
        window_args = dict(horizon=cfg.horizon, n_obs_steps=cfg.n_obs_steps, n_action_steps=cfg.n_action_steps)
        self.ds = WindowDataset(store, self.keys, episodes=self.train_eps, **window_args)
        self.val_ds = WindowDataset(store, self.keys, episodes=self.val_eps, **window_args) if self.val_eps else None
        self.stats = compute_stats(store, ["action", *self.keys], episodes=self.train_eps)
        self.obs_shapes = {k: tuple(store.key_info(k)[0]) for k in self.keys}
        self.action_dim = int(store.key_info("action")[0][0])
        self.order = BatchOrder(len(self.ds), cfg.batch_size, cfg.seed, self.info.world_size, self.info.rank)

    def _setup_model(self) -> None:
        """Policy (seeded), EMA, AdamW, cosine LR schedule with warm-up, and the noise generator."""
        from diffusers.optimization import get_scheduler

        from fgo_studio.policies import make_policy

        cfg = self.cfg
        self.pcfg = build_policy_config(cfg, self.obs_shapes, self.action_dim)
        torch.manual_seed(cfg.seed)
        self.policy = make_policy(self.pcfg)
        self.policy.set_normalizer_stats(self.stats)
        self.policy.to(self.dev).train()
        self.ema = make_ema(self.policy, self.pcfg.ema).to(self.dev) if self.pcfg.ema.enabled else None
        self.opt = make_optimizer(self.policy.parameters(), cfg.lr, cfg.betas, cfg.weight_decay)
        self.lr_sched = get_scheduler("cosine", self.opt, num_warmup_steps=cfg.effective_warmup, num_training_steps=cfg.steps)
        self.gen = torch.Generator(device=self.dev).manual_seed(cfg.seed * 1_000_003 + self.info.rank + 1)

    def _resume(self) -> None:
        """Restore weights, EMA, optimiser, LR schedule, RNG, step and best validation loss from latest.pt."""
        import json

        from fgo_studio.checkpoint import read_checkpoint

        raw = read_checkpoint(self.run.latest, map_location=self.dev)
        if json.loads(raw["config"]) != json.loads(json.dumps(self.pcfg.to_dict())):
            raise CheckpointError(
                f"{self.run.latest} was trained with a different policy config than this command builds; "
                "resume with the same --policy/--preset/--obs/dataset, or choose another --out"
            )
        extra = raw.get("extra", {})
        for k in ("optimizer", "lr_scheduler", "rng", "step"):
            if k not in extra:
                raise CheckpointError(f"{self.run.latest} has no {k!r} in its trainer state; it cannot be resumed")
        self.policy.load_state_dict(raw["state_dict"])
        if self.ema is not None and "ema" in extra:
            self.ema.load_state_dict(extra["ema"])
        self.opt.load_state_dict(extra["optimizer"])
        self.lr_sched.load_state_dict(extra["lr_scheduler"])
        _set_rng_state(extra["rng"], self.gen)
        self.step_n = int(extra["step"])
        self.best_val = float(extra.get("best_val", math.inf))
        if self.log:
            self.log.write("status", self.step_n, state="resumed", checkpoint=str(self.run.latest))

    def _write_config(self) -> None:
        cfg, store = self.cfg, self.store
        write_json_atomic(self.run.config, {
            "train": cfg.to_dict(), "policy": self.pcfg.to_dict(), "task": store.attrs.get("task"),
            "model_seed": store.attrs.get("model_seed"), "render": store.attrs.get("render"),
            "obs_keys": self.keys, "world_size": self.info.world_size,
            "dataset": {"path": os.path.abspath(cfg.dataset), "n_episodes": store.n_episodes,
                        "train_episodes": self.train_eps, "val_episodes": self.val_eps, "n_windows": len(self.ds)},
        })
        if self.step_n == 0:
            self.log.write("status", 0, state="started", policy=cfg.policy, world_size=self.info.world_size,
                           n_parameters=self.policy.n_parameters(), device=str(self.dev), threads=torch.get_num_threads())

    # ------------------------------------------------------------- the pieces
    @property
    def averaged(self) -> nn.Module:
        """The network validated, evaluated and sampled: the EMA copy when there is one."""
        return self.ema.model if self.ema is not None else self.policy

    def step(self, idx: list[int]) -> float:
        """One optimiser step on the training windows ``idx``; returns the batch loss."""
        batch = collate(self.ds, idx, self.dev)
        loss = self.model(batch, self.gen)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.lr_sched.step()
        if self.ema is not None:
            self.ema.step(self.policy)
        self.step_n += 1
        return float(loss.detach())

    @torch.no_grad()
    def validate(self) -> float | None:
        """Mean loss of the averaged weights over ``val_batches`` held-out batches (fixed noise seed)."""
        cfg, val_ds = self.cfg, self.val_ds
        if val_ds is None or len(val_ds) == 0 or cfg.val_batches == 0:
            return None
        g = torch.Generator(device=self.dev).manual_seed(cfg.seed + 7919)
        losses = []
        for b in range(cfg.val_batches):
            idx = list(range(b * cfg.batch_size, min(len(val_ds), (b + 1) * cfg.batch_size)))
            if not idx:
                break
            losses.append(float(self.averaged.compute_loss(collate(val_ds, idx, self.dev), generator=g)))
        return sum(losses) / len(losses)

    def checkpoint(self, tag_best: bool = False) -> Path:
        """Write ``step_XXXXXXX.pt`` with the full trainer state; point ``latest.pt`` (and ``best.pt``) at it."""
        from fgo_studio.checkpoint import save_checkpoint, weights_path

        extra = {
            "step": self.step_n, "best_val": self.best_val, "train_config": self.cfg.to_dict(),
            "world_size": self.info.world_size, "optimizer": self.opt.state_dict(),
            "lr_scheduler": self.lr_sched.state_dict(), "rng": _rng_state(self.gen),
            "ema": self.ema.state_dict() if self.ema is not None else None,
        }
        # beside it latest.weights.pt: the EMA weights, config and normaliser without the optimiser
        # (for evaluation and sharing); best.weights.pt links to the best step's, as best.pt does
        latest_w, best_w = weights_path(self.run.latest), weights_path(self.run.best)
        path = save_checkpoint(self.run.step_checkpoint(self.step_n), self.policy,
                               ema_model=self.ema.model if self.ema else None, extra=extra, weights_out=latest_w)
        _link_or_copy(path, self.run.latest)
        if tag_best:
            _link_or_copy(path, self.run.best)
            _link_or_copy(latest_w, best_w)
        if self.cfg.keep_checkpoints:
            from trainers.train.retention import prune_checkpoints

            prune_checkpoints(self.run.checkpoints, self.cfg.keep_checkpoints)
        self.log.write("checkpoint", self.step_n, path=str(path), best=tag_best)
        self.last_saved = self.step_n
        return path

    def evaluate(self) -> dict[str, Any]:
        """Roll out the averaged policy in the simulator, log an 'eval' event (rank 0), return the aggregate."""
        from fgo_studio.data.render import dataset_spec
        from fgo_studio.data.sim_env import MODEL_SEED, make_dataset_env
        from trainers.evaluate.runner import aggregate, evaluate_policy

        if self._env is None:
            task = self.store.attrs.get("task", "lift")
            ms = self.store.attrs.get("model_seed", MODEL_SEED)
            self._env = make_dataset_env(dataset_spec("lift" if task == "synthetic" else task, self.store.attrs.get("render")),
                                         obs_mode="pointcloud" if any(is_point_cloud_key(k) for k in self.keys) else "lowdim",
                                         model_seed=int(MODEL_SEED if ms is None else ms))
        net = self.averaged
        was_training = net.training
        net.eval()
        with torch.no_grad():
            eps = evaluate_policy(net, self._env, [10_000 + i for i in range(self.cfg.eval_episodes)],
                                  max_steps=self.cfg.eval_max_steps)
        net.train(was_training)
        agg = aggregate(eps)
        self.log.write("eval", self.step_n, aggregate=agg, n_episodes=len(eps), source="training")
        if self._bar is not None:
            self._bar.set_postfix(success=f"{agg['success_rate']['mean']:.2f}")
        return agg

    def _after_step(self, end: int, epoch: int) -> None:
        """Rank 0, after each step: 'train' event, validation, in-training evaluation, checkpoint."""
        cfg, step = self.cfg, self.step_n
        if cfg.log_every and (step % cfg.log_every == 0 or step == end):
            now = time.perf_counter()
            loss, lr = self._loss_sum / self._loss_n, self.lr_sched.get_last_lr()[0]
            self.log.write("train", step, loss=loss, lr=lr, samples_per_s=self._samples / max(now - self._t_last, 1e-9), epoch=epoch)
            self._bar.set_postfix(loss=f"{loss:.4f}", lr=f"{lr:.2e}")
            self._loss_sum, self._loss_n, self._t_last, self._samples = 0.0, 0, now, 0
        improved = False
        if cfg.val_every and (step % cfg.val_every == 0 or step == cfg.steps):
            v = self.validate()
            if v is not None:
                improved = v < self.best_val
                self.best_val = min(self.best_val, v)
                self.log.write("val", step, val_loss=v, best_val=self.best_val)
        if cfg.eval_every and step % cfg.eval_every == 0:
            self.evaluate()
        if (cfg.ckpt_every and step % cfg.ckpt_every == 0) or improved:
            self.checkpoint(tag_best=improved)

    # ---------------------------------------------------------------- the loop
    def fit(self, stop_at: int | None = None) -> TrainResult:
        """Train up to ``cfg.steps`` (or ``stop_at``), then write the final checkpoint and status."""
        from tqdm.auto import tqdm

        cfg, info = self.cfg, self.info
        self._bar = tqdm(total=cfg.steps, initial=self.step_n, disable=not (self.progress and info.is_main) or None,
                         desc=f"train {cfg.policy}", dynamic_ncols=True)
        status = "finished"
        self._loss_sum, self._loss_n, self._t_last, self._samples = 0.0, 0, time.perf_counter(), 0
        end = cfg.steps if stop_at is None else min(cfg.steps, stop_at)
        stop = self.step_n >= end
        try:
            while not stop:
                epoch, first = self.order.position(self.step_n)
                for idx in self.order.epoch(epoch)[first:]:
                    self._loss_sum += self.step(idx)
                    self._loss_n += 1
                    self._samples += len(idx) * info.world_size
                    self._bar.update(1)
                    if self.threads is not None:
                        self.threads.refresh()
                    if info.is_main:
                        self._after_step(end, epoch)
                    cancelled = any_flag(self.cancel.cancelled, info)
                    if cancelled:
                        status = "cancelled"
                    if cancelled or self.step_n >= end:
                        stop = True
                        break
        finally:
            self._bar.close()
            self.close()
        if status == "finished" and self.step_n < cfg.steps:
            status = "stopped"
        return self._finish(status)

    def _weight_checksums(self) -> list[float] | None:
        """Under DDP, each rank's sum of weights (all equal after the gradient all-reduce)."""
        if not self.info.distributed:
            return None
        import torch.distributed as dist

        mine = torch.stack([p.detach().double().sum() for p in self.policy.parameters()]).sum().reshape(1).to(self.dev)
        gathered = [torch.zeros_like(mine) for _ in range(self.info.world_size)]
        dist.all_gather(gathered, mine)
        return [float(g.item()) for g in gathered]

    def _finish(self, status: str) -> TrainResult:
        checksums = self._weight_checksums()
        latest = None
        if self.info.is_main:
            if self.last_saved != self.step_n:
                no_val_yet = not self.run.best.exists() and (self.val_ds is None or self.cfg.val_every == 0)
                self.checkpoint(tag_best=no_val_yet)  # without a validation split, best = last
            latest = self.run.latest
            self.log.write("status", self.step_n, state=status, **({"param_checksums": checksums} if checksums else {}))
        return TrainResult(status=status, step=self.step_n, run_dir=self.run.root, latest=latest,
                           best_val=None if math.isinf(self.best_val) else self.best_val)

    def close(self) -> None:
        """Close the evaluation simulator, if one was opened."""
        if self._env is not None:
            self._env.close()
            self._env = None


def train(cfg: TrainConfig, cancel: CancelToken | None = None, stop_at: int | None = None, progress: bool = True) -> TrainResult:
    """Train ``cfg.policy`` on ``cfg.dataset`` into the run folder ``cfg.out``.

    Args:
        cfg: the training configuration.
        cancel: cooperative cancel flag (checked after every step).
        stop_at: stop (with a checkpoint) after this step although ``cfg.steps`` is larger, as an
            interruption would; the LR schedule still spans ``cfg.steps``.
        progress: show a tqdm bar on rank 0.
    """
    cancel = cancel or CancelToken()
    threads = ThreadBudget(cfg.threads, label=f"train {cfg.out}")
    threads.apply()  # a fair share of the cores when --threads is not given (fgo_studio.cpu)
    keep_freed_memory()  # point-cloud steps free and re-allocate tensors of tens of MB
    info: DistInfo = setup(cfg.device)
    trainer = Trainer(cfg, info, cancel=cancel, progress=progress, threads=threads)
    try:
        result = trainer.setup().fit(stop_at)
    finally:
        trainer.release()  # also on an error: the run folder is free again
    teardown(info)
    threads.release()
    return result
