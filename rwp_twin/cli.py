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
import re
import select
import signal
import sys
from collections.abc import Sequence

from rwp_twin import __version__, checks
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
    "rwp_twin.commands.identify",
    "rwp_twin.commands.estimate",
    "rwp_twin.commands.experiment",
    "rwp_twin.commands.sweep",
    "rwp_twin.commands.region",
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


# A value that starts with a minus and a digit or a point: "-1", "-16570,-3620,-7.586",
# "-1:1:3". argparse takes only plain negative numbers for values and reads the rest as
# unknown options ("expected one argument").
_NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings (of ``parser`` and its sub-commands) that take exactly one value."""
    found: set[str] = set()
    for action in parser._actions:  # argparse has no public way to list them
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _value_options(sub)
        elif action.option_strings and action.nargs is None:
            found.update(action.option_strings)
    return found


def glue_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """``--gains -1,2,3`` as ``--gains=-1,2,3`` for every option taking one value, so that
    negative lists can be written as they are spoken."""
    options = _value_options(parser)
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--":
            out += args[i:]
            break
        if arg in options and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
            out.append(f"{arg}={args[i + 1]}")
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def check_output_paths(args: argparse.Namespace) -> None:
    """Every sub-command's output paths, before it runs (a long run must not end in "cannot
    write"): ``--json``/``--csv``/``--plot`` files go into an existing, writable folder, a
    ``--record`` directory does not exist yet."""
    for dest in ("json", "csv", "plot"):
        value = getattr(args, dest, None)
        if isinstance(value, str | os.PathLike):
            checks.output_file(f"--{dest}", value)
    record = getattr(args, "record", None)
    if isinstance(record, str | os.PathLike):
        checks.new_directory("--record", record)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    raw = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(glue_negative_values(parser, raw))
    try:
        check_output_paths(args)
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
