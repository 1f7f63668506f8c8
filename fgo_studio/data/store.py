"""ReplayStore: a crash-safe, append-only episode store in DP3's zarr (format 2) layout.

Layout (what DP3's ``ReplayBuffer`` and diffusion_policy read)::

    PATH/.zgroup, .zattrs           root group; .zattrs = dataset attributes + commit record
    PATH/data/<key>                 array (n_steps, *step_shape), chunked along time
    PATH/meta/episode_ends          int64 (n_episodes,), cumulative ends (exclusive)

Commit point. An append writes, in order: the data arrays (resize + chunks), then
``meta/episode_ends``, then the root ``.zattrs`` with the new ``n_episodes`` (and key table).
zarr's ``DirectoryStore`` writes every key to a temporary file and ``os.replace``-s it, so the
``.zattrs`` write is one atomic step: before it the episode does not exist, after it it does.
Readers only look at the committed prefix (``episode_ends[:n_episodes]``, ``data[:n_steps]``),
so a reader running beside a live writer never sees half an episode. Before growing anything an
append commits an ``appending`` record; opening with ``mode="a"`` repairs only such a marked torn
append (truncates arrays and ``episode_ends`` to the commit, removes the arrays and ``*.partial``
temp files it left), so DP3's reader, which trusts ``meta/episode_ends``, sees a consistent store
again. Rows or episode ends beyond the commit that no marked append explains were written by
something else (DP3's ``ReplayBuffer.add_episode``): the open refuses and changes nothing, and
:meth:`ReplayStore.adopt` (``fgo-studio dataset adopt``) commits them. Arrays the store never
committed are never deleted. One writer at a time is enforced with an ``flock`` on ``PATH/.lock``.

Crash safety covers process death (SIGKILL); files are not fsync-ed, so a power loss may lose
the last appends (the OS may reorder writes to disk).
"""

from __future__ import annotations

import fcntl
import os
import shutil
import uuid
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from fgo_studio.errors import DatasetError
from fgo_studio.data.schema import (
    DP3_TASK,
    LEGACY_SIM_STATE_KEY,
    READABLE_SCHEMAS,
    REQUIRED_KEYS,
    SCHEMA_VERSION,
    SIM_STATE_KEY,
    chunk_steps,
    expected_dtype,
    validate_attrs,
)

_LOCK_NAME = ".lock"

_OWNED_ATTRS = ("schema_version", "n_episodes", "keys", "partial", "partial_info", "appending")
"""Root attributes the store writes itself; callers may not set them."""

RECORD_ATTRS = ("n_episodes", "keys", "partial")
"""Root attributes of our commit record; a zarr with none of them and no schema is DP3's own."""

DP3_COLOR_KEY = "pc_color"
"""Colour channels of a DP3 ``point_cloud`` (T, P, C > 3), kept apart from the xyz cloud.
Not named ``point_cloud_*``: that prefix means an xyz cloud (``config.is_point_cloud_key``)."""

_DP3_READ_ONLY = (
    "{path!r} is a zarr in DP3's own layout (no FGO Studio commit record) and opens read-only; "
    "to write, export or copy it into a new dataset"
)


@dataclass(frozen=True)
class _View:
    """How a logical key reads from ``data/<name>``: optional channel slice and dtype cast."""

    name: str
    channels: slice | None = None
    dtype: np.dtype | None = None


def _refuse_foreign_layout(path: str) -> None:
    """Refuse to write (or even create a lock file) in a zarr without our commit record."""
    import json

    try:
        with open(os.path.join(path, ".zattrs")) as f:
            attrs = json.load(f)
    except FileNotFoundError:
        attrs = {}
    except (OSError, ValueError):
        return  # unreadable: the full open reports it
    if "schema_version" not in attrs and not any(k in attrs for k in RECORD_ATTRS) and os.path.isdir(os.path.join(path, "data")):
        if os.path.isfile(os.path.join(path, "meta", "episode_ends", ".zarray")):
            raise DatasetError(_DP3_READ_ONLY.format(path=path))


def _looks_like_dp3(root) -> bool:
    try:
        return "data" in root and "meta" in root and "episode_ends" in root["meta"]
    except Exception:
        return False


def _zarr():
    import zarr

    return zarr


class ReplayStore:
    """Episodes of per-step arrays; open with :meth:`create` or :meth:`open`.

    Attributes:
        path: the dataset folder.
        mode: ``"r"`` (read only, sees committed episodes) or ``"a"`` (append).
    """

    def __init__(self, path: str, mode: str, _lock_fd: int | None = None) -> None:
        self.path = os.fspath(path)
        self.mode = mode
        self._lock_fd = None
        self._load()
        self._lock_fd = _lock_fd  # only once valid, so a failed open does not close it twice

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(cls, path: str | os.PathLike, attrs: Mapping[str, Any]) -> "ReplayStore":
        """Create an empty store at ``path`` and open it for append.

        Args:
            path: folder that must not exist yet.
            attrs: dataset attributes; needs ``task`` (str), ``control_rate`` (Hz),
                ``action_space`` (str), ``source`` (one of ``schema.SOURCES``); ``noise`` (dict)
                defaults to ``{"kind": "none"}``. Any other JSON-ready entries are kept.

        The empty store is built in a temporary sibling folder and renamed into place, so an
        interrupted create leaves nothing behind.
        """
        zarr = _zarr()
        path = os.fspath(path)
        if os.path.exists(path):
            raise DatasetError(f"cannot create a dataset at {path!r}: the path already exists; open it with mode='a' to append")
        user = validate_attrs(attrs)
        parent = os.path.dirname(os.path.abspath(path))
        os.makedirs(parent, exist_ok=True)
        tmp = os.path.join(parent, f".{os.path.basename(path)}.{uuid.uuid4().hex}.creating")
        try:
            root = zarr.open_group(zarr.DirectoryStore(tmp), mode="w")
            root.create_group("data")
            meta = root.create_group("meta")
            meta.zeros("episode_ends", shape=(0,), chunks=(1024,), dtype=np.int64)
            root.attrs.put({**user, "schema_version": SCHEMA_VERSION, "n_episodes": 0, "keys": {}, "partial": {}})
            os.rename(tmp, path)
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise DatasetError(f"cannot create a dataset at {path!r}: {e}") from e
        return cls.open(path, mode="a")

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> "ReplayStore":
        """Open and validate an existing store; ``mode="a"`` also repairs a torn append.

        Raises ``DatasetError`` with its own message for: no such path, not a zarr group,
        missing or wrong ``schema_version``, missing ``data``/``meta/episode_ends``/a key,
        ``episode_ends`` of the wrong dtype or not strictly increasing, a key of the wrong dtype
        or per-step shape, and a key shorter than ``episode_ends`` says.
        """
        path = os.fspath(path)
        if mode not in ("r", "a"):
            raise DatasetError(f"mode must be 'r' or 'a', got {mode!r}")
        if not os.path.isdir(path):
            raise DatasetError(f"no dataset at {path!r}: the folder does not exist")
        if not os.path.isfile(os.path.join(path, ".zgroup")):
            raise DatasetError(f"{path!r} is not a zarr group (no .zgroup); expected a dataset made by 'fgo-studio generate'")
        lock_fd = None
        if mode == "a":
            _refuse_foreign_layout(path)
            lock_fd = os.open(os.path.join(path, _LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(lock_fd)
                raise DatasetError(f"{path!r} is open for append by another process; one writer at a time") from None
        try:
            if mode == "a":
                from fgo_studio.data.migrate import finish_pending

                finish_pending(path)  # a migration killed after its commit: drop its leftovers
            store = cls(path, mode, lock_fd)
        except BaseException:
            if lock_fd is not None:
                os.close(lock_fd)
            raise
        if mode == "a":
            try:
                store._repair()
            except BaseException:
                store.close()  # the store owns the lock now: close it once, through the store
                raise
        return store

    @classmethod
    def adopt(cls, path: str | os.PathLike) -> dict[str, Any]:
        """Commit episodes that another writer appended beyond the commit point (``dataset adopt``).

        DP3's ``ReplayBuffer.add_episode`` grows every array and ``meta/episode_ends`` but knows
        nothing of our commit record; this makes those episodes ours. Every complete key must
        then cover exactly the new ``episode_ends[-1]`` rows (a rendered key that does not is
        demoted to partial, to be rendered); arrays we never committed are left as they are.
        Returns ``{"path", "adopted", "n_episodes", "demoted", "ignored_arrays"}``.
        """
        path = os.fspath(path)
        if not os.path.isdir(path):
            raise DatasetError(f"no dataset at {path!r}: the folder does not exist")
        _refuse_foreign_layout(path)
        lock_fd = os.open(os.path.join(path, _LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise DatasetError(f"{path!r} is open for append by another process; one writer at a time") from None
            store = cls(path, "a", lock_fd)
        except BaseException:
            os.close(lock_fd)
            raise
        with store:
            if store._attrs.get("appending") is not None:
                store._repair()  # our own torn append goes first; what remains beyond it is foreign
            return store._adopt_tail()

    def _adopt_tail(self) -> dict[str, Any]:
        ends_arr = self._root["meta"]["episode_ends"]
        data = self._root["data"]
        n_old, steps_old = self._n, self.n_steps
        all_ends = np.asarray(ends_arr[:], dtype=np.int64)
        new_ends = all_ends[n_old:]
        live = set(self._keys) | set(self._partial)
        ignored = sorted(k for k in data.array_keys() if k not in live)
        if len(new_ends) == 0:
            if any(v > 0 for v in self.foreign_tail()["rows"].values()):
                raise DatasetError(
                    f"{self.path!r} has rows beyond its {steps_old} committed steps but no episode ends for them "
                    f"({self.foreign_tail()['rows']}); they cannot be adopted as episodes: copy the folder and truncate by hand"
                )
            return {"path": self.path, "adopted": 0, "n_episodes": n_old, "demoted": [], "ignored_arrays": ignored}
        prev = np.concatenate([[steps_old], new_ends[:-1]])
        if np.any(new_ends <= prev):
            raise DatasetError(f"'meta/episode_ends' beyond the commit must be strictly increasing after {steps_old}, found {new_ends.tolist()[:20]}")
        total = int(new_ends[-1])
        derived = set(self._attrs.get("derived_keys", []))
        keys, partial = dict(self._keys), dict(self._partial)
        pinfo = dict(self._attrs.get("partial_info", {}))
        demoted = []
        for key in sorted(keys):
            rows = int(data[key].shape[0])
            if rows > total:
                raise DatasetError(f"'data/{key}' has {rows} rows, more than the last episode end {total}; cannot adopt: copy the folder and fix it by hand")
            if rows < total:
                if key not in derived:
                    raise DatasetError(
                        f"'data/{key}' has {rows} rows but the episode ends need {total}: the foreign episodes lack "
                        f"required key {key!r}; cannot adopt them"
                    )
                partial[key], pinfo[key] = n_old, keys.pop(key)
                demoted.append(key)
        for key in set(partial) | set(demoted):
            arr = data[key]
            if arr.shape[0] != total:
                arr.resize((total, *arr.shape[1:]))
        for key in keys:
            arr = data[key]
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr[steps_old:total])):
                raise DatasetError(f"the foreign rows of 'data/{key}' hold NaN or inf; cannot adopt them")
        adopted = [*self._attrs.get("adopted", []), {"first_episode": n_old, "n_episodes": len(new_ends)}]
        self._commit(n_episodes=len(all_ends), keys=keys, partial=partial, partial_info=pinfo, adopted=adopted)
        self._ends = all_ends
        return {"path": self.path, "adopted": len(new_ends), "n_episodes": self._n, "demoted": demoted, "ignored_arrays": ignored}

    def close(self) -> None:
        """Release the writer lock (no-op for readers)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "ReplayStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def refresh(self) -> None:
        """Re-read the commit record, e.g. in a viewer while a recorder appends."""
        self._load()

    # ------------------------------------------------------------------ loading + validation
    def _load(self) -> None:
        try:
            self._load_checked()
        except DatasetError:
            raise
        except Exception as e:  # a metadata file zarr cannot parse, a chunk that will not decode, ...
            raise DatasetError(f"{self.path!r} is corrupt and cannot be read: {type(e).__name__}: {e}") from e

    def _load_checked(self) -> None:
        zarr = _zarr()
        path = self.path
        try:
            root = zarr.open_group(zarr.DirectoryStore(path), mode="r+" if self.mode == "a" else "r")
            attrs = root.attrs.asdict()
        except Exception as e:  # zarr raises many kinds on a broken group
            raise DatasetError(f"{path!r} is not a readable zarr group: {type(e).__name__}: {e}") from e
        if "schema_version" not in attrs:
            if not any(k in attrs for k in RECORD_ATTRS) and _looks_like_dp3(root):
                if self.mode == "a":
                    raise DatasetError(_DP3_READ_ONLY.format(path=path))
                self._load_dp3(root, attrs)
                return
            raise DatasetError(f"{path!r} has no 'schema_version' attribute; expected an FGO Studio dataset (schema {SCHEMA_VERSION})")
        version = attrs["schema_version"]
        if version not in READABLE_SCHEMAS:
            raise DatasetError(
                f"{path!r} has schema version {version!r}; this FGO Studio reads schemas {list(READABLE_SCHEMAS)}"
            )
        if version != SCHEMA_VERSION and self.mode == "a":
            raise DatasetError(
                f"{path!r} has schema version {version} and opens read-only; "
                f"upgrade it with 'fgo-studio dataset migrate {path}' to write to it"
            )
        n = attrs.get("n_episodes")
        keys = attrs.get("keys")
        partial = attrs.get("partial", {})
        if not isinstance(n, int) or n < 0 or not isinstance(keys, dict) or not isinstance(partial, dict):
            raise DatasetError(f"{path!r} has a broken commit record: n_episodes={n!r}, keys={keys!r}")
        # Logical key -> array name under data/ (they differ only for older schemas).
        disk: dict[str, _View] = {}
        if version == 1 and LEGACY_SIM_STATE_KEY in keys:
            keys = {(SIM_STATE_KEY if k == LEGACY_SIM_STATE_KEY else k): v for k, v in keys.items()}
            disk[SIM_STATE_KEY] = _View(LEGACY_SIM_STATE_KEY)
        if "data" not in root or not isinstance(root["data"], zarr.hierarchy.Group):
            raise DatasetError(f"{path!r} is missing the 'data' group")
        if "meta" not in root or "episode_ends" not in root["meta"]:
            raise DatasetError(f"{path!r} is missing 'meta/episode_ends'")
        ends_arr = root["meta"]["episode_ends"]
        if ends_arr.dtype != np.int64 or ends_arr.ndim != 1:
            raise DatasetError(f"'meta/episode_ends' must be 1-D int64, found {ends_arr.ndim}-D {ends_arr.dtype}")
        if ends_arr.shape[0] < n:
            raise DatasetError(f"'meta/episode_ends' has {ends_arr.shape[0]} entries but {n} episodes are committed")
        ends = np.asarray(ends_arr[:n], dtype=np.int64)
        if n and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
            raise DatasetError(f"'meta/episode_ends' must be strictly increasing and > 0 (no empty episodes), found {ends.tolist()[:20]}")
        n_steps = int(ends[-1]) if n else 0
        data = root["data"]
        partial = {k: int(v) for k, v in partial.items()}
        self._stale_partial: list[str] = []
        pinfo = attrs.get("partial_info", {})
        for key, rec in pinfo.items():
            # A partial key whose array is missing or of another shape was torn while being
            # (re)started: it covers no episode yet, and mode "a" recreates it.
            arr = data.get(key) if key in partial else None
            if arr is None or not hasattr(arr, "dtype") or tuple(arr.shape[1:]) != tuple(rec["shape"]) or arr.dtype != np.dtype(rec["dtype"]) or arr.shape[0] < n_steps:
                if key in partial:
                    partial[key] = 0
                    self._stale_partial.append(key)
        for key, rec in keys.items():
            name = disk[key].name if key in disk else key
            if name not in data:
                raise DatasetError(f"{path!r} is missing key 'data/{name}' (committed keys: {sorted(keys)})")
            arr = data[name]
            want = np.dtype(rec["dtype"])
            if arr.dtype != want or (expected_dtype(key) is not None and arr.dtype != expected_dtype(key)):
                raise DatasetError(f"'data/{name}' has dtype {arr.dtype}, expected {expected_dtype(key) or want}")
            if tuple(arr.shape[1:]) != tuple(rec["shape"]):
                raise DatasetError(f"'data/{name}' has per-step shape {tuple(arr.shape[1:])}, expected {tuple(rec['shape'])}")
            if arr.shape[0] < n_steps:
                raise DatasetError(
                    f"'data/{name}' has {arr.shape[0]} steps but meta/episode_ends says {n_steps}; the dataset is corrupt"
                )
        self._root = root
        self._attrs = attrs
        self._n = n
        self._ends = ends
        self._keys = {k: dict(v) for k, v in keys.items()}
        self._partial = partial
        self._views = disk
        self.format = "fgo_studio"

    def _load_dp3(self, root, attrs: dict[str, Any]) -> None:
        """A zarr in DP3's own layout (no commit record): a read-only view in our key names.

        ``data/state`` (proprioception) shows as ``agent_pos``; ``data/point_cloud`` ``(T, P, C)``
        as ``point_cloud`` (xyz, float32) plus ``pc_color`` ``(T, P, C - 3)`` when ``C > 3``;
        ``action`` as float32; every other array (``img``, ``depth``, ...) as it is. There is no
        simulator state, so features that need one (render, evaluation, replay in the sim) say so.
        """
        path = self.path
        ends_arr = root["meta"]["episode_ends"]
        if ends_arr.ndim != 1 or ends_arr.dtype.kind not in "iu":
            raise DatasetError(f"DP3 dataset {path!r}: 'meta/episode_ends' must be 1-D integers, found {ends_arr.ndim}-D {ends_arr.dtype}")
        ends = np.asarray(ends_arr[:], dtype=np.int64)
        n = len(ends)
        if n and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
            raise DatasetError(f"DP3 dataset {path!r}: 'meta/episode_ends' must be strictly increasing and > 0, found {ends.tolist()[:20]}")
        n_steps = int(ends[-1]) if n else 0
        data = root["data"]
        views: dict[str, _View] = {}
        keys: dict[str, dict] = {}

        def add(key: str, view: _View, shape: tuple[int, ...], dtype: np.dtype) -> None:
            views[key] = view
            keys[key] = {"dtype": np.dtype(dtype).str, "shape": list(shape)}

        names = sorted(data.array_keys())
        for name in names:
            arr = data[name]
            if arr.ndim == 0 or arr.shape[0] < n_steps:
                raise DatasetError(
                    f"DP3 dataset {path!r}: 'data/{name}' has {arr.shape[0] if arr.ndim else 0} steps but meta/episode_ends says {n_steps}"
                )
            step = tuple(arr.shape[1:])
            if name == "point_cloud":
                if len(step) != 2 or step[1] < 3:
                    raise DatasetError(f"DP3 dataset {path!r}: 'data/point_cloud' must be (T, P, 3 or more), found {arr.shape}")
                add("point_cloud", _View(name, slice(0, 3), np.dtype(np.float32)), (step[0], 3), np.float32)
                if step[1] > 3:
                    add(DP3_COLOR_KEY, _View(name, slice(3, None), np.dtype(np.float32)), (step[0], step[1] - 3), np.float32)
            elif name == "state":
                if "agent_pos" in names:
                    continue  # both present: agent_pos is the proprioception; a DP3 'state' would be ambiguous
                add("agent_pos", _View(name, None, np.dtype(np.float32)), step, np.float32)
            elif name in ("action", "agent_pos"):
                add(name, _View(name, None, np.dtype(np.float32)), step, np.float32)
            else:
                add(name, _View(name), step, arr.dtype)
        if "action" not in keys:
            raise DatasetError(f"DP3 dataset {path!r} has no 'data/action'; found {names}")
        exported = attrs.get("fgo_studio_export", {}) if isinstance(attrs.get("fgo_studio_export"), dict) else {}
        user = {k: v for k, v in attrs.items()}
        user["task"] = DP3_TASK  # even for our own export: its keys are DP3's, not the task env's
        if exported.get("task"):
            user["exported_task"] = exported["task"]
        user.setdefault("control_rate", exported.get("control_rate"))
        user.setdefault("action_space", exported.get("action_space", "dp3"))
        user.setdefault("source", "dp3")
        user.setdefault("noise", {"kind": "unknown"})
        user["schema_version"] = None
        user["format"] = "dp3"
        self._root = root
        self._attrs = {**user, "n_episodes": n, "keys": keys, "partial": {}}
        self._n = n
        self._ends = ends
        self._keys = keys
        self._partial = {}
        self._stale_partial = []
        self._views = views
        self.format = "dp3"

    def _repair(self) -> None:
        """Drop what our own torn append left beyond the commit point (mode ``"a"`` only).

        Only a tail that this store's writer marked as in progress (the ``appending`` record,
        committed before any array grows) is removed. Rows or episode ends beyond the commit that
        anything else wrote (DP3's ``ReplayBuffer.add_episode``, a hand edit) make the open fail
        instead, and nothing is changed; ``fgo-studio dataset adopt`` commits them.
        """
        data = self._root["data"]
        ends = self._root["meta"]["episode_ends"]
        pending = self._attrs.get("appending")
        if pending is None:
            self._refuse_foreign(data, ends)
        else:
            for dirpath, _dirs, files in os.walk(self.path):
                for f in files:
                    if f.endswith(".partial"):
                        os.remove(os.path.join(dirpath, f))
            for key in pending.get("new_keys", []):
                if key in data and key not in self._keys and key not in self._partial:
                    del data[key]
        for key in self._stale_partial:
            rec = self._attrs["partial_info"][key]
            self._create_array(key, tuple(rec["shape"]), np.dtype(rec["dtype"]), self.n_steps)
        if self._stale_partial:
            self._commit(partial=self._partial)
            self._stale_partial = []
        if pending is not None:
            for key in set(self._keys) | set(self._partial):
                arr = data[key]
                if arr.shape[0] != self.n_steps:
                    arr.resize((self.n_steps, *arr.shape[1:]))
            if ends.shape[0] != self._n:
                ends.resize((self._n,))
            self._commit(_drop=("appending",))

    def foreign_tail(self) -> dict[str, Any]:
        """What lies beyond the commit point: ``{"episode_ends": extra ends, "rows": {key: extra rows}}``."""
        data = self._root["data"]
        extra_ends = int(self._root["meta"]["episode_ends"].shape[0]) - self._n
        rows = {}
        for key in sorted(set(self._keys) | set(self._partial)):
            extra = int(data[self._view(key).name].shape[0]) - self.n_steps
            if extra:
                rows[key] = extra
        return {"episode_ends": extra_ends, "rows": rows}

    def _refuse_foreign(self, data, ends) -> None:
        tail = self.foreign_tail()
        if tail["episode_ends"] == 0 and not any(v > 0 for v in tail["rows"].values()):
            return
        rows = ", ".join(f"{k} +{v}" for k, v in tail["rows"].items() if v > 0) or "none"
        raise DatasetError(
            f"{self.path!r} holds data beyond its {self._n} committed episodes ({self.n_steps} steps) that FGO Studio "
            f"did not write: {tail['episode_ends']} more episode ends in meta/episode_ends, extra rows: {rows} "
            f"(for example from DP3's ReplayBuffer.add_episode); nothing was changed. Run "
            f"'fgo-studio dataset adopt {self.path}' to commit them as episodes, or copy the folder and open the copy"
        )

    # ------------------------------------------------------------------ reading
    @property
    def n_episodes(self) -> int:
        """Committed episodes."""
        return self._n

    @property
    def n_steps(self) -> int:
        """Committed steps (``episode_ends[-1]``, 0 when empty)."""
        return int(self._ends[-1]) if self._n else 0

    @property
    def episode_ends(self) -> np.ndarray:
        """int64 ``(n_episodes,)`` cumulative exclusive ends (a copy)."""
        return self._ends.copy()

    @property
    def episode_lengths(self) -> np.ndarray:
        """int64 ``(n_episodes,)`` steps per episode."""
        return np.diff(self._ends, prepend=0)

    @property
    def attrs(self) -> dict[str, Any]:
        """Dataset attributes (task, control_rate, action_space, source, noise, schema_version, ...)."""
        return {k: v for k, v in self._attrs.items() if k not in ("n_episodes", "keys", "partial", "partial_info", "appending")}

    def keys(self) -> list[str]:
        """Keys complete for every committed episode (sorted)."""
        return sorted(self._keys)

    def partial_keys(self) -> dict[str, int]:
        """Keys being rendered → how many leading episodes they cover."""
        return dict(self._partial)

    def key_info(self, key: str) -> tuple[tuple[int, ...], np.dtype]:
        """Per-step shape and dtype of ``key``."""
        self._check_key(key)
        rec = self._keys[key]
        return tuple(rec["shape"]), np.dtype(rec["dtype"])

    def episode_slice(self, i: int) -> slice:
        """Global step range of episode ``i``."""
        if not 0 <= i < self._n:
            raise DatasetError(f"episode index {i} out of range; the dataset has {self._n} episodes")
        start = int(self._ends[i - 1]) if i else 0
        return slice(start, int(self._ends[i]))

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Steps ``[start, stop)`` of ``key`` (committed steps only)."""
        self._check_key(key)
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        view = self._view(key)
        try:
            x = np.asarray(self._root["data"][view.name][start:stop])
        except Exception as e:  # a damaged chunk file
            raise DatasetError(f"cannot read steps {start}:{stop} of 'data/{view.name}' in {self.path!r}: {type(e).__name__}: {e}") from e
        if view.channels is not None:
            x = np.ascontiguousarray(x[..., view.channels])
        if view.dtype is not None and x.dtype != view.dtype:
            x = x.astype(view.dtype)
        return x

    def _view(self, key: str) -> "_View":
        return self._views.get(key) or _View(key)

    def get_episode(self, i: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Episode ``i`` as ``{key: (T, *step_shape)}`` for ``keys`` (default: all complete keys)."""
        sl = self.episode_slice(i)
        return {k: self.read(k, sl.start, sl.stop) for k in (self.keys() if keys is None else keys)}

    def _check_key(self, key: str) -> None:
        if key not in self._keys:
            raise DatasetError(f"key {key!r} not in dataset {self.path!r}; available: {self.keys()}")

    # ------------------------------------------------------------------ writing
    def _require_writer(self) -> None:
        if self.mode != "a" or self._lock_fd is None:
            raise DatasetError(f"dataset {self.path!r} is open read-only; open it with mode='a' to write")

    def _commit(self, _drop: tuple[str, ...] = (), **changes: Any) -> None:
        """The commit point: one atomic write of the root ``.zattrs`` (``_drop``: records to remove)."""
        attrs = {k: v for k, v in {**self._attrs, **changes}.items() if k not in _drop}
        self._root.attrs.put(attrs)
        self._attrs = attrs
        self._n = int(attrs["n_episodes"])
        self._keys = {k: dict(v) for k, v in attrs["keys"].items()}
        self._partial = {k: int(v) for k, v in attrs.get("partial", {}).items()}

    def _create_array(self, key: str, step_shape: tuple[int, ...], dtype: np.dtype, length: int):
        data = self._root["data"]
        if key in data:
            del data[key]
        ch = chunk_steps(key, step_shape, dtype.itemsize)
        return data.zeros(key, shape=(length, *step_shape), chunks=(ch, *step_shape), dtype=dtype)

    def append_episode(self, episode: Mapping[str, np.ndarray], attrs_update: Mapping[str, Any] | None = None) -> int:
        """Append one episode atomically; returns its index.

        Args:
            episode: ``{key: (T, *step_shape)}`` with the same ``T >= 1`` for every key. Must hold
                ``action`` and ``sim_state`` (:data:`~fgo_studio.data.schema.SIM_STATE_KEY`); after the first episode the keys must match the store's
                (keys listed in ``derived_keys`` — rendered observations — may be left out and
                become partial, to be rendered later).
            attrs_update: user attributes written in the same commit (e.g. generation progress),
                so they change exactly when the episode appears.
        """
        self._require_writer()
        attrs_extra = dict(attrs_update or {})
        bad = [k for k in attrs_extra if k in _OWNED_ATTRS]
        if bad:
            raise DatasetError(f"attributes {bad} are owned by the store")
        ep = {k: np.asarray(v) for k, v in episode.items()}
        if LEGACY_SIM_STATE_KEY in ep:
            raise DatasetError(
                f"key {LEGACY_SIM_STATE_KEY!r} is not stored (schema {SCHEMA_VERSION}): in DP3's layout it means proprioception; "
                f"put the MuJoCo state under {SIM_STATE_KEY!r} and proprioception under 'agent_pos'"
            )
        missing = [k for k in REQUIRED_KEYS if k not in ep]
        if missing:
            raise DatasetError(f"episode is missing required keys {missing}; got {sorted(ep)}")
        lengths = {k: (v.shape[0] if v.ndim else None) for k, v in ep.items()}
        T = lengths["action"]
        if not T or any(t != T for t in lengths.values()):
            raise DatasetError(f"every key of an episode needs the same length T >= 1; got {lengths}")
        derived = set(self._attrs.get("derived_keys", []))
        keys, partial = dict(self._keys), dict(self._partial)
        if self._n:
            extra = sorted(set(ep) - set(keys) - set(partial))
            lacking = sorted(set(keys) - set(ep))
            if extra or any(k not in derived for k in lacking):
                raise DatasetError(
                    f"episode keys do not match the dataset: missing {[k for k in lacking if k not in derived]}, "
                    f"unexpected {extra}; dataset keys: {sorted(keys)}"
                )
            pinfo = dict(self._attrs.get("partial_info", {}))
            for k in lacking:  # a rendered key: demote to partial, render resumes from here
                partial[k] = self._n
                pinfo[k] = keys[k]
            if lacking:
                attrs_extra["partial_info"] = pinfo
            for k in set(ep) & set(partial):
                ep.pop(k)  # partial keys are filled by render, in episode order
        for k, v in ep.items():
            want = np.dtype(keys[k]["dtype"]) if k in keys else expected_dtype(k)
            if want is not None and v.dtype != want:
                if not np.can_cast(v.dtype, want, casting="same_kind"):
                    raise DatasetError(f"key {k!r} has dtype {v.dtype}, expected {want}")
                ep[k] = v = v.astype(want)
            if k in keys and tuple(v.shape[1:]) != tuple(keys[k]["shape"]):
                raise DatasetError(f"key {k!r} has per-step shape {tuple(v.shape[1:])}, expected {tuple(keys[k]['shape'])}")
            if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
                raise DatasetError(f"key {k!r} holds NaN or inf values; refusing to store them")
        start, stop = self.n_steps, self.n_steps + T
        data = self._root["data"]
        # Mark the tail as ours before anything grows, so a reopen after a crash may drop it.
        self._commit(appending={"n_episodes": self._n + 1, "n_steps": stop, "new_keys": sorted(set(ep) - set(keys))})
        for k, v in ep.items():
            if k in keys:
                arr = data[k]
                arr.resize((stop, *arr.shape[1:]))
            else:
                arr = self._create_array(k, tuple(v.shape[1:]), v.dtype, stop)
                keys[k] = {"dtype": v.dtype.str, "shape": list(v.shape[1:])}
            arr[start:stop] = v
        for k in partial:
            arr = data[k]
            arr.resize((stop, *arr.shape[1:]))
        ends = self._root["meta"]["episode_ends"]
        ends.resize((self._n + 1,))
        ends[self._n] = stop
        for k in list(keys):
            if k in partial:
                keys.pop(k)
        self._commit(_drop=("appending",), **attrs_extra, n_episodes=self._n + 1, keys=keys, partial=partial)
        self._ends = np.append(self._ends, np.int64(stop))
        return self._n - 1

    def drop_last_episode(self, attrs_update: Mapping[str, Any] | None = None) -> int:
        """Remove the last committed episode atomically (re-record); returns its index.

        The commit record with one episode fewer is the commit point, written together with an
        ``appending`` mark on the tail it leaves, so a SIGKILL before the arrays are truncated is
        repaired by the next ``mode="a"`` open exactly like a torn append. Partial (rendered) keys
        that covered the episode cover one fewer. ``attrs_update`` goes in the same commit.
        """
        self._require_writer()
        if not self._n:
            raise DatasetError(f"dataset {self.path!r} has no episode to drop")
        attrs_extra = dict(attrs_update or {})
        bad = [k for k in attrs_extra if k in _OWNED_ATTRS]
        if bad:
            raise DatasetError(f"attributes {bad} are owned by the store")
        n = self._n - 1
        stop = int(self._ends[n - 1]) if n else 0
        partial = {k: min(v, n) for k, v in self._partial.items()}
        self._commit(**attrs_extra, n_episodes=n, partial=partial,
                     appending={"n_episodes": n, "n_steps": stop, "new_keys": []})
        self._ends = self._ends[:n]
        data = self._root["data"]
        for key in set(self._keys) | set(self._partial):
            arr = data[self._view(key).name]
            arr.resize((stop, *arr.shape[1:]))
        self._root["meta"]["episode_ends"].resize((n,))
        self._commit(_drop=("appending",))
        return n

    # --- rendered (derived) keys, filled episode by episode -------------------
    def begin_derived_key(self, key: str, step_shape: tuple[int, ...], dtype: Any = np.float32, restart: bool = False) -> int:
        """Start (or resume) a rendered key; returns the first episode it still lacks.

        A key already complete with the same shape and dtype returns ``n_episodes``; with another
        shape (or ``restart=True``) it is dropped and started again (re-render with other cameras
        or point counts).
        """
        self._require_writer()
        dtype = np.dtype(dtype)
        want = expected_dtype(key)
        if want is not None and dtype != want:
            raise DatasetError(f"key {key!r} must have dtype {want}, got {dtype}")
        info = {"dtype": dtype.str, "shape": list(step_shape)}
        pinfo = dict(self._attrs.get("partial_info", {}))
        if key in self._keys and self._keys[key] == info and not restart:
            return self._n
        if key in self._partial and pinfo.get(key) == info and not restart:
            return self._partial[key]
        keys, partial = dict(self._keys), dict(self._partial)
        keys.pop(key, None)
        partial[key] = 0
        pinfo[key] = info
        derived = sorted(set(self._attrs.get("derived_keys", [])) | {key})
        # Commit "key is partial with 0 episodes" first, then replace the array.
        self._commit(keys=keys, partial=partial, partial_info=pinfo, derived_keys=derived)
        self._create_array(key, tuple(step_shape), dtype, self.n_steps)
        return 0

    def write_derived_episode(self, key: str, i: int, values: np.ndarray) -> None:
        """Write episode ``i`` of a partial key and commit it (episodes go in order)."""
        self._require_writer()
        if key not in self._partial:
            raise DatasetError(f"key {key!r} is not being rendered; call begin_derived_key first")
        if i != self._partial[key]:
            raise DatasetError(f"key {key!r} covers {self._partial[key]} episodes; the next to write is that one, got {i}")
        info = self._attrs["partial_info"][key]
        sl = self.episode_slice(i)
        values = np.asarray(values, dtype=np.dtype(info["dtype"]))
        if values.shape != (sl.stop - sl.start, *info["shape"]):
            raise DatasetError(f"key {key!r} episode {i} needs shape {(sl.stop - sl.start, *info['shape'])}, got {values.shape}")
        self._root["data"][key][sl] = values
        keys, partial = dict(self._keys), dict(self._partial)
        pinfo = dict(self._attrs["partial_info"])
        if i + 1 == self._n:
            partial.pop(key)
            keys[key] = pinfo.pop(key)
        else:
            partial[key] = i + 1
        self._commit(keys=keys, partial=partial, partial_info=pinfo)

    def update_attrs(self, **attrs: Any) -> None:
        """Set user attributes (not the commit record), atomically."""
        self._require_writer()
        bad = [k for k in attrs if k in _OWNED_ATTRS]
        if bad:
            raise DatasetError(f"attributes {bad} are owned by the store")
        self._commit(**attrs)

    def __repr__(self) -> str:
        return f"ReplayStore({self.path!r}, mode={self.mode!r}, n_episodes={self._n}, n_steps={self.n_steps}, keys={self.keys()})"
