"""The ``fgo-studio`` front door.

Subcommands are entry points in the group ``fgo_studio.commands`` (see ``pyproject.toml``). The
name is the command path joined by dots (``bench.sampling``, ``dataset.info``); the value is a
``main(argv: list[str], prog: str) -> int`` that parses the rest of the command line with tyro and imports
its heavy modules inside the function. This keeps the core free of imports from ``trainers/``,
``recorders/`` and ``viewers/``, which register their own commands.

Every ``FGOStudioError`` raised by a command is printed as one clear line (exit code 2) instead
of a traceback.
"""

from __future__ import annotations

import sys
from importlib.metadata import EntryPoint, entry_points

from fgo_studio.errors import FGOStudioError

GROUP = "fgo_studio.commands"


def _commands() -> dict[tuple[str, ...], EntryPoint]:
    return {tuple(ep.name.split(".")): ep for ep in entry_points(group=GROUP)}


def _usage(commands: dict[tuple[str, ...], EntryPoint], prefix: tuple[str, ...] = ()) -> str:
    names = sorted(" ".join(path) for path in commands if path[: len(prefix)] == prefix)
    lines = [f"usage: fgo-studio {' '.join(prefix) + ' ' if prefix else ''}COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  fgo-studio {n}" for n in names]
    lines += ["", "Run 'fgo-studio COMMAND --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``) to the longest matching subcommand."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not commands:
        print("fgo-studio: no commands are registered; is the package installed (pip install -e .)?", file=sys.stderr)
        return 2
    match: tuple[str, ...] | None = None
    for n in range(len(argv), 0, -1):
        if tuple(argv[:n]) in commands:
            match = tuple(argv[:n])
            break
    if match is None:
        head = tuple(a for a in argv if not a.startswith("-"))[:1]
        is_group = bool(head) and any(p[:1] == head for p in commands)
        if not argv or argv[0] in ("-h", "--help") or is_group:
            print(_usage(commands, head if is_group else ()))
            return 0 if (not argv or argv[0] in ("-h", "--help") or len(argv) == 1) else 2
        print(f"fgo-studio: unknown command {argv[0]!r}\n\n{_usage(commands)}", file=sys.stderr)
        return 2
    fn = commands[match].load()
    rest = argv[len(match):]
    prog = "fgo-studio " + " ".join(match)
    try:
        rc = fn(rest, prog=prog)
    except FGOStudioError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
