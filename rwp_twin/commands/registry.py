"""Sub-commands registered from a static table, importing only the one that runs.

Importing every command module to build the parser made each ``rwp-twin`` start
load scipy, numba and viser (about 2 s under load) even for ``--help``. The
table names each sub-command's module and its one-line help: the chosen
sub-command's module registers its full parser, every other one appears as a
placeholder with the same help, enough for the listing of ``--help`` and for
argparse's "invalid choice" message. ``tests/test_cli_startup.py`` checks that
the table says what each module declares.

This module imports only the standard library: it runs at every start.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """One sub-command: the module whose ``register(subparsers)`` adds it, and its help.

    ``nested``: the module has sub-commands of its own from a table like this one;
    its ``register(subparsers, argv)`` receives the arguments after its name
    (``None``: register every one of them).
    """

    module: str
    help: str
    nested: bool = False


def chosen_word(argv: Sequence[str]) -> str | None:
    """The first argument that is not an option: the sub-command's name, if any.

    The parsers built from these tables have no option that takes a value before
    the sub-command (only ``-h`` and ``--version``), so the first plain word names it.
    """
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg
    return None


def add_commands(
    subparsers: argparse._SubParsersAction,
    table: Mapping[str, Command],
    argv: Sequence[str] | None,
) -> None:
    """Add the sub-commands of ``table`` to ``subparsers``, in the table's order.

    ``argv``: the arguments that follow at this level; only the sub-command they
    name is imported and registered in full. ``None`` registers every one in full
    (tests and documentation walk the whole parser).
    """
    chosen = None if argv is None else chosen_word(argv)
    for name, command in table.items():
        if argv is not None and name != chosen:
            # add_help=False: a placeholder is never parsed, only listed.
            subparsers.add_parser(name, help=command.help, add_help=False)
            continue
        module = importlib.import_module(command.module)
        if command.nested:
            rest = None if argv is None else list(argv)[list(argv).index(name) + 1 :]
            module.register(subparsers, rest)
        else:
            module.register(subparsers)
