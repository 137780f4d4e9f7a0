"""`rwp-twin serve` and `make serve` open on the rig preset; other commands keep theirs."""

from __future__ import annotations

from pathlib import Path

from rwp_twin.cli import build_parser
from rwp_twin.commands.common import params_from_args
from rwp_twin.params import design_study, rig

ROOT = Path(__file__).resolve().parent.parent


def test_serve_starts_the_rig_unless_told_otherwise(tmp_path):
    parse = build_parser().parse_args
    assert params_from_args(parse(["serve"])) == rig()
    assert params_from_args(parse(["serve", "--preset", "design-study"])) == design_study()
    own = tmp_path / "p.toml"
    own.write_text((ROOT / "hardware" / "params" / "design-study.toml").read_text())
    assert params_from_args(parse(["serve", "--params", str(own)])) == design_study()
    assert params_from_args(parse(["simulate"])) == design_study()  # unchanged elsewhere


def test_serve_help_names_its_default(capsys):
    parser = build_parser()
    try:
        parser.parse_args(["serve", "--help"])
    except SystemExit:
        pass
    assert "(default: rig)" in capsys.readouterr().out


def test_make_serve_names_the_rig_preset():
    makefile = (ROOT / "Makefile").read_text()
    serve = next(line for line in makefile.splitlines() if "rwp-twin serve" in line
                 and line.startswith("\t"))
    assert "--preset rig" in serve
