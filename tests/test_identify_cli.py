"""``rwp-twin identify`` end to end on the authors' logs: JSON keys, the parameter file
that the other commands accept, the plot, --fix and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rwp_twin.cli import main
from rwp_twin.params import load_params

DATA = Path(__file__).parent / "data" / "rig-2018"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
LUMPED_KEYS = {"a1", "b1", "b2", "pendulum_viscous", "pendulum_coulomb", "wheel_viscous",
               "wheel_coulomb", "pendulum_drag", "wheel_drag"}


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    out = tmp_path_factory.mktemp("identify")
    files = [str(DATA / n) for n in ("chirp-a.csv", "vise-constant-0.25a.csv",
                                     "vise-constant-0.5a.csv", "vise-constant-0.625a.csv")]
    argv = ["identify", *files, "--validate", str(DATA / "chirp-b.csv"),
            "--out", str(out / "rig.toml"), "--json", str(out / "fit.json"),
            "--plot", str(out / "fit.png")]
    assert main(argv) == 0
    return out, files, json.loads((out / "fit.json").read_text())


def test_the_json_has_the_issues_keys_and_units(identified):
    _, files, data = identified
    assert LUMPED_KEYS <= set(data["lumped"]) and LUMPED_KEYS <= set(data["stderr"])
    assert {"pendulum", "flywheel", "motor", "sensors"} <= set(data["params"])
    assert [row["file"] for row in data["fit"]] == files  # as given on the command line
    assert [row["kind"] for row in data["fit"]] == ["free-swing"] + ["clamped"] * 3
    (validation,) = data["validation"]
    assert validation["file"] == str(DATA / "chirp-b.csv")
    assert {"kind", "t", "theta", "wheel_angle", "theta_rms", "wheel_rms"} <= set(validation)
    assert len(validation["t"]) == len(validation["theta"]) == len(validation["wheel_angle"])
    assert validation["theta_rms"] < 0.038  # the five-constant fit's figure (issue 9)


def test_the_parameter_file_is_accepted_by_the_other_commands(identified, capsys):
    out, _, data = identified
    params = load_params(out / "rig.toml")
    assert params.a1 == pytest.approx(data["lumped"]["a1"], rel=1e-9)
    assert params.b1 == pytest.approx(data["lumped"]["b1"], rel=1e-9)
    assert params.b2 == pytest.approx(data["lumped"]["b2"], rel=1e-9)
    assert main(["params", "--params", str(out / "rig.toml")]) == 0
    assert main(["simulate", "--params", str(out / "rig.toml"), "--duration", "0.5",
                 "--json", str(out / "sim.json")]) == 0
    # The Coulomb terms identify found are the file's friction laws now.
    assert params.friction.flywheel.has("coulomb")
    assert params.friction.flywheel.coulomb == pytest.approx(
        data["coulomb_torques"]["wheel"], rel=1e-9)


def test_the_plot_is_a_png(identified):
    out, _, _ = identified
    assert (out / "fit.png").read_bytes().startswith(PNG_SIGNATURE)


def test_fixing_k_scales_the_inertias_not_the_lumped_constants(tmp_path):
    files = [str(DATA / n) for n in ("vise-constant-0.25a.csv", "vise-constant-0.5a.csv")]
    argv = ["identify", *files, "--fix", "b1=-1.49", "--model", "viscous+coulomb", "--json"]
    assert main([*argv, str(tmp_path / "a.json")]) == 0
    assert main([*argv, str(tmp_path / "b.json"), "--fix", "k=0.0738"]) == 0
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    # Two runs of the optimiser, stopped at its relative step tolerance 1e-8.
    assert a["lumped"]["b2"] == pytest.approx(b["lumped"]["b2"], rel=1e-6)
    assert b["params"]["flywheel"]["inertia"] == pytest.approx(
        2 * a["params"]["flywheel"]["inertia"], rel=1e-6)
    assert set(a["not_identifiable"]) == {"a1", "pendulum_viscous", "pendulum_coulomb"}


@pytest.mark.parametrize(
    ("option", "fragment"),
    [("--fix=a1", "expected NAME=NUMBER"), ("--fix=mass=3", "unknown constant"),
     ("--fix=k=-1", "must be positive"), ("--columns=time=a", "missing current")],
)
def test_bad_options_are_one_line_and_exit_2(capsys, option, fragment):
    assert main(["identify", str(DATA / "chirp-a.csv"), option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err
