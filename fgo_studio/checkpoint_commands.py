"""``fgo-studio checkpoint export``: the weights-only copy of a checkpoint, for evaluation and sharing.

``main(argv, prog) -> int`` (entry point ``checkpoint.export`` in ``pyproject.toml``). A run
folder stands for its ``checkpoints/best.pt`` (``latest.pt`` when there is no best). The output is
:func:`fgo_studio.checkpoint.export_weights`'s file: EMA weights, config, normaliser and versions,
with its own content digest; ``eval``, Inspect and ``log trace`` load it like any checkpoint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass(frozen=True)
class ExportConfig:
    """Write the weights-only copy of a checkpoint (no optimiser, LR schedule or RNG state)."""

    source: tyro.conf.Positional[str]
    """A checkpoint (.pt) or a run folder (its checkpoints/best.pt, else latest.pt)."""
    out: str = ""
    """Output file (default: beside the source, NAME.weights.pt)."""


def resolve_source(source: str | os.PathLike[str]) -> Path:
    """The checkpoint file ``source`` names: itself, or a run folder's ``best.pt``/``latest.pt``."""
    from fgo_studio.errors import ConfigError

    p = Path(source)
    if p.is_dir():
        for cand in (p / "checkpoints" / "best.pt", p / "checkpoints" / "latest.pt", p / "best.pt", p / "latest.pt"):
            if cand.is_file():
                return cand
        raise ConfigError(f"{p} is a folder without checkpoints/best.pt or checkpoints/latest.pt; "
                          "expected a run folder of fgo-studio train or a .pt file")
    if not p.is_file():
        raise ConfigError(f"{p} does not exist; expected a checkpoint (.pt) or a run folder")
    return p


def main(argv: list[str], prog: str) -> int:
    from fgo_studio.checkpoint import export_weights

    cfg = tyro.cli(ExportConfig, args=argv, prog=prog)
    src = resolve_source(cfg.source)
    out = export_weights(src, cfg.out or None)
    a, b = src.stat().st_size, out.stat().st_size
    print(f"{out}  ({b / 1e6:.1f} MB; {src} is {a / 1e6:.1f} MB)")
    return 0
