"""`rwp-twin` starts without importing what the chosen command does not use.

The parser is built from static tables (``rwp_twin.cli.COMMANDS``,
``rwp_twin.commands.bench.TARGETS``); these tests keep the tables equal to what
the modules declare, and check in a fresh interpreter which heavy libraries a
start imports.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import pkgutil
import subprocess
import sys

import pytest

import rwp_twin.bench
import rwp_twin.commands
from rwp_twin import cli
from rwp_twin.commands import bench
from rwp_twin.commands.registry import Command, chosen_word

#: Libraries that take from a tenth of a second to seconds to import (numba and
#: scipy.integrate most), by the commands that need none of them.
HEAVY = ("numba", "scipy", "viser", "can", "cantools", "canopen", "dask", "distributed")


def _help_text(parser: argparse.ArgumentParser, argv: list[str]) -> str:
    """What ``parser`` prints for ``argv`` (which ends in ``--help``)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        parser.parse_args(argv)
    return out.getvalue()


def _registering_modules(package) -> set[str]:
    """The modules of ``package`` that define ``register`` (a sub-command each)."""
    found = set()
    for info in pkgutil.iter_modules(package.__path__, package.__name__ + "."):
        module = importlib.import_module(info.name)
        if callable(getattr(module, "register", None)):
            found.add(info.name)
    return found


def test_the_tables_name_every_module_that_registers_a_command():
    assert set(c.module for c in cli.COMMANDS.values()) == _registering_modules(rwp_twin.commands)
    assert set(c.module for c in bench.TARGETS.values()) == _registering_modules(rwp_twin.bench)
    assert cli.COMMANDS["bench"] == Command("rwp_twin.commands.bench", bench.HELP, nested=True)


def test_the_lazy_help_is_the_full_parsers_help():
    # The full parser registers every module with its own name and help: a table entry
    # whose name, help or order differs from its module changes the listing.
    full = cli.build_parser()
    for argv in (["--help"], ["bench", "--help"]):
        assert _help_text(cli.build_parser(argv), argv) == _help_text(full, argv), argv


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_each_command_parses_as_in_the_full_parser(name):
    full = cli.build_parser()
    lazy = cli.build_parser([name, "--help"])
    assert _help_text(lazy, [name, "--help"]) == _help_text(full, [name, "--help"])


@pytest.mark.parametrize("target", list(bench.TARGETS))
def test_each_bench_target_parses_as_in_the_full_parser(target):
    argv = ["bench", target, "--help"]
    assert _help_text(cli.build_parser(argv), argv) == _help_text(cli.build_parser(), argv)


def test_the_negative_value_glue_sees_the_chosen_commands_options():
    # Built for one command, the parser still knows that command's value options,
    # also two levels down.
    for argv in (["run", "--gains", "-1,2,3"], ["bench", "sim", "--rate", "-5"]):
        glued = cli.glue_negative_values(cli.build_parser(argv), argv)
        assert glued == [*argv[:-2], f"{argv[-2]}={argv[-1]}"], glued


@pytest.mark.parametrize(
    ("argv", "word"),
    [([], None), (["--help"], None), (["-h", "size"], "size"), (["--", "size"], None),
     (["bench", "sim", "--q", "1"], "bench")],
)
def test_the_chosen_word_is_the_first_that_is_not_an_option(argv, word):
    assert chosen_word(argv) == word


def _named_modules(argv: list[str]) -> list[str]:
    """The tables' modules of the sub-command (and bench target) ``argv`` names."""
    words = [a for a in argv if not a.startswith("-")]
    if not words or words[0] not in cli.COMMANDS:
        return []
    named = [cli.COMMANDS[words[0]].module]
    if words[0] == "bench" and len(words) > 1:
        named.append(bench.TARGETS[words[1]].module)
    return named


def _imported_after(argv: list[str]) -> list[str]:
    """The :data:`HEAVY` libraries a fresh interpreter holds after ``rwp-twin ARGV``.

    Also checks that the start imported no module of the tables beyond the ones ``argv``
    names and what those import themselves (``estimate`` borrows options from ``run``).
    """
    tabled = [c.module for c in (*cli.COMMANDS.values(), *bench.TARGETS.values())]
    code = (
        "import importlib, json, sys\n"
        "from rwp_twin.cli import main\n"
        f"for name in {_named_modules(argv)!r}:\n"
        "    importlib.import_module(name)\n"
        f"before = set(m for m in {tabled!r} if m in sys.modules)\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print(json.dumps([sorted(m for m in {HEAVY!r} if m in sys.modules),\n"
        f"                  sorted(set(m for m in {tabled!r} if m in sys.modules) - before)]))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300, check=True)
    heavy, others = json.loads(result.stdout.strip().splitlines()[-1])
    assert not others, f"rwp-twin {' '.join(argv)} also imported {others}"
    return heavy


NUMERIC = {"numba", "scipy"}  # the compiled plant, estimators and sizing
CAN = {"can", "cantools", "canopen"}


@pytest.mark.parametrize(
    ("argv", "allowed"),
    [(["--help"], set()), (["--version"], set()), (["params"], set()),
     (["params", "--json"], set()), (["bench", "--help"], set()), (["serve", "--help"], set()),
     (["sweep", "--help"], set()), (["bench", "identify", "--help"], set()),
     # These modules import what their run uses; none of them may pull in the dashboard,
     # the CAN stack or Dask that other commands need.
     (["size", "--help"], NUMERIC), (["simulate", "--help"], NUMERIC),
     (["run", "--help"], NUMERIC), (["region", "--help"], NUMERIC),
     (["identify", "--help"], NUMERIC), (["estimate", "--help"], NUMERIC),
     (["experiment", "--help"], NUMERIC), (["emulate", "--help"], NUMERIC | CAN),
     (["can-check", "--help"], CAN), (["bench", "sim", "--help"], NUMERIC),
     (["bench", "size", "--help"], NUMERIC), (["bench", "loop", "--help"], NUMERIC),
     (["bench", "dashboard", "--help"], NUMERIC | {"viser"})],
    ids=lambda v: " ".join(v) if isinstance(v, list) else "",
)
def test_a_start_imports_only_the_heavy_libraries_of_its_command(argv, allowed):
    extra = set(_imported_after(argv)) - allowed
    assert not extra, f"rwp-twin {' '.join(argv)} imported {sorted(extra)} at start"


def test_the_package_import_is_light():
    code = (
        "import sys, json, rwp_twin\n"
        "print(json.dumps(sorted(m for m in sys.modules"
        " if m.split('.')[0] in ('numpy', 'rwp_twin') or m in sys.argv[1:])))\n"
    )
    result = subprocess.run([sys.executable, "-c", code, *HEAVY], capture_output=True,
                            text=True, timeout=300, check=True)
    loaded = json.loads(result.stdout)
    assert loaded == ["rwp_twin", "rwp_twin._numba_cache"], loaded
