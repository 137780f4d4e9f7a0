"""docs/cli.md is the parser's own reference: regenerated it is the same page, and every
command, sub-command and option the parser has is on it, in its command's section.

When an option changes, `make cli-reference` (``rwp-twin --cli-reference > docs/cli.md``)
brings the page up to date; these tests say so when it is forgotten.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
from pathlib import Path

import pytest

from rwp_twin import cli, shipped
from rwp_twin.commands import reference

PAGE = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return cli.build_parser()


@pytest.fixture(scope="module")
def page() -> str:
    return PAGE.read_text(encoding="utf-8")


def test_the_page_is_what_the_generator_writes(parser, page):
    assert page == reference.render(parser), (
        f"docs/cli.md differs from the parser: regenerate it with `make cli-reference` "
        f"({reference.GENERATE})"
    )


def _sections(page: str) -> dict[str, str]:
    """Heading text → the lines up to the next heading."""
    found: dict[str, str] = {}
    heading = None
    for line in page.splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
            found[heading] = ""
        elif heading is not None:
            found[heading] += line + "\n"
    return found


def _walk(parser: argparse.ArgumentParser, path: str):
    """``(command path, its parser)`` for every command and sub-command, depth first."""
    for name, _, sub in reference.sub_commands(parser):
        yield f"{path} {name}", sub
        yield from _walk(sub, f"{path} {name}")


def test_every_command_and_option_is_in_its_section(parser, page):
    # Read off the parser independently of the renderer, so a renderer that skipped a
    # group, a positional or a nested level fails here even if the page matches it.
    sections = _sections(page)
    commands = list(_walk(parser, parser.prog))
    assert len(commands) >= len(cli.COMMANDS) + 7, "bench's targets are walked too"
    missing = []
    for path, sub in commands:
        if path not in sections:
            missing.append(f"no section {path!r}")
            continue
        for action in sub._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            if isinstance(action, argparse._SubParsersAction):
                continue
            names = action.option_strings or (
                [action.metavar] if action.metavar else list(action.choices or [action.dest])
            )
            for spelled in names:
                if not re.search(rf"(?<![\w-]){re.escape(str(spelled))}(?![\w-])", sections[path]):
                    missing.append(f"{path}: {spelled}")
    assert not missing, f"docs/cli.md lacks: {missing}"


def test_the_option_writes_the_page_and_is_hidden(page):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stop:
        cli.main(["--cli-reference"])
    assert stop.value.code == 0
    assert out.getvalue() == page
    listing = io.StringIO()
    with contextlib.redirect_stdout(listing), pytest.raises(SystemExit):
        cli.build_parser(["--help"]).parse_args(["--help"])
    assert "--cli-reference" not in listing.getvalue()


def test_the_renderer_on_a_small_parser():
    # Groups, positionals, nested commands, choices, nargs, %(default)s, a pipe in a
    # metavar (escaped for the table) and a default path inside the checkout (shown
    # relative to it, so the page does not name the machine it was made on).
    top = argparse.ArgumentParser(prog="tool")
    subs = top.add_subparsers(dest="command")
    one = subs.add_parser("one", help="do one thing")
    one.add_argument("files", nargs="+", metavar="FILE")
    one.add_argument("--mode", choices=("a", "b"), default="a", help="mode (default %(default)s)")
    group = one.add_argument_group("bus")
    group.add_argument("--rig", metavar="FILE|NAME", help="a rig")
    inner = one.add_subparsers(dest="inner").add_parser("deep", help="a level down")
    inner.add_argument("--data", default=str(reference._CHECKOUT / "tests" / "data"))
    text = reference.render(top)
    assert "## tool one\n\nDo one thing.\n" in text
    assert "    tool one [options] FILE" in text
    assert "| `--mode {a,b}` | `a` | mode (default a) |" in text
    assert "*bus*\n\n| option | default | meaning |\n|---|---|---|\n| `--rig FILE\\|NAME` |" in text
    assert "### tool one deep\n\nA level down.\n" in text
    assert "| `--data DATA` | `tests/data` |" in text
    assert str(reference._CHECKOUT) not in text


def test_every_rig_option_that_takes_a_name_lists_the_shipped_rigs(parser):
    rigs = shipped.rig_names()
    assert len(rigs) >= 5, rigs
    checked = []
    for path, sub in _walk(parser, parser.prog):
        for action in sub._actions:
            if "--rig" in action.option_strings and "NAME" in str(action.metavar):
                checked.append(path)
                assert all(name in (action.help or "") for name in rigs), (path, action.help)
    assert {"rwp-twin run", "rwp-twin serve", "rwp-twin can-check", "rwp-twin emulate",
            "rwp-twin bench loop", "rwp-twin bench dashboard"} <= set(checked)
