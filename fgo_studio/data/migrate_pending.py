"""A schema migration's leftovers: its marker, its temp folder, and finishing one killed after its commit.

:func:`fgo_studio.data.migrate.migrate_dataset` writes ``PATH/.migrate.json`` (``{"from", "to",
"moves": {old key: new key}}``) before it touches anything and links the renamed array through
``PATH/.migrate.tmp``. Once the root ``.zattrs`` says the new schema (the commit point), what is
left is only cleanup: the old arrays of ``moves``, the temp folder and the marker. Both the
migration and :meth:`ReplayStore.open(mode="a") <fgo_studio.data.store.ReplayStore.open>` finish
that cleanup, so this sits below both of them.
"""

from __future__ import annotations

import json
import os
import shutil

from fgo_studio.data.schema import SCHEMA_VERSION

MARKER = ".migrate.json"
TMP_DIR = ".migrate.tmp"


def finish_pending(path: str) -> bool:
    """Finish a migration whose commit happened but whose cleanup did not; returns True if one was."""
    marker = os.path.join(path, MARKER)
    if not os.path.isfile(marker):
        return False
    with open(os.path.join(path, ".zattrs")) as f:
        version = json.load(f).get("schema_version")
    if version != SCHEMA_VERSION:
        return False
    with open(marker) as f:
        rec = json.load(f)
    for old in rec.get("moves", {}):
        shutil.rmtree(os.path.join(path, "data", old), ignore_errors=True)
    shutil.rmtree(os.path.join(path, TMP_DIR), ignore_errors=True)
    os.remove(marker)
    return True
