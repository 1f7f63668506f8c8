"""Range checks shared by the methods' settings classes (torch-free).

Each raises :class:`~fgo_studio.errors.ConfigError` with one line naming the method, the setting
and the value, e.g. ``dit setting width must be an integer >= 1, got 0``.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from fgo_studio.errors import ConfigError


def check_positive_ints(method: str, values: Mapping[str, Any]) -> None:
    """Every ``name → value`` of ``values`` is an ``int`` (not a ``bool``) ``>= 1``."""
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{method} setting {name} must be an integer >= 1, got {v!r}")


def check_divisible(method: str, name: str, value: int, by_name: str, by: int) -> None:
    """``value`` (setting ``name``) is a multiple of ``by`` (setting ``by_name``), e.g. width by heads."""
    if value % by:
        raise ConfigError(f"{method} setting {name} must be divisible by {by_name}, got {name}={value} {by_name}={by}")


def check_preset(method: str, preset: str, presets: Iterable[str]) -> None:
    """``preset`` is one of the method's ``presets``."""
    presets = tuple(presets)
    if preset not in presets:
        raise ConfigError(f"unknown preset {preset!r} for {method}; available: {', '.join(presets)}")
