"""The ``seethrough`` command.

Each subcommand lives in its own module ``seethrough.cli.<name>`` exposing
``add_parser(subparsers)`` (which registers the subcommand and sets
``func``) so that the commands stay independent and import their heavy
dependencies only when run.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

# Order is the order shown by --help.
SUBCOMMANDS = ("demo", "map", "simulate", "laser", "plan", "experiment", "report")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seethrough",
        description=(
            "See-through obstacle mapping from laser scans and wireless RSSI "
            "measurements (laser occupancy grid + BCS / TV compressive sensing)."
        ),
    )
    from seethrough import __version__

    parser.add_argument("--version", action="version", version=f"seethrough {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        modname = f"seethrough.cli.{name}"
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        code = args.func(args)
    except (ValueError, TypeError, FileExistsError) as exc:
        print(f"seethrough {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # missing or unreadable files, read-only folders, a full disk
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"seethrough {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"seethrough {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
