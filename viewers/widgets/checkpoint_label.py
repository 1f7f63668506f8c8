"""Short checkpoint labels: ``qs-1345-fgo/best`` for ``.../runs/qs-20261218-134501-fgo/checkpoints/best.pt``.

The studio lists checkpoints in tables, dropdowns and checkbox lists whose width is a narrow
control panel's (issue #27: at 1280×720 full paths wrapped onto four lines and the Evaluate table
needed a horizontal scroll). :func:`checkpoint_label` is the one rule; the full path goes on hover
(:func:`checkpoint_cell`'s ``title``, a widget's hint) or below.

The rule, for a file ``…/RUN/checkpoints/NAME.pt`` (or ``…/RUN/NAME.pt``):

- ``NAME``: ``latest`` and ``best`` as they are, ``step_0000800`` → ``step 800``, and a
  weights-only file ``best.weights`` → ``best (weights)``; any other name as it is.
- ``RUN``: the run folder's name. With ``compact=True`` (tables) a ``YYYYMMDD-HHMMSS`` stamp in it
  becomes ``HHMM`` and a name still longer than ``max_run`` characters keeps its head and tail
  around ``…`` (the tail holds the method, ``…-fgo``). Without it (dropdowns, which have the
  panel's full width) the run name is whole, so a job id can still be found in it.
- The label is ``RUN/NAME``, or ``NAME`` alone for a file outside a run folder.
"""

from __future__ import annotations

import html
import os
import re
from pathlib import Path

STAMP = re.compile(r"(?<!\d)20\d{6}-(\d{4})\d{2}(?!\d)")
"""A ``time.strftime('%Y%m%d-%H%M%S')`` stamp (the studio's job names); group 1 is ``HHMM``."""
MAX_RUN = 16
"""Longest compact run name before it is cut around an ellipsis."""


def file_label(name: str) -> str:
    """``step_0000800.pt`` → ``step 800``; ``best.weights.pt`` → ``best (weights)``; ``latest.pt`` → ``latest``."""
    stem = name[:-3] if name.endswith(".pt") else name
    weights = stem.endswith(".weights")
    if weights:
        stem = stem[: -len(".weights")]
    m = re.fullmatch(r"step_(\d+)", stem)
    if m:
        stem = f"step {int(m.group(1))}"
    return f"{stem} (weights)" if weights else stem


def run_label(name: str, compact: bool = False, max_run: int = MAX_RUN) -> str:
    """A run folder's name, shortened with ``compact`` (stamp → ``HHMM``, then head…tail to ``max_run``)."""
    if not compact:
        return name
    name = STAMP.sub(r"\1", name)
    if len(name) <= max_run:
        return name
    tail = (max_run - 1) // 2
    return name[: max_run - 1 - tail] + "…" + name[-tail:]


def checkpoint_label(path: str | os.PathLike[str], compact: bool = False, max_run: int = MAX_RUN) -> str:
    """The short label of checkpoint ``path``: ``RUN/NAME`` (see the module docstring)."""
    p = Path(path)
    parent = p.parent
    if parent.name == "checkpoints":
        parent = parent.parent
    which = file_label(p.name)
    run = parent.name if parent.name not in ("", ".", "/") else ""
    return f"{run_label(run, compact, max_run)}/{which}" if run else which


def checkpoint_cell(path: str | os.PathLike[str], step: int | None = None, compact: bool = True) -> str:
    """HTML: the label in a ``<span>`` whose hover ``title`` is the full path (and the step)."""
    full = str(path) + ("" if step is None else f" (step {step})")
    return f'<span title="{html.escape(full, quote=True)}">{html.escape(checkpoint_label(path, compact=compact))}</span>'
