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

The store is three layers, composed into :class:`ReplayStore` here (the one class to use):
:mod:`~fgo_studio.data.store_reader` (load, validate, read the committed prefix; the DP3 and
schema-1 views), :mod:`~fgo_studio.data.store_writer` (create, append, drop, rendered keys, the
commit and the writer lock) and :mod:`~fgo_studio.data.store_recovery` (torn-tail repair,
refusing or adopting a foreign tail, stale partial keys). ``open`` lives here: it ties them
together, and first finishes a migration killed after its commit
(:mod:`~fgo_studio.data.migrate_pending`).
"""

from __future__ import annotations

import os

from fgo_studio.errors import DatasetError
from fgo_studio.data.migrate_pending import finish_pending
from fgo_studio.data.store_reader import DP3_COLOR_KEY, RECORD_ATTRS
from fgo_studio.data.store_recovery import StoreRecovery
from fgo_studio.data.store_writer import _lock_writer, _refuse_foreign_layout

__all__ = ["DP3_COLOR_KEY", "RECORD_ATTRS", "ReplayStore"]


class ReplayStore(StoreRecovery):
    """Episodes of per-step arrays; open with :meth:`create` or :meth:`open`.

    The facade over the store's layers (each a base of the next):
    :class:`~fgo_studio.data.store_reader.StoreReader` → :class:`~fgo_studio.data.store_writer.StoreWriter`
    → :class:`~fgo_studio.data.store_recovery.StoreRecovery` → ``ReplayStore``.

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
            lock_fd = _lock_writer(path)
        try:
            if mode == "a":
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

    def __repr__(self) -> str:
        return f"ReplayStore({self.path!r}, mode={self.mode!r}, n_episodes={self._n}, n_steps={self.n_steps}, keys={self.keys()})"
