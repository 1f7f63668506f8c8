"""``PathPicker``: choose a dataset or checkpoint from the workspace, or type a path.

A dropdown lists what :func:`find_datasets` / :func:`find_checkpoints` find under the workspace
(refreshed with the ↻ button or :meth:`PathPicker.refresh`), and a text field takes any typed
path. The typed path wins when it is not empty. Datasets are listed by their path under the
workspace folder; checkpoints by their short label (``qs-20261218-134501-fgo/best``,
:func:`viewers.widgets.checkpoint_label.checkpoint_label`; the path under the folder where two
labels would be the same), and the dropdown's hover text is the chosen file's full path.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Literal

import viser

from viewers.widgets.checkpoint_label import checkpoint_label

NONE = "(none)"
"""Dropdown entry for 'nothing chosen'."""


def find_datasets(root: str | os.PathLike, max_depth: int = 3) -> list[Path]:
    """Zarr dataset folders (holding ``.zgroup`` and ``meta/episode_ends``) under ``root``, sorted."""
    root = Path(root)
    found: list[Path] = []
    if not root.is_dir():
        return found
    for dirpath, dirnames, _ in os.walk(root):
        d = Path(dirpath)
        if (d / ".zgroup").exists() and (d / "meta" / "episode_ends").exists():
            found.append(d)
            dirnames.clear()  # do not descend into a dataset's arrays
            continue
        if len(d.relative_to(root).parts) >= max_depth:
            dirnames.clear()
        dirnames[:] = sorted(n for n in dirnames if not n.startswith("."))
    return sorted(found)


def find_checkpoints(root: str | os.PathLike, max_depth: int = 4) -> list[Path]:
    """``checkpoints/latest.pt`` and ``checkpoints/best.pt`` of every run folder under ``root``, sorted."""
    root = Path(root)
    found: list[Path] = []
    if not root.is_dir():
        return found
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        if d.name == "checkpoints":
            found += [d / n for n in ("latest.pt", "best.pt") if n in filenames]
            dirnames.clear()
            continue
        if len(d.relative_to(root).parts) >= max_depth:
            dirnames.clear()
        dirnames[:] = sorted(n for n in dirnames if not n.startswith("."))
    return sorted(found)


class PathPicker:
    """A dropdown over the workspace's datasets or checkpoints plus a typed-path field.

    Args:
        gui: the server's GUI API.
        label: shown before the dropdown ("Dataset", "DP3 checkpoint", ...).
        root: folder searched for candidates (the workspace's ``data/`` or ``runs/``).
        kind: ``"dataset"`` or ``"checkpoint"``.
        on_change: called with the chosen path (or ``None``) when the user changes either field.
    """

    def __init__(self, gui: "viser.GuiApi", label: str, root: str | os.PathLike,
                 kind: Literal["dataset", "checkpoint"] = "dataset",
                 on_change: Callable[[str | None], None] | None = None, hint: str | None = None) -> None:
        if kind not in ("dataset", "checkpoint"):
            raise ValueError(f"kind must be 'dataset' or 'checkpoint', got {kind!r}")
        self.root = Path(root)
        self.kind = kind
        self._paths: dict[str, Path] = {}  # dropdown label -> file
        self._hint = hint or f"{kind.capitalize()}s found under {self.root}."
        self._find = find_datasets if kind == "dataset" else find_checkpoints
        self.dropdown = gui.add_dropdown(label, options=[NONE], initial_value=NONE, hint=self._hint)
        self.typed = gui.add_text(f"{label} path", initial_value="", hint="Or type a path; it wins when not empty.")
        self.refresh_button = gui.add_button(f"Refresh {kind} list", hint=f"Look for {kind}s under {self.root} again.")
        self.refresh()

        def changed(event) -> None:
            self._show_full_path()
            if event.client is not None and on_change is not None:
                on_change(self.value)

        self.dropdown.on_update(changed)
        self.typed.on_update(changed)
        self.refresh_button.on_click(lambda _: self.refresh())

    def candidates(self) -> list[Path]:
        """What the dropdown lists now."""
        return self._find(self.root)

    def refresh(self) -> list[str]:
        """Search the workspace again and update the dropdown, keeping the current choice."""
        found = self.candidates()
        labels = [self._label(p) for p in found]
        if self.kind == "checkpoint":  # short labels; the path under root where two would be the same
            short = [checkpoint_label(p) for p in found]
            labels = [s if short.count(s) == 1 else rel for s, rel in zip(short, labels)]
        self._paths = dict(zip(labels, found))
        options = [NONE] + labels
        current = self.dropdown.value
        self.dropdown.options = options
        self.dropdown.value = current if current in options else NONE
        self._show_full_path()
        return options

    def _label(self, p: Path) -> str:
        try:
            return str(p.relative_to(self.root))
        except ValueError:  # pragma: no cover - candidates are under root
            return str(p)

    def _show_full_path(self) -> None:
        """The dropdown's hover text: the chosen file's full path (the folder searched when none)."""
        chosen = self._paths.get(self.dropdown.value)
        hint = f"{chosen}" if chosen is not None else self._hint
        if self.dropdown.hint != hint:
            self.dropdown.hint = hint

    @property
    def value(self) -> str | None:
        """The chosen path: the typed one if any, else the dropdown's (``None`` for nothing)."""
        typed = self.typed.value.strip()
        if typed:
            return typed
        if self.dropdown.value == NONE:
            return None
        chosen = self._paths.get(self.dropdown.value)
        return str(chosen if chosen is not None else self.root / self.dropdown.value)

    def select(self, path: str | os.PathLike | None) -> None:
        """Choose ``path`` in the dropdown when it is listed, else type it."""
        if path is None:
            self.dropdown.value, self.typed.value = NONE, ""
            return
        p = Path(path)
        self.refresh()
        want = p if p.is_absolute() or str(p).startswith(str(self.root)) else self.root / p
        label = next((lb for lb, q in self._paths.items() if q == want), None)
        if label is not None:
            self.dropdown.value, self.typed.value = label, ""
            self._show_full_path()
        else:
            self.typed.value = str(path)
