"""Number fields that refuse bad values instead of clamping them.

viser's number input clamps a typed value to its ``min``/``max`` when the field loses focus, so
"Episodes = −3" silently became 1 (issue #27). The studio's number fields therefore carry no
``min``/``max``; the panel checks the value with :func:`checked_int` / :func:`checked_float`
when it is used and, through :func:`watch`, as soon as it is typed, and shows the one-line
:class:`~fgo_studio.errors.ConfigError` in its status line.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from fgo_studio.errors import ConfigError

__all__ = ["checked_float", "checked_int", "range_text", "watch"]


def range_text(lo: float | None, hi: float | None) -> str:
    """``"from 1 to 1000"``, ``">= 0"``, ``"<= 5"`` or ``"any number"``."""
    if lo is not None and hi is not None:
        return f"from {lo:g} to {hi:g}"
    if lo is not None:
        return f">= {lo:g}"
    if hi is not None:
        return f"<= {hi:g}"
    return "any number"


def checked_float(value: Any, label: str, lo: float | None = None, hi: float | None = None) -> float:
    """``value`` as a finite float within ``[lo, hi]``; else ``ConfigError`` naming ``label``, the range and the value."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{label} must be a number {range_text(lo, hi)}, got {value!r}") from None
    if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(f"{label} must be a number {range_text(lo, hi)}, got {value!r}")
    return v


def checked_int(value: Any, label: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within ``[lo, hi]`` (``3.0`` is 3, ``2.5`` is refused); else ``ConfigError``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v != int(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(f"{label} must be a whole number {range_text(lo, hi)}, got {value!r}")
    return int(v)


def watch(handle: Any, label: str, on_error: Callable[[str], None], lo: float | None = None, hi: float | None = None,
          integer: bool = True, on_ok: Callable[[], None] | None = None) -> None:
    """Check ``handle``'s value each time it changes: a bad one calls ``on_error(message)`` at once
    (the value is left as typed, never clamped), a good one ``on_ok()``."""
    check = checked_int if integer else checked_float

    def _(_event) -> None:
        try:
            check(handle.value, label, lo, hi)
        except ConfigError as e:
            on_error(str(e))
        else:
            if on_ok is not None:
                on_ok()

    handle.on_update(_)
