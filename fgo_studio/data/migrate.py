"""Upgrade a dataset to the current schema in place, crash-safely (``fgo-studio dataset migrate``).

Schema 1 → 2 renames the MuJoCo state ``data/state`` to ``data/sim_state``. The steps, each of
which leaves a dataset that opens as either the old or the new schema (never half):

1. ``PATH/.migrate.json`` records the migration (so a rerun knows which leftovers are its own);
2. ``data/state`` is hard-linked (copied where links fail) into ``PATH/.migrate.tmp`` and that
   folder is renamed to ``data/sim_state`` — schema-1 readers ignore an uncommitted array;
3. the root ``.zattrs`` is rewritten with ``schema_version = 2`` and the renamed key table — the
   commit point, one atomic ``os.replace``;
4. ``data/state`` and the marker are removed.

Hard links are safe because zarr's ``DirectoryStore`` never writes into an existing file: it
writes a temporary file and renames it over the old one. A process killed at any point leaves a
dataset that opens; running ``migrate`` again finishes the job. The marker and step 4
(:func:`~fgo_studio.data.migrate_pending.finish_pending`, which every ``mode="a"`` open of the
store also runs) live in :mod:`fgo_studio.data.migrate_pending`, below both this module and the store.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
from typing import Any, Callable

from fgo_studio.atomic import atomic_write_json
from fgo_studio.errors import DatasetError
from fgo_studio.data.migrate_pending import MARKER, TMP_DIR, finish_pending
from fgo_studio.data.schema import LEGACY_SIM_STATE_KEY, SCHEMA_VERSION, SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore


def _link_tree(src: str, dst: str) -> None:
    """Hard-link every file of ``src`` into a new folder ``dst`` (copies where links fail)."""

    def link(s: str, d: str) -> None:
        try:
            os.link(s, d)
        except OSError:
            shutil.copy2(s, d)

    shutil.copytree(src, dst, copy_function=link)


def _rename_key(d: dict, old: str, new: str) -> dict:
    return {(new if k == old else k): v for k, v in d.items()}


def migrate_dataset(path: str | os.PathLike, on_step: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Upgrade the dataset at ``path`` to :data:`SCHEMA_VERSION` in place.

    Args:
        path: dataset folder.
        on_step: called with the name of each step once it is done (``locked``, ``marked``,
            ``linked``, ``committed``, ``cleaned``); the crash tests kill the process there.

    Returns ``{"path", "from", "to", "changed"}``. Raises ``DatasetError`` when the folder is not a
    dataset, is open for append elsewhere, or holds a schema this version cannot upgrade.
    """
    path = os.fspath(path)
    step = on_step or (lambda name: None)
    ReplayStore.open(path, mode="r")  # validates: a dataset of a readable schema
    lock_fd = os.open(os.path.join(path, ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DatasetError(f"{path!r} is open for append by another process; close it before migrating") from None
        step("locked")
        zattrs = os.path.join(path, ".zattrs")
        with open(zattrs) as f:
            attrs = json.load(f)
        version = attrs.get("schema_version")
        if version == SCHEMA_VERSION:
            changed = finish_pending(path)
            return {"path": path, "from": version, "to": SCHEMA_VERSION, "changed": changed}
        if version != 1:
            raise DatasetError(f"{path!r} has schema version {version!r}; migrate upgrades schema 1 to {SCHEMA_VERSION}")
        keys = attrs["keys"]
        if SIM_STATE_KEY in keys or SIM_STATE_KEY in attrs.get("partial", {}):
            raise DatasetError(f"{path!r} (schema 1) already has a key {SIM_STATE_KEY!r}; it cannot be migrated automatically")
        moves = {LEGACY_SIM_STATE_KEY: SIM_STATE_KEY} if LEGACY_SIM_STATE_KEY in keys else {}
        marker = os.path.join(path, MARKER)
        atomic_write_json(marker, {"from": 1, "to": SCHEMA_VERSION, "moves": moves}, suffix=".partial")
        step("marked")
        data = os.path.join(path, "data")
        for old, new in moves.items():
            tmp = os.path.join(path, TMP_DIR)
            shutil.rmtree(tmp, ignore_errors=True)  # ours: a rerun after a kill
            _link_tree(os.path.join(data, old), tmp)
            shutil.rmtree(os.path.join(data, new), ignore_errors=True)  # ours too (marker present, key not committed)
            os.rename(tmp, os.path.join(data, new))
        step("linked")
        new_attrs = dict(attrs)
        for old, new in moves.items():
            new_attrs["keys"] = _rename_key(new_attrs["keys"], old, new)
            for name in ("partial", "partial_info"):
                if name in new_attrs:
                    new_attrs[name] = _rename_key(new_attrs[name], old, new)
            if "derived_keys" in new_attrs:
                new_attrs["derived_keys"] = [new if k == old else k for k in new_attrs["derived_keys"]]
        new_attrs["schema_version"] = SCHEMA_VERSION
        new_attrs["migrated_from"] = 1
        atomic_write_json(zattrs, new_attrs, suffix=".partial")  # the commit point
        step("committed")
        finish_pending(path)
        step("cleaned")
        ReplayStore.open(path, mode="r")
        return {"path": path, "from": 1, "to": SCHEMA_VERSION, "changed": True}
    finally:
        os.close(lock_fd)
