"""The ``rwp-twin`` command line: one sub-command per module in ``rwp_twin.commands``.

A user error (bad parameter file, bad option value) prints one line on stderr
and exits with status 2, never a traceback. A reader that closes the pipe early
(``rwp-twin params | head -3``) ends the command quietly with status 141, as a
tool killed by SIGPIPE would.
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import signal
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
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe must show up here, not in the interpreter's exit
        return status
    except BrokenPipeError:
        if not _stdout_is_broken():
            raise
        _silence_stdout()
        return 128 + signal.SIGPIPE
    except UserError as exc:
        print(f"rwp-twin {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rwp-twin {args.command}: interrupted", file=sys.stderr)
        return 130


def _stdout_is_broken() -> bool:
    """Whether standard output's reader has gone (a socket's broken pipe is another bug)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        events = poller.poll(0)
    except (OSError, ValueError):
        return False
    return any(mask & (select.POLLERR | select.POLLHUP) for _, mask in events)


def _silence_stdout() -> None:
    """Point standard output at /dev/null: what is still buffered is dropped there
    instead of raising again when the interpreter flushes it on exit.
    SIGPIPE itself stays ignored (Python's default): the loop and the dashboard write to
    sockets, where a vanished client must be an error, not the death of the process."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
