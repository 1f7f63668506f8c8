"""Each method's own settings: one torch-free frozen dataclass per method, ``PolicyConfig.settings``.

A method's registry entry (:class:`fgo_studio.registry.MethodInfo`) names its settings class in
``settings`` (``"package.module:Class"``; empty = :class:`NoSettings`). The shared
:class:`fgo_studio.config.PolicyConfig` holds what every method has (shapes, horizon, scheduler,
U-Net/encoder sizes, EMA); what only one method reads lives here, e.g. FGO's
:class:`~fgo_studio.methods.fgo.FrequencyGuidance` or a guidance weight.

A settings class may define

- ``for_preset(cls, preset: str) -> Self`` (classmethod): its values for the network presets
  ``"cpu-small"`` / ``"paper"`` (used by :func:`fgo_studio.config.make_policy_config`);
- ``validate(self, cfg: PolicyConfig) -> None``: checks against the shared config (raise
  :class:`~fgo_studio.errors.ConfigError`).

Settings are set from the command line as ``train --settings NAME=VALUE ...`` and from the Train
form, both through :func:`parse_settings`, which reads each field's type annotation.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import typing
from dataclasses import dataclass
from typing import Any, Iterable, Literal

from fgo_studio.errors import ConfigError


@dataclass(frozen=True)
class NoSettings:
    """Settings of a method that has none of its own (DP3)."""


def settings_class(method: str) -> type:
    """The settings dataclass of ``method`` (from its registry entry; :class:`NoSettings` when it names none)."""
    from fgo_studio.registry import get_method

    target = get_method(method).settings
    if not target:
        return NoSettings
    module, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"method {method!r}: cannot import its settings {target} ({e})") from e
    if not dataclasses.is_dataclass(cls):
        raise ConfigError(f"method {method!r}: settings {target} must be a dataclass")
    return cls


def default_settings(method: str, preset: str = "cpu-small") -> Any:
    """``method``'s settings for a network preset (its ``for_preset`` when it has one, else its defaults)."""
    cls = settings_class(method)
    if hasattr(cls, "for_preset"):
        return cls.for_preset(preset)
    return cls()


@functools.lru_cache(maxsize=None)
def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def field_types(cls: type) -> dict[str, Any]:
    """``{field: resolved type annotation}`` of a settings class, in declaration order (forms read it)."""
    return dict(_field_types(cls))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` (a string from the CLI or a form, or a JSON value) as type ``tp``; ConfigError otherwise."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null", ""))):
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: cannot read {value!r}")
    if origin is Literal:
        for a in args:
            if value == a or (isinstance(value, str) and str(a) == value):
                return a
        raise ConfigError(f"{where} must be one of {', '.join(map(repr, args))}, got {value!r}")
    if origin is tuple:
        items = value
        if isinstance(value, str):
            items = [v for v in value.replace(" ", "").strip("()[]").split(",") if v != ""]
        if not isinstance(items, (list, tuple)):
            raise ConfigError(f"{where} must be a comma-separated list, got {value!r}")
        elem = args[0] if args else Any
        if len(args) == 2 and args[1] is Ellipsis or len(args) <= 1:
            return tuple(_coerce(v, elem, where) for v in items)
        if len(items) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(v, a, where) for v, a in zip(items, args))
    if tp is bool:
        if isinstance(value, bool):
            return value
        s = str(value).strip().lower()
        if s in ("1", "true", "yes", "on"):
            return True
        if s in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} must be an integer, got {value!r}") from None
        if not f.is_integer():
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(f)
    if tp is float:
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} must be a number, got {value!r}") from None
        if f != f or f in (float("inf"), float("-inf")):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return f
    if tp is str:
        return str(value)
    return value


def settings_from_dict(method: str, d: dict[str, Any] | None, preset: str | None = None) -> Any:
    """Build ``method``'s settings from a JSON dict (a checkpoint's ``config.settings``).

    Unknown fields raise ConfigError naming the known ones; missing fields take the defaults.
    """
    cls = settings_class(method)
    types = _field_types(cls)
    d = dict(d or {})
    unknown = sorted(set(d) - set(types))
    if unknown:
        raise ConfigError(f"method {method!r}: unknown settings {unknown}; known: {list(types)}")
    values = {k: _coerce(v, types[k], f"{method} setting {k!r}") for k, v in d.items()}
    base = default_settings(method, preset) if preset is not None else cls()
    return dataclasses.replace(base, **values) if values else base


def parse_settings(method: str, pairs: Iterable[str], base: Any = None) -> Any:
    """Apply ``["field=value", ...]`` (the CLI's ``--settings``) to ``base`` (default: the method's defaults).

    Raises ConfigError for a malformed pair, an unknown field (listing the known ones) or a value
    that does not fit the field's type or the class's own checks.
    """
    cls = settings_class(method)
    types = _field_types(cls)
    values: dict[str, Any] = {}
    for pair in pairs:
        name, sep, raw = str(pair).partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name:
            raise ConfigError(f"a setting must be written NAME=VALUE, got {pair!r}")
        if name not in types:
            known = ", ".join(types) or "none"
            raise ConfigError(f"method {method!r} has no setting {name!r}; its settings: {known}")
        values[name] = _coerce(raw.strip(), types[name], f"{method} setting {name!r}")
    base = cls() if base is None else base
    if not isinstance(base, cls):
        raise ConfigError(f"method {method!r}: settings must be a {cls.__name__}, got {type(base).__name__}")
    return dataclasses.replace(base, **values) if values else base


def settings_hint(method: str, preset: str = "cpu-small") -> str:
    """One line for forms: ``method``'s settings as ``NAME=DEFAULT`` pairs for ``preset`` (what ``--settings`` takes)."""
    d = dataclasses.asdict(default_settings(method, preset))
    if not d:
        return f"{method} has no settings of its own."
    pairs = " ".join(f"{k}={','.join(map(str, v)) if isinstance(v, (list, tuple)) else v}" for k, v in d.items())
    return f"NAME=VALUE pairs separated by spaces; {method}'s settings and defaults: {pairs}"


def settings_dict(settings: Any) -> dict[str, Any]:
    """JSON-ready dict of a settings instance (tuples become lists)."""
    return dataclasses.asdict(settings)


__all__ = [
    "NoSettings", "default_settings", "field_types", "parse_settings", "settings_class",
    "settings_dict", "settings_from_dict", "settings_hint",
]
