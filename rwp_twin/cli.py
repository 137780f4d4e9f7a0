"""The ``rwp-twin`` command line: one sub-command per module in ``rwp_twin.commands``.

A user error (bad parameter file, bad option value) prints one line on stderr
and exits with status 2, never a traceback. A reader that closes the pipe early
(``rwp-twin params | head -3``) ends the command quietly with status 141, as a
tool killed by SIGPIPE would.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import sys
from collections.abc import Sequence

from rwp_twin import __version__
from rwp_twin.commands.registry import Command, add_commands
from rwp_twin.errors import UserError

# The sub-commands in the order of `--help`: each module has register(subparsers) that
# adds its parser under this name with this help and sets defaults(func=run), with
# run(args) -> exit status. Only the chosen one is imported (see commands/registry.py);
# tests/test_cli_startup.py checks this table against the modules.
COMMANDS: dict[str, Command] = {
    "params": Command("rwp_twin.commands.params", "print resolved and derived parameters"),
    "bench": Command(
        "rwp_twin.commands.bench", "run a benchmark and print its figures", nested=True
    ),
    "size": Command(
        "rwp_twin.commands.size", "largest recoverable tilt versus flywheel diameter"
    ),
    "simulate": Command(
        "rwp_twin.commands.simulate", "run the balancing loop on the simulated plant"
    ),
    "run": Command(
        "rwp_twin.commands.run", "run the real-time balancing loop against a backend"
    ),
    "emulate": Command(
        "rwp_twin.commands.emulate",
        "serve an emulated ODrive, CANopen, moteus or MIT-mode rig (simulated plant) on a CAN bus",
    ),
    "can-check": Command(
        "rwp_twin.commands.can_check",
        "list the nodes on a rig's CAN bus without moving anything",
    ),
    "serve": Command(
        "rwp_twin.commands.serve",
        "open the dashboard (3D twin, live tuning and plots) on a loop",
    ),
    "identify": Command(
        "rwp_twin.commands.identify",
        "fit the model to measured logs and write a parameter file",
    ),
    "estimate": Command(
        "rwp_twin.commands.estimate",
        "run an estimator over measured logs against smoothed references",
    ),
    "experiment": Command(
        "rwp_twin.commands.experiment",
        "run an identification experiment (open-loop current profile) through the loop",
    ),
    "sweep": Command(
        "rwp_twin.commands.sweep",
        "run a design/robustness study (grid × Monte Carlo) on Dask",
    ),
    "region": Command(
        "rwp_twin.commands.region", "map the initial states the balance loop catches"
    ),
    "export": Command(
        "rwp_twin.commands.export",
        "export the controller as C for a microcontroller (or its gains alone)",
    ),
}


class _PrintReference(argparse.Action):
    """``--cli-reference``: print docs/cli.md, every command's options from the full parser,
    and exit (like ``--version``, before a sub-command is required)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: object = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        from rwp_twin.commands.reference import render  # only here: it imports every command

        sys.stdout.write(render(build_parser()))
        parser.exit()


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser for ``argv`` (the arguments after ``rwp-twin``).

    Only the sub-command ``argv`` names is imported and registered in full, the others
    are listed by name and help. ``None``: every sub-command in full (imports them all).
    """
    parser = argparse.ArgumentParser(
        prog="rwp-twin",
        description="Digital twin of a reaction-wheel inverted pendulum.",
    )
    parser.add_argument("--version", action="version", version=f"rwp-twin {__version__}")
    # Hidden: it writes docs/cli.md, a page for the repository, not an everyday option.
    parser.add_argument("--cli-reference", action=_PrintReference, help=argparse.SUPPRESS)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_commands(subparsers, COMMANDS, argv)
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


def check_shared_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The checks of the shared options (rwp_twin/commands/options.py) of the chosen
    sub-command, each declared once there, before the command runs."""
    from rwp_twin.commands.options import check_declared  # the chosen command imported it

    check_declared(parser, args)


def check_output_paths(args: argparse.Namespace) -> None:
    """Every sub-command's output paths, before it runs (a long run must not end in "cannot
    write"): ``--json``/``--csv``/``--plot`` files go into an existing, writable folder, a
    ``--record`` directory does not exist yet."""
    from rwp_twin import checks  # numpy: not needed for --help, which never gets here

    for dest in ("json", "csv", "plot"):
        value = getattr(args, dest, None)
        if isinstance(value, str | os.PathLike):
            checks.output_file(f"--{dest}", value)
    record = getattr(args, "record", None)
    if isinstance(record, str | os.PathLike):
        checks.new_directory("--record", record)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    raw = sys.argv[1:] if argv is None else argv
    parser = build_parser(raw)
    args = parser.parse_args(glue_negative_values(parser, raw))
    try:
        check_shared_options(parser, args)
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
