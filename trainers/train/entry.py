"""``python -m trainers.train.entry CONFIG.json``: train from a TrainConfig JSON file.

Used by multi-process train jobs: the worker launches ``torchrun ... -m trainers.train.entry``
so every rank reads the same config. SIGTERM (which torchrun forwards to every rank) sets the
cancel flag; the ranks agree on it, rank 0 checkpoints, and each exits 0.
"""

from __future__ import annotations

import sys

from trainers.cancel import CancelToken
from trainers.run_folder import read_json


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print("usage: python -m trainers.train.entry CONFIG.json", file=sys.stderr)
        return 2
    from trainers.train.loop import train
    from trainers.train.config import TrainConfig

    cfg = TrainConfig.from_dict(read_json(argv[0], "training config"))
    train(cfg, cancel=CancelToken().install())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
