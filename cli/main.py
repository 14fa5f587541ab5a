"""The ``weedscout`` command line: a thin layer over importable functions.

Each sub-command's module in ``cli/`` registers itself here through an ``add_parser(subparsers)``
function that sets ``func`` (called with the parsed namespace, returns an exit code).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cli import autopilot, bench, fly, report, serve, simulate

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="weedscout",
        description="Informative path planning for UAV weed mapping, and its PX4 companion app.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (simulate, fly, serve, bench, report, autopilot):
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
