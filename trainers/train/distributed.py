"""Multi-process training under ``torchrun``: process group, ranks, devices.

``torchrun --nproc_per_node=N`` sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``. With
``WORLD_SIZE > 1`` :func:`setup` joins the process group (NCCL on CUDA, gloo on CPU); without
it everything runs in one process and these helpers are no-ops.

Every collective is bounded: the process group is created with a timeout
(:data:`COLLECTIVE_TIMEOUT_S`, environment ``FGO_DIST_TIMEOUT_S``), so a rank that died or hung
turns into an error on the others instead of a wait without end. Shutdown is bounded too:
:func:`teardown` runs the final barrier and ``destroy_process_group`` under a watchdog, because
a gloo shutdown that waits for a peer which already left would otherwise keep the process (and
torchrun, and the CI job) alive for ever.
"""

from __future__ import annotations

import faulthandler
import logging
import os
import sys
import threading
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist

log = logging.getLogger(__name__)

COLLECTIVE_TIMEOUT_S = float(os.environ.get("FGO_DIST_TIMEOUT_S", "300"))
"""Longest wait of any collective (all-reduce, barrier) [s] before it raises on the waiting rank."""
SHUTDOWN_TIMEOUT_S = float(os.environ.get("FGO_DIST_SHUTDOWN_TIMEOUT_S", "30"))
"""Longest wait of the final barrier plus ``destroy_process_group`` [s]."""


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """Rank 0 writes checkpoints and logs."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` → CUDA when available, else CPU; ``cuda`` picks the local rank's GPU."""
    from fgo_studio.errors import ConfigError

    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device 'cuda' was asked for, but torch sees no CUDA device; use --device cpu")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if name == "cpu":
        return torch.device("cpu")
    raise ConfigError(f"device must be 'auto', 'cpu' or 'cuda', got {name!r}")


def setup(device: str = "auto") -> DistInfo:
    """Join the process group when launched by torchrun; return this process's :class:`DistInfo`."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, local)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend=backend, timeout=timedelta(seconds=COLLECTIVE_TIMEOUT_S))
    return DistInfo(world, rank, local, dev)


def any_flag(flag: bool, info: DistInfo) -> bool:
    """True on every rank when ``flag`` is true on any rank (e.g. a SIGTERM seen by one)."""
    if not info.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def teardown(info: DistInfo, timeout_s: float | None = None) -> None:
    """Leave the process group, bounded by ``timeout_s`` (default :data:`SHUTDOWN_TIMEOUT_S`).

    The ranks first meet at a barrier, so no rank tears its connections down while a peer still
    sends (rank 0 writes the last checkpoint while the others wait here). With gloo that is
    ``monitored_barrier``, which fails with the missing rank's number after ``timeout_s`` instead
    of blocking. ``destroy_process_group`` then runs on a helper thread: if it has not returned
    within ``timeout_s``, every thread's stack is printed to stderr and the process exits at once
    with code 0 (everything worth keeping was written before teardown: checkpoints are
    atomic and the final status line is in ``events.jsonl``), so shutdown can never hang.
    """
    if not (info.distributed and dist.is_initialized()):
        return
    timeout_s = SHUTDOWN_TIMEOUT_S if timeout_s is None else float(timeout_s)
    try:
        if dist.get_backend() == "gloo":
            dist.monitored_barrier(timeout=timedelta(seconds=timeout_s), wait_all_ranks=True)
        else:
            dist.barrier()  # NCCL: bounded by the process group's timeout
    except Exception as e:  # noqa: BLE001 - a peer that left early; still leave the group
        log.warning("rank %d: final barrier failed (%s); leaving the process group anyway", info.rank, e)
    done = threading.Event()

    def destroy() -> None:
        try:
            dist.destroy_process_group()
        except Exception as e:  # noqa: BLE001
            log.warning("rank %d: destroy_process_group failed: %s", info.rank, e)
        finally:
            done.set()

    threading.Thread(target=destroy, name="dist-teardown", daemon=True).start()
    if not done.wait(timeout_s):
        print(f"rank {info.rank}: destroy_process_group did not return within {timeout_s:.0f} s; "
              "stacks follow, then the process exits (its results are already written)", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
