"""Resumable data order and batch collation.

The order of training windows is a pure function of ``(seed, epoch)`` (and of the rank and world
size under DDP), drawn by ``torch.utils.data.DistributedSampler``. A run resumed at step ``s``
therefore recomputes epoch ``s // batches_per_epoch`` and skips the batches already used, so it
sees exactly the batches an uninterrupted run would.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import DistributedSampler

from fgo_studio.errors import DatasetError


class BatchOrder:
    """Batches of window indices for each epoch.

    Args:
        n: number of windows in the dataset.
        batch_size: windows per batch (per process).
        seed: data-order seed.
        world_size, rank: DDP layout (1, 0 in a single process).

    With at least ``batch_size`` windows per process the last partial batch is dropped, so
    every step has the same batch size; with fewer, each epoch is one smaller batch.
    """

    def __init__(self, n: int, batch_size: int, seed: int, world_size: int = 1, rank: int = 0) -> None:
        if n < 1:
            raise DatasetError("the training split has no windows; the dataset needs at least one episode")
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.sampler = DistributedSampler(
            range(n), num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=world_size > 1 and n >= world_size
        )
        self.per_rank = len(self.sampler)
        self.batches_per_epoch = max(1, self.per_rank // batch_size)

    def epoch(self, epoch: int) -> list[list[int]]:
        """The ``batches_per_epoch`` index lists of ``epoch``."""
        self.sampler.set_epoch(epoch)
        idx = list(self.sampler)
        if len(idx) < self.batch_size:
            return [idx]
        return [idx[i * self.batch_size : (i + 1) * self.batch_size] for i in range(self.batches_per_epoch)]

    def position(self, step: int) -> tuple[int, int]:
        """``(epoch, batch index within it)`` of the batch used at optimiser step ``step`` (0-based)."""
        return divmod(step, self.batches_per_epoch)


def collate(dataset: Any, indices: Sequence[int], device: torch.device) -> dict[str, Any]:
    """Stack ``dataset[i]`` for ``i`` in ``indices`` into ``{"obs": {k: (B, To, ...)}, "action": (B, N, Da)}``."""
    items = [dataset[int(i)] for i in indices]
    obs = {k: torch.from_numpy(np.stack([it["obs"][k] for it in items])).to(device) for k in items[0]["obs"]}
    action = torch.from_numpy(np.stack([it["action"] for it in items])).to(device)
    return {"obs": obs, "action": action}
