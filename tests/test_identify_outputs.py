"""Outputs of identify and estimate (issue 23 item 6, probe I11, I12, I21, I22): never an
input (through links too) nor each other, checked before the fit: a directory, a missing
folder or a figure suffix matplotlib cannot write is one line and exit 2, no work done."""

from __future__ import annotations

from pathlib import Path

import pytest

from rwp_twin.cli import main
from tests.identify_helpers import no_fit  # noqa: F401 - a fixture, used by name

DATA = Path(__file__).parent / "data" / "rig-2018"


@pytest.mark.parametrize("option", ["--out", "--json"])
@pytest.mark.usefixtures("no_fit")
def test_identify_never_writes_over_its_log(tmp_path, capsys, option):
    victim = tmp_path / "victim.csv"
    victim.write_bytes((DATA / "chirp-b.csv").read_bytes())
    link = tmp_path / "link.toml"
    link.symlink_to(victim)
    for target in (victim, link, tmp_path / "." / "victim.csv"):
        assert main(["identify", str(victim), option, str(target)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "is the input" in err and option in err
    assert victim.read_bytes() == (DATA / "chirp-b.csv").read_bytes()


@pytest.mark.usefixtures("no_fit")
def test_identify_never_writes_over_a_hard_link_or_into_a_recording(tmp_path, capsys):
    victim = tmp_path / "victim.csv"
    victim.write_bytes((DATA / "chirp-b.csv").read_bytes())
    (tmp_path / "hard.csv").hardlink_to(victim)
    assert main(["identify", str(victim), "--json", str(tmp_path / "hard.csv")]) == 2
    assert "is the input" in capsys.readouterr().err
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "meta.json").write_text("{}")
    assert main(["identify", str(rec), "--json", str(rec / "telemetry.csv")]) == 2
    assert "inside the input" in capsys.readouterr().err


@pytest.mark.usefixtures("no_fit")
def test_estimate_never_writes_over_its_log(tmp_path, capsys):
    victim = tmp_path / "victim3.csv"
    victim.write_bytes((DATA / "chirp-a.csv").read_bytes())
    assert main(["estimate", "--estimator", "homd", str(victim), "--json", str(victim)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert victim.read_bytes() == (DATA / "chirp-a.csv").read_bytes()


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--out", "/tmp"], "is a directory"),
        (["--json", "/no/such/folder/x.json"], "is not an existing directory"),
        (["--plot", "fit.csv"], "'.csv' is not an image format"),
        (["--plot", "fit"], "no suffix is not an image format"),
        (["--out", "same.toml", "--json", "same.toml"], "the same file as --out"),
    ],
)
@pytest.mark.usefixtures("no_fit")
def test_bad_outputs_are_refused_before_the_fit(tmp_path, capsys, monkeypatch, extra,
                                                fragment):
    monkeypatch.chdir(tmp_path)
    assert main(["identify", str(DATA / "chirp-b.csv"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err and "Traceback" not in err
