"""The read side of :class:`~fgo_studio.data.store.ReplayStore`: loading, validation and reads.

A reader sees only the committed prefix of the store: ``meta/episode_ends[:n_episodes]`` and
``data/<key>[:n_steps]`` as the root ``.zattrs`` commit record says, so it may run beside a live
writer (:mod:`fgo_studio.data.store_writer`) and never see half an episode. It also opens two
other layouts read-only: schema-1 datasets (``data/state`` shown as ``sim_state``) and zarrs in
DP3's own layout (no commit record; ``state`` → ``agent_pos``, ``point_cloud`` split into xyz and
:data:`DP3_COLOR_KEY`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from fgo_studio.errors import DatasetError
from fgo_studio.data.schema import (
    DP3_TASK,
    LEGACY_SIM_STATE_KEY,
    READABLE_SCHEMAS,
    SCHEMA_VERSION,
    SIM_STATE_KEY,
    expected_dtype,
)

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


def _looks_like_dp3(root) -> bool:
    try:
        return "data" in root and "meta" in root and "episode_ends" in root["meta"]
    except Exception:
        return False


def _zarr():
    import zarr

    return zarr


def chunk_grid(arr, rows: int):
    """Chunk coordinates of zarr array ``arr`` that hold its first ``rows`` rows (axis 0), in order."""
    import itertools
    import math

    per_dim = [range(math.ceil(rows / arr.chunks[0]))] + [range(math.ceil(n / c)) for n, c in zip(arr.shape[1:], arr.chunks[1:])]
    return itertools.product(*per_dim)


def chunk_key(arr, coords: tuple[int, ...]) -> str:
    """The store key of chunk ``coords`` of ``arr`` (``data/action/3.0``)."""
    sep = getattr(arr, "_dimension_separator", None) or "."
    return f"{arr.path}/{sep.join(map(str, coords))}" if arr.path else sep.join(map(str, coords))


def missing_chunks(arr, rows: int) -> list[tuple[int, ...]]:
    """Chunks of ``arr``'s first ``rows`` rows whose chunk is absent from the store.

    zarr reads an absent chunk as the fill value (zeros) without a word, so committed rows must
    never rest on one. One directory listing per array for a ``DirectoryStore`` with ``.`` keys.
    """
    store = arr.chunk_store
    names = None
    if (getattr(arr, "_dimension_separator", None) or ".") == "." and hasattr(store, "listdir"):
        try:
            names = set(store.listdir(arr.path))
        except Exception:  # noqa: BLE001 - fall back to one lookup per chunk
            names = None
    out = []
    for coords in chunk_grid(arr, rows):
        key = chunk_key(arr, coords)
        present = key.rsplit("/", 1)[-1] in names if names is not None else key in store
        if not present:
            out.append(tuple(coords))
    return out


def _refuse_missing_chunks(path: str, name: str, arr, rows: int) -> None:
    missing = missing_chunks(arr, rows)
    if missing:
        c0 = arr.chunks[0]
        first = missing[0]
        raise DatasetError(
            f"{path!r}: 'data/{name}' lacks {len(missing)} chunk file(s) of its {rows} committed steps (first: chunk "
            f"{'.'.join(map(str, first))}, steps {first[0] * c0}-{min(rows, (first[0] + 1) * c0) - 1}); zarr would read them "
            f"as zeros, so the dataset is refused. Run 'fgo-studio dataset verify {path}'"
        )


class StoreReader:
    """Read-side layer of :class:`~fgo_studio.data.store.ReplayStore`: the committed prefix.

    Loading (:meth:`refresh`) fills the state every part of the store shares:
    ``_root`` (the zarr group), ``_attrs`` (root ``.zattrs``), ``_n`` (committed episodes),
    ``_ends`` (int64 ``(n_episodes,)`` committed episode ends), ``_keys`` / ``_partial`` (the key
    table: ``{key: {"dtype", "shape"}}`` and ``{key: episodes covered}``), ``_views`` (logical key
    → array under ``data/``), ``_stale_partial`` (partial keys whose array must be recreated) and
    ``format`` (``"fgo_studio"`` or ``"dp3"``).
    """

    path: str
    mode: str
    format: str
    _root: Any
    _attrs: dict[str, Any]
    _n: int
    _ends: np.ndarray
    _keys: dict[str, dict]
    _partial: dict[str, int]
    _views: dict[str, _View]
    _stale_partial: list[str]
    _check_chunks: bool = True
    """Refuse to open when a chunk of the committed rows is absent (:func:`missing_chunks`);
    ``dataset verify`` opens without it, to list every problem."""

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
            if self._check_chunks:
                _refuse_missing_chunks(path, name, arr, n_steps)
        if self._check_chunks:
            for key, covered in partial.items():  # a rendered key's covered episodes are data too
                if covered and key in data and key not in self._stale_partial:
                    _refuse_missing_chunks(path, key, data[key], int(ends[covered - 1]))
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
        if self._check_chunks:
            for name in names:
                _refuse_missing_chunks(path, name, data[name], n_steps)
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
