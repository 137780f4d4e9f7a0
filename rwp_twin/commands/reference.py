"""docs/cli.md, the command reference, rendered from the argument parser itself.

``rwp-twin --cli-reference > docs/cli.md`` (or ``make cli-reference``) writes it;
``tests/test_cli_reference.py`` fails when the page and the parser disagree, so a new
or renamed option is one regeneration away from documented. The page is rendered
without argparse's help formatter, whose wrapping follows the terminal's width and
the Python version: the same parser gives the same page anywhere.

This module imports only the standard library; it is handed the parser, so it does
not import :mod:`rwp_twin.cli` (which sits above the commands).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

GENERATE = "rwp-twin --cli-reference > docs/cli.md"
"""The command that writes docs/cli.md (also ``make cli-reference``)."""

SEE_ALSO: dict[str, str] = {
    "params": "design.md#6-parameter-file-toml-the-clis---params-takes-one",
    "bench size": "sizing.md",
    "bench estimators": "estimators.md",
    "bench sim": "simulation.md",
    "bench loop": "runtime.md",
    "bench dashboard": "dashboard.md",
    "bench identify": "identification.md",
    "bench sweep": "sweeps.md",
    "bench region": "region.md",
    "size": "sizing.md",
    "simulate": "simulation.md",
    "run": "runtime.md",
    "emulate": "can.md",
    "can-check": "can.md",
    "serve": "dashboard.md",
    "identify": "identification.md",
    "estimate": "identification.md",
    "experiment": "identification.md#running-an-experiment-rwp-twin-experiment",
    "sweep": "sweeps.md",
    "region": "region.md",
}
"""The docs page that explains each command (a link under its heading), by its words after
``rwp-twin``."""

_CHECKOUT = Path(__file__).resolve().parents[2]
"""The folder above the package: a default path inside it is shown relative to it, so the
page does not name the machine it was generated on."""

_DEFAULT_GROUPS = ("options", "optional arguments", "positional arguments")


def sub_commands(
    parser: argparse.ArgumentParser,
) -> Iterator[tuple[str, str, argparse.ArgumentParser]]:
    """``(name, help, parser)`` of each sub-command of ``parser``, in its order."""
    for action in parser._actions:  # argparse has no public way to list them
        if not isinstance(action, argparse._SubParsersAction):
            continue
        helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
        seen: set[int] = set()
        for name, sub in action.choices.items():
            if id(sub) in seen:  # an alias
                continue
            seen.add(id(sub))
            yield name, helps.get(name, ""), sub


def documented_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options and positionals of ``parser`` a user can type (not hidden, not -h)."""
    return [
        action
        for action in parser._actions
        if action.help != argparse.SUPPRESS
        and not isinstance(action, argparse._SubParsersAction | argparse._HelpAction)
    ]


def render(parser: argparse.ArgumentParser) -> str:
    """The whole reference page for ``parser`` (built in full: ``build_parser()``)."""
    lines = [
        "# Command reference",
        "",
        f"Every command, sub-command and option of `{parser.prog}`, generated from the parser",
        f"by `{GENERATE}` (or `make cli-reference`); do not edit it by hand.",
        "`tests/test_cli_reference.py` fails when this page and the parser disagree. What each",
        "command is for, its outputs and its measured figures are on the page linked under its",
        "name.",
        "",
        "Every command behaves alike at its edges. A bad value (an option, a parameter or rig",
        "file) gets one line naming the file, the key or the option and the reason, and exit",
        "status 2, before any work is done ([validation.md](validation.md)):",
        "",
        "    $ rwp-twin params --params bad.toml",
        "    rwp-twin params: error: bad.toml: [pendulum] mass: must be positive, got -0.578",
        "",
        "Every command's output can go into a pipe: a reader that stops early",
        "(`rwp-twin params | head -3`) ends the command quietly with status 141, as for any",
        "tool stopped by SIGPIPE; Ctrl-C ends it with status 130. Negative values and lists",
        "are written as spoken (`--gains -1,-2,-3`, `--diameters -1:1:3`). Output paths",
        "(`--json`, `--csv`, `--plot`, `--record`) are checked before a command starts, so a",
        "long run never ends in \"cannot write\".",
        "",
    ]
    for name, summary, _ in sub_commands(parser):
        lines.append(f"- [`{parser.prog} {name}`](#{_anchor(parser.prog + ' ' + name)}): {summary}")
    lines.append("")
    for name, summary, sub in sub_commands(parser):
        lines += _command(parser.prog, name, summary, sub, level=2)
    return "\n".join(lines).rstrip("\n") + "\n"


def _command(
    prog: str, words: str, summary: str, parser: argparse.ArgumentParser, level: int
) -> list[str]:
    path = f"{prog} {words}"
    see = SEE_ALSO.get(words)
    lines = ["#" * level + f" {path}", ""]
    if summary:
        lines += [_sentence(summary), ""]
    if parser.description and parser.description != summary:
        lines += [_sentence(parser.description), ""]
    if see:
        lines += [f"Explained in [{see.split('#')[0]}]({see}).", ""]
    lines += ["    " + _synopsis(path, parser), ""]
    for title, actions in _groups(parser):
        if title:
            lines += [f"*{title}*", ""]
        lines += ["| option | default | meaning |", "|---|---|---|"]
        lines += [_row(parser, action) for action in actions]
        lines.append("")
    if parser.epilog:
        lines += [parser.epilog, ""]
    for name, help_text, sub in sub_commands(parser):
        lines += _command(prog, f"{words} {name}", help_text, sub, level=min(level + 1, 6))
    return lines


def _groups(parser: argparse.ArgumentParser) -> list[tuple[str, list[argparse.Action]]]:
    """The argument groups with something to show; the default groups untitled."""
    shown = set(map(id, documented_actions(parser)))
    out = []
    for group in parser._action_groups:
        actions = [a for a in group._group_actions if id(a) in shown]
        if actions:
            title = "" if group.title in _DEFAULT_GROUPS else group.title or ""
            out.append((title, actions))
    return out


def _synopsis(path: str, parser: argparse.ArgumentParser) -> str:
    words = [path]
    if any(a.option_strings for a in documented_actions(parser)):
        words.append("[options]")
    for action in parser._actions:
        if action.option_strings or action.help == argparse.SUPPRESS:
            continue
        words.append(_metavar(action) if action.nargs not in ("?", "*") else _value(action))
    return " ".join(words)


def _metavar(action: argparse.Action) -> str:
    if isinstance(action.metavar, tuple):
        return " ".join(action.metavar)
    if action.metavar is not None:
        return action.metavar
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        return "{" + ",".join(map(str, action.choices)) + "}"
    return action.dest.upper() if action.option_strings else action.dest


def _value(action: argparse.Action) -> str:
    """What follows the option string: ``M``, ``[M]``, ``M [M ...]``, … (as argparse says)."""
    metavar = _metavar(action)
    nargs = action.nargs
    if nargs == 0:
        return ""
    if nargs is None:
        return metavar
    if nargs == "?":
        return f"[{metavar}]"
    if nargs == "*":
        return f"[{metavar} ...]"
    if nargs == "+":
        return f"{metavar} [{metavar} ...]"
    if isinstance(nargs, int):
        return " ".join([metavar] * nargs)
    return metavar


def _row(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    value = _value(action)
    if action.option_strings:
        spelled = ", ".join(f"{s} {value}".strip() for s in action.option_strings)
    else:
        spelled = value
    if action.required and action.option_strings:
        spelled += " (required)"
    cells = (f"`{spelled}`", _default(action), _help(parser, action))
    return "| " + " | ".join(cell.replace("|", "\\|").replace("\n", " ") for cell in cells) + " |"


def _default(action: argparse.Action) -> str:
    default = action.default
    if default is None or default is argparse.SUPPRESS or action.nargs == 0:
        return ""
    if isinstance(default, list | tuple):
        return ", ".join(f"`{_shown(item)}`" for item in default)
    return f"`{_shown(default)}`"


def _shown(value: object) -> str:
    text = str(value)
    if isinstance(value, str | Path) and Path(text).is_relative_to(_CHECKOUT):
        return str(Path(text).relative_to(_CHECKOUT))
    return text


def _help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """The help text with argparse's ``%(default)s``-style fields filled in."""
    text = action.help or ""
    if "%" not in text:
        return text
    fields = dict(vars(action), prog=parser.prog)
    for key, value in list(fields.items()):
        if value is argparse.SUPPRESS:
            del fields[key]
        elif hasattr(value, "__name__"):
            fields[key] = value.__name__
    if fields.get("choices") is not None:
        fields["choices"] = ", ".join(map(str, fields["choices"]))
    return text % fields


def _sentence(text: str) -> str:
    text = " ".join(text.split())
    return text[0].upper() + text[1:] + ("" if text.endswith((".", ")")) else ".")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, spaces to dashes, punctuation dropped."""
    kept = "".join(c for c in heading.lower() if c.isalnum() or c in " -_")
    return kept.replace(" ", "-")
