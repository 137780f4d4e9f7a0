"""The shared options: declared once, in rwp_twin/commands/options.py, and checked there."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator

import pytest

from rwp_twin.cli import build_parser, main
from rwp_twin.commands import options
from rwp_twin.commands.common import dumps_json, write_json


def _parsers(
    parser: argparse.ArgumentParser, path: str = "rwp-twin"
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """Every parser of the full CLI (all sub-commands and bench targets), with its path."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


def test_every_shared_option_is_declared_by_the_options_module():
    parsers = dict(_parsers(build_parser()))  # None: every sub-command in full
    assert "rwp-twin bench loop" in parsers and "rwp-twin run" in parsers
    elsewhere = [
        f"{path}: {string}"
        for path, parser in parsers.items()
        for action in parser._actions
        for string in action.option_strings
        if string in options.SHARED and not options.is_declared_here(action)
    ]
    assert not elsewhere, (
        "shared options declared outside rwp_twin/commands/options.py (use its add_* "
        f"functions): {elsewhere}"
    )


def test_the_walk_sees_a_hand_written_declaration():
    # The test above must be able to fail: a parser with its own --rate is caught.
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float)
    own = [a for a in parser._actions if "--rate" in a.option_strings]
    assert own and not options.is_declared_here(own[0])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--rt-priority", "100"], "--rt-priority: must be 0–99, got 100"),
        (["experiment", "chirp", "--rt-priority", "-1"], "--rt-priority: must be 0–99, got -1"),
        (["bench", "loop", "--rt-priority", "120"], "--rt-priority: must be 0–99, got 120"),
        (["emulate", "--rt-priority", "100"], "--rt-priority: must be 0–99, got 100"),
        (["run", "--rate", "50"], "--rate: loop rate 50.0 Hz is outside 100–2000 Hz"),
        (["bench", "loop", "--rate", "5000"], "--rate: loop rate 5000.0 Hz is outside"),
        (["simulate", "--rate", "5"], "--rate: 5 Hz is outside [10, 100000] Hz"),
        (["region", "--rate", "2e5"], "--rate: 200000 Hz is outside [10, 100000] Hz"),
        (["bench", "sim", "--rate", "-5"], "--rate: -5 Hz is outside [10, 100000] Hz"),
        (["bench", "estimators", "--rate", "0"], "--rate: 0 Hz is outside [10, 100000] Hz"),
        (["simulate", "--duration", "nan"], "--duration: must be finite, got nan"),
        (["can-check", "--rig", "x", "--duration", "0"], "--duration: must be positive, got 0.0"),
        (["bench", "size", "--repeats", "0"], "--repeats: must be >= 1, got 0"),
        (["bench", "identify", "--repeats", "0"], "--repeats: must be >= 1, got 0"),
        (["run", "--name", "a/b"], "--name:"),
        (["simulate", "--seed", "-1"], "--seed: -1 is outside"),
    ],
)
def test_a_shared_option_is_checked_once_for_every_command(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err, err


def test_the_simulated_and_real_time_rates_are_two_named_ranges():
    from rwp_twin.runtime.scheduler import MAX_RATE, MIN_RATE
    from rwp_twin.studies.spec import MAX_RATE as SPEC_MAX
    from rwp_twin.studies.spec import MIN_RATE as SPEC_MIN

    assert options.LOOP_RATE == (MIN_RATE, MAX_RATE) == (100.0, 2000.0)
    assert options.SIMULATED_RATE == (SPEC_MIN, SPEC_MAX) == (10.0, 100_000.0)


def test_one_json_writer_turns_non_finite_numbers_into_null(tmp_path):
    data = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": (2, math.nan)}
    path = tmp_path / "out.json"
    write_json(path, data)
    expected = {"a": None, "b": [None, None, 1.5], "c": [2, None]}
    assert json.loads(path.read_text(), parse_constant=_refuse) == expected
    assert json.loads(dumps_json(data), parse_constant=_refuse) == expected


def _refuse(name: str) -> None:
    raise AssertionError(f"{name} is not JSON")


def test_the_backend_names_are_the_runtimes():
    from rwp_twin.runtime.backend import BACKENDS

    assert options.BACKEND_NAMES == tuple(sorted(BACKENDS))


def test_the_cli_prints_and_writes_json_through_the_one_writer():
    # emulate printed its summary with a bare json.dumps: a NaN became the invalid token NaN.
    # bench/loop_workers.py's line is its pipe to the parent process, not user output.
    from pathlib import Path

    root = Path(options.__file__).parents[1]
    bare = [
        f"{path.relative_to(root)}:{number}"
        for package in ("commands", "bench")
        for path in sorted((root / package).glob("*.py"))
        if path.name not in ("common.py", "loop_workers.py")
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if "json.dumps(" in line
    ]
    assert not bare, f"JSON output not through commands/common.py's writer: {bare}"
