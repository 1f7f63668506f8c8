"""``fgo-studio dataset verify``: read every chunk of a dataset and say what is wrong with it.

Opening a store checks only metadata and that the chunks of the committed rows exist
(:func:`~fgo_studio.data.store_reader.missing_chunks`). This reads the data itself:

- every chunk of the committed rows of every key (complete keys: all committed steps; rendered
  keys: the episodes they cover) is **present** (zarr reads an absent chunk as zeros) and
  **decodes** (a truncated or garbage chunk file fails in the codec);
- floating-point keys (actions, states, observations) hold **no NaN or inf** (the writer refuses
  them, so any found came from outside);
- the arrays and ``meta/episode_ends`` **agree**: no array longer than the last committed
  episode end unless an append marked as in progress explains it (a shortened ``episode_ends``
  entry shows up here), no episode ends beyond the commit.

Each problem is one line (:attr:`VerifyReport.problems`); the command exits 2 when there is one.
It reads every chunk once, so it takes about as long as reading the dataset.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from fgo_studio.errors import DatasetError


@dataclass
class VerifyReport:
    """What :func:`verify_dataset` found.

    Attributes:
        path: the dataset folder.
        problems: one line each; empty when the dataset is sound.
        n_episodes, n_steps: committed episodes and steps (0 when the store did not open).
        chunks: chunk files read.
        keys: keys checked.
    """

    path: str
    problems: list[str] = field(default_factory=list)
    n_episodes: int = 0
    n_steps: int = 0
    chunks: int = 0
    keys: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _episodes_of(ends: np.ndarray, lo: int, hi: int) -> str:
    """``"episode 3"`` or ``"episodes 3-5"`` for the steps ``[lo, hi]``."""
    a, b = int(np.searchsorted(ends, lo, side="right")), int(np.searchsorted(ends, hi, side="right"))
    return f"episode {a}" if a == b else f"episodes {a}-{b}"


def _check_array(report: VerifyReport, name: str, arr, rows: int, ends: np.ndarray) -> None:
    """Present, decodable and finite: every chunk of ``arr``'s first ``rows`` rows."""
    from fgo_studio.data.store_reader import chunk_grid, chunk_key

    store = arr.chunk_store
    c0 = arr.chunks[0]
    bad_rows = np.zeros(0, np.int64)
    for coords in chunk_grid(arr, rows):
        lo, hi = coords[0] * c0, min(rows, (coords[0] + 1) * c0)
        where = f"'data/{name}' chunk {'.'.join(map(str, coords))} (steps {lo}-{hi - 1}, {_episodes_of(ends, lo, hi - 1)})"
        if chunk_key(arr, coords) not in store:
            report.problems.append(f"{where} is missing (zarr would read it as zeros)")
            continue
        sel = tuple([slice(lo, hi)] + [slice(c * n, (c + 1) * n) for c, n in zip(coords[1:], arr.chunks[1:])])
        try:
            x = np.asarray(arr[sel])
        except Exception as e:  # noqa: BLE001 - a truncated or garbage chunk: the codec's own error
            report.problems.append(f"{where} cannot be decoded: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            continue
        report.chunks += 1
        if x.dtype.kind in "fc":
            finite = np.isfinite(x).reshape(len(x), -1).all(axis=1)
            if not finite.all():
                bad_rows = np.concatenate([bad_rows, lo + np.flatnonzero(~finite)])
    if len(bad_rows):
        bad_rows = np.unique(bad_rows)
        report.problems.append(f"'data/{name}' holds NaN or inf in {len(bad_rows)} steps ({bad_rows[0]}-{bad_rows[-1]}, "
                               f"{_episodes_of(ends, int(bad_rows[0]), int(bad_rows[-1]))})")


def verify_dataset(path: str | os.PathLike) -> VerifyReport:
    """Check the dataset at ``path`` (any layout the store reads); never raises for bad data."""
    from fgo_studio.data.store import ReplayStore

    class _Unchecked(ReplayStore):
        _check_chunks = False  # list every missing chunk below instead of refusing at the first

    path = os.fspath(path)
    report = VerifyReport(path)
    try:
        store = _Unchecked.open(path, mode="r")
    except DatasetError as e:
        report.problems.append(str(e).splitlines()[0])
        return report
    with store:
        report.n_episodes, report.n_steps = store.n_episodes, store.n_steps
        ends = store.episode_ends
        data = store._root["data"]
        names: dict[str, int] = {}  # array under data/ -> committed rows it must hold
        for key in store.keys():
            names[store._view(key).name] = store.n_steps
        for key, covered in store.partial_keys().items():
            if covered and key in data:
                names.setdefault(key, int(ends[covered - 1]))
        report.keys = sorted(names)
        for name, rows in sorted(names.items()):
            _check_array(report, name, data[name], rows, ends)
        _check_tail(report, store)
    return report


def _check_tail(report: VerifyReport, store) -> None:
    """Arrays longer than the commit, or episode ends beyond it, that no append in progress explains."""
    ends_len = int(store._root["meta"]["episode_ends"].shape[0])
    data = store._root["data"]
    pending = store._attrs.get("appending") if store.format == "fgo_studio" else None
    names = sorted({store._view(k).name for k in store.keys()} | {k for k in store.partial_keys() if k in data})
    longer = {n: int(data[n].shape[0]) for n in names if int(data[n].shape[0]) > store.n_steps}
    if pending is not None and (longer or ends_len > store.n_episodes):
        report.problems.append(f"an append was interrupted (rows beyond the {store.n_steps} committed steps: "
                               f"{', '.join(f'{n} {r}' for n, r in longer.items()) or 'none'}); opening the dataset for "
                               f"appending (generate, record) drops them")
        return
    for n, r in longer.items():
        report.problems.append(f"'data/{n}' has {r} rows but the committed episodes end at step {store.n_steps}: "
                               f"meta/episode_ends and the arrays disagree (a shortened episode_ends entry, or rows "
                               f"another writer added: see 'fgo-studio dataset adopt')")
    if ends_len > store.n_episodes:
        report.problems.append(f"'meta/episode_ends' has {ends_len} entries but {store.n_episodes} episodes are committed "
                               f"(episodes another writer added: see 'fgo-studio dataset adopt')")


__all__ = ["VerifyReport", "verify_dataset"]
