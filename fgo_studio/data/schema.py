"""Dataset schema: version, required attributes, per-key dtypes and chunk sizes.

The store is zarr format 2 in DP3's layout (``data/<key>`` indexed by time plus
``meta/episode_ends``). The root ``.zattrs`` holds the dataset attributes and the commit
record (``n_episodes``, ``keys``, ``partial``) — see :mod:`fgo_studio.data.store`.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from fgo_studio.config import is_point_cloud_key
from fgo_studio.errors import DatasetError

SCHEMA_VERSION = 2
"""Bumped whenever the layout or the meaning of an attribute changes.

History: 1 stored the flattened MuJoCo state under ``state``; 2 stores it under
:data:`SIM_STATE_KEY`, because DP3's loaders read ``state`` as proprioception and would
silently condition on the full simulator state. Schema-1 datasets open read-only (their
``state`` shows as ``sim_state``); ``fgo-studio dataset migrate PATH`` upgrades them in place.
"""

READABLE_SCHEMAS = (1, 2)
"""Schema versions the store opens (older ones read-only)."""

SIM_STATE_KEY = "sim_state"
"""Dataset key of the flattened MuJoCo state (``env.sim.get_state().flatten()``), float64 (T, S)."""

DP3_TASK = "dp3"
"""The ``task`` a DP3-layout zarr shows: it has no simulator state and no FGO Studio task."""

NO_SIM_STATE = (
    "{what} needs a simulator state, and {path} has none: it is a DP3-layout dataset (point clouds, "
    "proprioception and actions only, no 'sim_state'); training and replaying its point clouds work, "
    "evaluation and rendering need a dataset recorded in FGO Studio's simulator"
)
"""The message for a feature that needs ``sim_state`` on a dataset without it (``.format(what=, path=)``)."""

LEGACY_SIM_STATE_KEY = "state"
"""Where schema 1 stored the MuJoCo state. In DP3's layout ``state`` means proprioception."""

REQUIRED_ATTRS: dict[str, type | tuple[type, ...]] = {
    "task": str,
    "control_rate": (int, float),
    "action_space": str,
    "source": str,
}
"""Attributes every dataset must carry, with their types. ``control_rate`` is in Hz."""

SOURCES = ("teleop", "scripted", "robosuite_import", "synthetic")

REQUIRED_KEYS = ("action", SIM_STATE_KEY)
"""Keys every episode must hold: the action and the flattened MuJoCo state (to rebuild observations)."""

KEY_DTYPES: dict[str, np.dtype] = {
    "action": np.dtype(np.float32),
    "action_delta": np.dtype(np.float32),
    "agent_pos": np.dtype(np.float32),
    "object_state": np.dtype(np.float32),
    SIM_STATE_KEY: np.dtype(np.float64),
    "joint_pos": np.dtype(np.float64),
    "timestamp": np.dtype(np.float64),
}
"""dtypes fixed by docs/interfaces.md; point-cloud keys are float32; other keys are free."""

RESERVED_ATTRS = ("schema_version", "n_episodes", "keys", "partial")
"""Root attributes owned by the store (the commit record); callers may not set them."""


def expected_dtype(key: str) -> np.dtype | None:
    """The dtype a key must have, or ``None`` when the schema leaves it free."""
    if is_point_cloud_key(key):
        return np.dtype(np.float32)
    return KEY_DTYPES.get(key)


def chunk_steps(key: str, step_shape: tuple[int, ...], itemsize: int) -> int:
    """Steps per chunk along time: a few steps for point clouds, ~1 MiB at most otherwise."""
    if is_point_cloud_key(key):
        return 10
    step_bytes = max(1, int(np.prod(step_shape, dtype=np.int64)) * itemsize)
    return int(max(1, min(1000, (1 << 20) // step_bytes)))


def validate_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """Check user attributes for :meth:`ReplayStore.create`; returns a JSON-ready copy.

    Raises ``DatasetError`` naming a missing or mistyped attribute.
    """
    out = dict(attrs)
    for name in RESERVED_ATTRS:
        if name in out:
            raise DatasetError(f"attribute {name!r} is reserved for the store's commit record; remove it")
    for name, typ in REQUIRED_ATTRS.items():
        if name not in out:
            raise DatasetError(f"dataset attributes must include {name!r}; got {sorted(out)}")
        if not isinstance(out[name], typ) or isinstance(out[name], bool):
            raise DatasetError(f"attribute {name!r} must be {typ}, got {out[name]!r}")
    if out["source"] not in SOURCES:
        raise DatasetError(f"attribute 'source' must be one of {SOURCES}, got {out['source']!r}")
    if not out["control_rate"] > 0:
        raise DatasetError(f"attribute 'control_rate' must be > 0 Hz, got {out['control_rate']!r}")
    out.setdefault("noise", {"kind": "none"})
    return out
