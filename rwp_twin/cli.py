"""The ``rwp-twin`` command line: one sub-command per module in ``rwp_twin.commands``.

A user error (bad parameter file, bad option value) prints one line on stderr
and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from rwp_twin import __version__
from rwp_twin.errors import UserError

# Each module has register(subparsers) that adds its parser and sets
# defaults(func=run), with run(args) -> exit status.
COMMAND_MODULES = (
    "rwp_twin.commands.params",
    "rwp_twin.commands.bench",
    "rwp_twin.commands.size",
    "rwp_twin.commands.simulate",
    "rwp_twin.commands.run",
    "rwp_twin.commands.emulate",
    "rwp_twin.commands.can_check",
    "rwp_twin.commands.serve",
    "rwp_twin.commands.sweep",
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="rwp-twin",
        description="Digital twin of a reaction-wheel inverted pendulum.",
    )
    parser.add_argument("--version", action="version", version=f"rwp-twin {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"rwp-twin {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rwp-twin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
