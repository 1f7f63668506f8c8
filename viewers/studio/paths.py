"""Paths a browser client types stay inside the studio's workspace.

Every path field of a panel (datasets, checkpoints, output folders, *Save .rrd*) goes through
:func:`client_path` (or one of its shorthands) before anything is opened, created or written:

- a relative path resolves against the **workspace**, not the folder the studio started in; for a
  dataset also against ``workspace/data`` (so the bare name ``lift.zarr`` and ``data/lift.zarr``
  both work), for a checkpoint also against ``workspace/runs``;
- the result is resolved after symlinks and ``..`` (:func:`os.path.realpath`) and must lie inside
  the (resolved) workspace; otherwise :class:`OutsideWorkspace` says so in one message that is the
  same whether the path exists or not (the studio reveals nothing outside its folder);
- a checkpoint must be a ``.pt`` file that looks like one (a ``torch.save`` zip with its
  ``data.pkl``: :func:`looks_like_checkpoint`), so the server never unpickles an arbitrary file.

The command line keeps accepting any path: these checks are for what a client sends.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from fgo_studio.errors import CheckpointError, ConfigError, DatasetError

CHECKPOINT_SUFFIXES = (".pt",)
"""File suffixes the studio loads as checkpoints."""


class OutsideWorkspace(ConfigError):
    """A client-typed path that resolves outside the workspace."""


def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def client_path(workspace: str | os.PathLike, typed: str | os.PathLike, what: str = "path",
                under: tuple[str, ...] = (), allowed: tuple[str | os.PathLike | None, ...] = ()) -> Path:
    """The workspace path a client means by ``typed`` (resolved; it need not exist).

    Args:
        workspace: the studio's folder.
        typed: what the client typed: absolute, ``~``-relative or relative to the workspace.
        what: what the path is for, in messages ("dataset", "checkpoint", ".rrd file", ...).
        under: sub-folders of the workspace a relative path is also tried against, in order,
            after the workspace itself, for a relative path without ``..`` (the first existing
            candidate wins; when none exists, the last one, so a bare name lands in its usual folder).
        allowed: paths outside the workspace the studio was started with (its ``--dataset``):
            they and what lies inside them are accepted too.

    Raises:
        ConfigError: an empty path.
        OutsideWorkspace: the path (after symlinks and ``..``) is outside the workspace.
    """
    typed = os.fspath(typed).strip()
    root = os.path.realpath(os.fspath(workspace))
    if not typed:
        raise ConfigError(f"no {what} given; type a path inside the workspace {root}")
    p = Path(typed).expanduser()
    if p.is_absolute():
        lexical = [str(p)]
    else:
        # data/, runs/ only for a plain relative name: '../x' means the workspace's parent, never data/'s
        plain = ".." not in p.parts and not (p.parts and p.parts[0] in under)
        bases = [root] + ([os.path.join(root, u) for u in under] if plain else [])
        lexical = [os.path.join(b, p) for b in bases]
    # what the client means: the first candidate that exists (a link counts), else the last one
    chosen = next((c for c in lexical if os.path.lexists(c)), lexical[-1])
    real = os.path.realpath(chosen)  # after symlinks and '..'
    roots = [root] + [os.path.realpath(os.path.expanduser(os.fspath(a))) for a in allowed if a]
    if not any(_inside(real, r) for r in roots):  # one message whether it exists or not
        raise OutsideWorkspace(f"{what} {typed!r} is outside the workspace {root}; the studio reads and writes only "
                               f"inside it (relative paths start there)")
    return Path(real)


def client_dataset(workspace: str | os.PathLike, typed: str | os.PathLike,
                   allowed: tuple[str | os.PathLike | None, ...] = ()) -> Path:
    """An existing dataset folder inside the workspace (relative: to it or to its ``data/``)."""
    p = client_path(workspace, typed, "dataset", under=("data",), allowed=allowed)
    if not p.is_dir():
        raise DatasetError(f"no dataset at {os.fspath(typed)!r}: no such folder in the workspace (relative paths start "
                           f"at {os.path.realpath(os.fspath(workspace))} or its data/)")
    return p


def client_new_dataset(workspace: str | os.PathLike, typed: str | os.PathLike) -> Path:
    """A dataset folder to create or append to, inside the workspace (a bare name goes to ``data/``)."""
    return client_path(workspace, typed, "dataset", under=("data",))


def looks_like_checkpoint(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a ``.pt`` file in ``torch.save``'s zip format (one folder with ``data.pkl``)."""
    p = Path(path)
    if p.suffix not in CHECKPOINT_SUFFIXES or not p.is_file():
        return False
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False
    tops = {n.split("/", 1)[0] for n in names}
    return len(tops) == 1 and f"{next(iter(tops))}/data.pkl" in names


def client_checkpoint(workspace: str | os.PathLike, typed: str | os.PathLike) -> Path:
    """An existing checkpoint file inside the workspace (relative: to it or to its ``runs/``)."""
    p = client_path(workspace, typed, "checkpoint", under=("runs",))
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {os.fspath(typed)!r} is no file in the workspace")
    if not looks_like_checkpoint(p):
        raise CheckpointError(f"{os.fspath(typed)!r} is not a checkpoint (expected a {'/'.join(CHECKPOINT_SUFFIXES)} file "
                              "written by 'fgo-studio train')")
    return p


def client_output(workspace: str | os.PathLike, typed: str | os.PathLike, suffix: str, what: str = "output file") -> Path:
    """A file to write inside the workspace, with ``suffix``; its folder is created (inside)."""
    p = client_path(workspace, typed, what)
    if p.suffix != suffix:
        raise ConfigError(f"{what} must end in {suffix}, got {os.fspath(typed)!r}")
    if p.is_dir():
        raise ConfigError(f"{what} {os.fspath(typed)!r} is a folder; give a file name ending in {suffix}")
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


__all__ = ["CHECKPOINT_SUFFIXES", "OutsideWorkspace", "client_checkpoint", "client_dataset", "client_new_dataset",
           "client_output", "client_path", "looks_like_checkpoint"]
