"""The write side of :class:`~fgo_studio.data.store.ReplayStore`: create, append, drop, render.

Commit point. An append writes, in order: the data arrays (resize + chunks), then
``meta/episode_ends``, then the root ``.zattrs`` with the new ``n_episodes`` (and key table).
zarr's ``DirectoryStore`` writes every key to a temporary file and ``os.replace``-s it, so the
``.zattrs`` write (:meth:`StoreWriter._commit`) is one atomic step: before it the episode does
not exist, after it it does. Before growing anything an append commits an ``appending`` record,
so a reopen after a crash knows the tail is ours (:mod:`fgo_studio.data.store_recovery`). One
writer at a time is enforced with an ``flock`` on ``PATH/.lock``.
"""

from __future__ import annotations

import errno
import fcntl
import itertools
import json
import os
import shutil
import uuid
from typing import Any, Mapping, Self

import numpy as np

from fgo_studio.errors import DatasetError
from fgo_studio.data.schema import (
    LEGACY_SIM_STATE_KEY,
    REQUIRED_KEYS,
    SCHEMA_VERSION,
    SIM_STATE_KEY,
    chunk_steps,
    expected_dtype,
    validate_attrs,
)
from fgo_studio.data.store_reader import _DP3_READ_ONLY, RECORD_ATTRS, StoreReader, _zarr, chunk_key

_LOCK_NAME = ".lock"

def chunk_filters() -> list:
    """zarr filters of every array a new dataset gets: a CRC-32 per chunk (numcodecs ``crc32``, checksum
    first), so a flipped byte fails the read (``dataset verify``, any open) instead of passing as data.

    Applied before the compressor (zarr v2 has no post-compression codecs), it checks the
    decompressed bytes; a flip in the compressed bytes either breaks the decompression or changes
    those. ``{"id": "crc32"}`` is in every numcodecs DP3's reader uses, so DP3 still opens the store.
    """
    from numcodecs import CRC32

    return [CRC32()]


_OWNED_ATTRS = ("schema_version", "n_episodes", "keys", "partial", "partial_info", "appending")
"""Root attributes the store writes itself; callers may not set them."""


def _refuse_foreign_layout(path: str) -> None:
    """Refuse to write (or even create a lock file) in a zarr without our commit record."""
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


def read_only(path: str) -> bool:
    """Whether the folder ``path`` is read-only: not writable for this process (``os.access``), or
    with no write permission bit set for anyone (honoured even for root, who ``os.access`` lets write)."""
    try:
        return not os.access(path, os.W_OK) or not (os.stat(path).st_mode & 0o222)
    except OSError:
        return False


def _read_only_error(path: str) -> DatasetError:
    return DatasetError(f"{path!r} is read-only: it opens for reading (train, log, info, verify) but cannot be appended to; "
                        f"copy the folder to append")


def _lock_writer(path: str) -> int:
    """Take the one-writer lock (``flock`` on ``PATH/.lock``, non-blocking); returns its fd.

    Raises ``DatasetError`` when another process holds it or the folder is read-only
    (:func:`read_only`); the fd is closed on any failure.
    """
    if read_only(path):
        raise _read_only_error(path)
    try:
        lock_fd = os.open(os.path.join(path, _LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:  # EROFS, EACCES: a read-only mount or folder
        if e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise _read_only_error(path) from None
        raise
    try:
        fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(lock_fd)
        raise DatasetError(f"{path!r} is open for append by another process; one writer at a time") from None
    except BaseException:
        os.close(lock_fd)
        raise
    return lock_fd


def _refuse_owned(attrs: Mapping[str, Any]) -> None:
    """Refuse caller attributes that belong to the commit record (:data:`_OWNED_ATTRS`)."""
    bad = [k for k in attrs if k in _OWNED_ATTRS]
    if bad:
        raise DatasetError(f"attributes {bad} are owned by the store")


class StoreWriter(StoreReader):
    """Write-side layer of :class:`~fgo_studio.data.store.ReplayStore`: a store open with ``mode="a"``
    that holds the writer lock (``_lock_fd``). Every change ends in :meth:`_commit`. :meth:`create`
    returns the class's ``open(path, mode="a")`` (the facade's)."""

    _lock_fd: int | None

    @classmethod
    def create(cls, path: str | os.PathLike, attrs: Mapping[str, Any]) -> Self:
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
            meta.zeros("episode_ends", shape=(0,), chunks=(1024,), dtype=np.int64, filters=chunk_filters())
            root.attrs.put({**user, "schema_version": SCHEMA_VERSION, "n_episodes": 0, "keys": {}, "partial": {}})
            os.rename(tmp, path)
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise DatasetError(f"cannot create a dataset at {path!r}: {e}") from e
        return cls.open(path, mode="a")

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

    def _check_rewritable(self, key: str, arr, start: int) -> None:
        """Refuse (``DatasetError``, nothing changed) when writing from row ``start`` on would rewrite a
        chunk that cannot be read: zarr merges new rows into the chunk holding ``start`` by reading it,
        and a missing chunk reads as zeros, which the write would then make permanent."""
        c0 = arr.chunks[0]
        lo = start - start % c0
        if lo == start:
            return  # the write starts a fresh chunk: nothing old is rewritten
        rows = f"steps {lo}-{start - 1}"
        store = arr.chunk_store
        others = [range(-(-n // c)) for n, c in zip(arr.shape[1:], arr.chunks[1:])]
        for rest in itertools.product(*others):
            if chunk_key(arr, (lo // c0, *rest)) not in store:
                raise DatasetError(f"cannot append to {self.path!r}: the chunk of 'data/{key}' holding {rows} is missing and an "
                                   f"append would rewrite it as zeros; nothing was changed. Run 'fgo-studio dataset verify {self.path}'")
        try:
            np.asarray(arr[lo:start])
        except Exception as e:  # noqa: BLE001 - a truncated or garbage chunk (blosc, zlib, shape errors)
            raise DatasetError(f"cannot append to {self.path!r}: the chunk of 'data/{key}' holding {rows} cannot be read "
                               f"({type(e).__name__}: {e}); nothing was changed. Run 'fgo-studio dataset verify {self.path}'") from None

    def _create_array(self, key: str, step_shape: tuple[int, ...], dtype: np.dtype, length: int):
        data = self._root["data"]
        if key in data:
            del data[key]
        ch = chunk_steps(key, step_shape, dtype.itemsize)
        return data.zeros(key, shape=(length, *step_shape), chunks=(ch, *step_shape), dtype=dtype, filters=chunk_filters())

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
        _refuse_owned(attrs_extra)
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
        for k in ep:  # before anything changes: never rewrite a chunk that cannot be read
            if k in keys:
                self._check_rewritable(k, data[k], start)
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
        _refuse_owned(attrs_extra)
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
        self._check_rewritable(key, self._root["data"][key], sl.start)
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
        _refuse_owned(attrs)
        self._commit(**attrs)
