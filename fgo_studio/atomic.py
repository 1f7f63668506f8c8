"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every writer here follows the same steps:

1. create a temporary file ``.<name>.<random><suffix>`` in the target's own folder (the same file
   system, so the final rename is atomic), with ordinary permissions (``0o666`` less the umask,
   as ``open(path, "w")`` would give);
2. write the data, flush it and ``os.fsync`` the file, so its bytes are on disk before the name
   points at them;
3. ``os.replace`` the temporary file onto the target (atomic on POSIX, also over an existing
   file);
4. ``os.fsync`` the folder, so the rename itself survives a power loss (best effort: skipped
   where a folder cannot be opened or synced).

On any exception (``KeyboardInterrupt`` included) the temporary file is removed and the target is
left as it was. A process killed by SIGKILL may leave its temporary file behind (names start with
``.`` and end in ``suffix``, ``.tmp`` by default), never a torn target. The target's folder is
created when missing.

- :func:`atomic_write_bytes`, :func:`atomic_write_text`, :func:`atomic_write_json`: write a
  value held in memory.
- :func:`atomic_path`: a context manager yielding a temporary path for writers that want a file
  name (``torch.save``, ``np.savez``, ``fig.savefig``, ``rr.RecordingStream.save``).

Not covered: folders (a zarr store is built in a temporary sibling folder and renamed into place
with one ``os.rename``; see ``fgo_studio.data.store`` and ``fgo_studio.data.export_dp3``).
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_text", "fsync_dir"]


def fsync_dir(folder: str | os.PathLike[str]) -> None:
    """``os.fsync`` a folder so a rename inside it is durable; best effort (errors are ignored)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _create_temp(path: Path, suffix: str) -> tuple[int, Path]:
    """Create and open (``O_EXCL``) a fresh temporary file beside ``path``; returns ``(fd, tmp)``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}{suffix}")
        try:
            return os.open(tmp, flags, 0o666), tmp  # the umask applies, as for open(path, "w")
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


def _remove_quietly(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(tmp)


def _commit(tmp: Path, path: Path) -> None:
    os.replace(tmp, path)
    if os.path.lexists(tmp):  # rename(2) does nothing when both names are hard links of one file
        os.remove(tmp)
    fsync_dir(path.parent)


def _write_with(path: str | os.PathLike[str], write: Callable[[BinaryIO], Any], suffix: str) -> Path:
    path = Path(path)
    fd, tmp = _create_temp(path, suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        _commit(tmp, path)
    except BaseException:
        _remove_quietly(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, suffix: str = ".tmp") -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, ``os.replace``); returns the path.

    Args:
        path: target file; its folder is created when missing.
        data: the bytes (anything ``file.write`` takes: ``bytes``, ``bytearray``, ``memoryview``).
        suffix: ending of the temporary file's name.
    """
    return _write_with(path, lambda f: f.write(data), suffix)


def atomic_write_text(path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8", suffix: str = ".tmp") -> Path:
    """Write ``text`` to ``path`` atomically, encoded with ``encoding`` (no newline translation)."""
    return atomic_write_bytes(path, text.encode(encoding), suffix=suffix)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, *, suffix: str = ".tmp", **json_kwargs: Any) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically; ``json_kwargs`` go to ``json.dumps`` (indent, default, ...).

    The object is serialised before the temporary file is created, so an object that cannot be
    encoded raises without touching the folder.
    """
    return atomic_write_text(path, json.dumps(obj, **json_kwargs), suffix=suffix)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends normally it becomes ``path``.

    The temporary file exists (empty) when the block starts; the block writes it by name, e.g.
    ``with atomic_path(p) as tmp: fig.savefig(tmp, format="png")``. Afterwards the file is
    fsynced and ``os.replace``-d onto ``path``. If the block raises, the temporary file is removed,
    ``path`` is untouched, and the exception propagates. If the block leaves no file at the
    temporary path, ``FileNotFoundError`` is raised.

    Writers that choose the file name themselves must be told the exact name: pass a file object
    or a matching ``suffix`` (``np.save`` appends ``.npy`` unless the name ends in it; ``savefig``
    picks the format from the suffix unless ``format=`` is given).
    """
    path = Path(path)
    fd, tmp = _create_temp(path, suffix)
    os.close(fd)
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        _commit(tmp, path)
    except BaseException:
        _remove_quietly(tmp)
        raise
