#!/usr/bin/env python3
"""Check that imports between FGO Studio's packages point one way (docs/design.md: core below, UI on top).

The layers, and what each package may import of the others:

- ``fgo_studio`` (core): none of ``recorders``, ``trainers``, ``viewers``;
- ``recorders``: ``fgo_studio`` only;
- ``trainers``: ``fgo_studio`` only;
- ``viewers``: all of them.

``recorders`` and ``trainers`` sit side by side: neither imports the other today (checked when this
script was written), so neither may. The core reaches the upper packages' commands only through
entry points (``pyproject.toml``), never by an import.

Every import in every ``.py`` file under those four folders counts: module level, inside a
function or class, under ``if TYPE_CHECKING:`` or ``try:``, relative imports (resolved against the
file's package), and ``importlib.import_module("...")`` / ``__import__("...")`` calls whose first
argument is a string literal. Imports of anything else (the standard library, third-party
packages) are ignored.

Usage: ``python scripts/check_layers.py [ROOT]`` (ROOT defaults to the repository holding this
script). Prints ``file:line: <package> may not import <module> (<statement>)`` for each upward
import and exits 1 when there is any (also for a file that does not parse), else prints a one-line
summary and exits 0. Standard library only.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ALLOWED: dict[str, frozenset[str]] = {
    "fgo_studio": frozenset({"fgo_studio"}),
    "recorders": frozenset({"fgo_studio", "recorders"}),
    "trainers": frozenset({"fgo_studio", "trainers"}),
    "viewers": frozenset({"fgo_studio", "recorders", "trainers", "viewers"}),
}
"""For each checked package, the packages (of those in this table) it may import."""
PACKAGES = tuple(ALLOWED)


@dataclass(frozen=True)
class Violation:
    path: Path
    line: int
    package: str
    module: str
    statement: str

    def format(self, root: Path) -> str:
        try:
            shown = self.path.relative_to(root)
        except ValueError:
            shown = self.path
        return f"{shown}:{self.line}: {self.package} may not import {self.module} ({self.statement})"


def _module_parts(path: Path, root: Path) -> list[str]:
    """``fgo_studio/data/store.py`` -> ``["fgo_studio", "data", "store"]`` (``__init__`` dropped)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return parts


def _resolve_relative(node: ast.ImportFrom, path: Path, root: Path) -> str | None:
    """The absolute module a ``from .x import y`` names, or None when it climbs above the root."""
    package = _module_parts(path, root)
    if path.name != "__init__.py":
        package = package[:-1]
    keep = len(package) - (node.level - 1)
    if keep <= 0:
        return None
    base = package[:keep]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(tree: ast.AST, path: Path, root: Path) -> list[tuple[int, str, str]]:
    """Every ``(line, module, statement)`` that ``tree`` imports, at any depth."""
    out: list[tuple[int, str, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                out.append((node.lineno, alias.name, f"import {alias.name}"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                module = _resolve_relative(node, path, root)
                if module is None:
                    continue
            else:
                module = node.module or ""
            names = ", ".join(a.name for a in node.names)
            out.append((node.lineno, module, f"from {'.' * node.level}{node.module or ''} import {names}"))
            if node.module is None:  # ``from . import x``: x may be a subpackage
                for a in node.names:
                    out.append((node.lineno, f"{module}.{a.name}", f"from {'.' * node.level} import {a.name}"))
        elif isinstance(node, ast.Call) and node.args:
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            arg = node.args[0]
            if name in ("import_module", "__import__") and isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append((node.lineno, arg.value, f"{name}({arg.value!r})"))
    return out


def check(root: str | Path) -> list[Violation]:
    """All upward imports in the packages under ``root`` (missing package folders are skipped)."""
    root = Path(root).resolve()
    found: list[Violation] = []
    for package in PACKAGES:
        folder = root / package
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            try:
                tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            except (SyntaxError, UnicodeDecodeError) as e:
                found.append(Violation(path, getattr(e, "lineno", 0) or 0, package, "?", f"does not parse: {e}"))
                continue
            for line, module, statement in _imports(tree, path, root):
                top = module.split(".", 1)[0]
                if top in ALLOWED and top not in ALLOWED[package]:
                    found.append(Violation(path, line, package, module, statement))
    return found


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) > 1 or (args and args[0] in ("-h", "--help")):
        print(__doc__)
        return 0 if args and args[0] in ("-h", "--help") else 2
    root = Path(args[0]) if args else Path(__file__).resolve().parent.parent
    root = root.resolve()
    violations = check(root)
    for v in violations:
        print(v.format(root))
    if violations:
        print(f"check_layers: {len(violations)} upward import(s); allowed: "
              + "; ".join(f"{p} -> {', '.join(sorted(ALLOWED[p] - {p})) or 'nothing'}" for p in PACKAGES), file=sys.stderr)
        return 1
    n = sum(1 for p in PACKAGES if (root / p).is_dir())
    print(f"check_layers: OK ({n} packages under {root})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
