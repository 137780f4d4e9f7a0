"""``rwp-twin size`` and ``rwp-twin bench size`` through ``rwp_twin.cli.main``: the files
they write, the summary they print and the one-line errors with exit status 2."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.commands.size import parse_diameters
from rwp_twin.errors import UserError
from rwp_twin.params import design_study, params_to_toml

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _size(tmp_path: Path, *options: str) -> dict:
    out = tmp_path / "out.json"
    assert main(["size", *options, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


def test_json_shape_for_both_methods(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _size(tmp_path, "--diameters", "0:0.4:201", "--method", "both")
    assert {"rows", "optimum"} <= set(data)
    assert len(data["rows"]) == 201
    assert all(set(r) == {"diameter", "theta_linear", "theta_nonlinear"} for r in data["rows"])
    np.testing.assert_allclose([r["diameter"] for r in data["rows"]], np.linspace(0, 0.4, 201))
    optimum = data["optimum"]
    assert set(optimum) == {"method", "diameter", "theta"}
    assert optimum["method"] == "nonlinear"
    # The published optimum (docs/design.md §3): 0.112–0.114 m, θ0 ≈ 0.24 rad
    # (two digits: [0.235, 0.245)).
    for best in (optimum, data["optimum_linear"]):
        assert 0.112 - 1e-12 <= best["diameter"] <= 0.114 + 1e-12
        assert 0.235 <= best["theta"] < 0.245
    assert data["optimum_linear"]["method"] == "linear"
    out = capsys.readouterr().out
    assert "optimum, linear:" in out and "optimum, nonlinear:" in out


@pytest.mark.parametrize("method", ["linear", "nonlinear"])
def test_json_rows_only_hold_the_method_run(tmp_path: Path, method: str) -> None:
    data = _size(tmp_path, "--diameters", "0.1:0.12:3", "--method", method)
    assert [set(r) for r in data["rows"]] == [{"diameter", f"theta_{method}"}] * 3
    assert data["optimum"]["method"] == method
    assert "optimum_linear" not in data


def test_csv_and_png_written(tmp_path: Path) -> None:
    csv_path, png_path = tmp_path / "curve.csv", tmp_path / "curve.png"
    files = ("--csv", str(csv_path), "--plot", str(png_path))
    data = _size(tmp_path, "--diameters", "0:0.4:41", *files)
    with open(csv_path, newline="", encoding="utf-8") as file:
        rows = list(csv.DictReader(file))
    assert list(rows[0]) == ["diameter", "theta_linear", "theta_nonlinear"]
    assert len(rows) == 41
    for row, expected in zip(rows, data["rows"], strict=True):
        assert {k: float(v) for k, v in row.items()} == expected
    png = png_path.read_bytes()
    assert png.startswith(PNG_SIGNATURE) and len(png) > 10_000


def test_parameter_file_with_explicit_rotor_and_geometry_sweeps_the_disk(tmp_path: Path) -> None:
    """Explicit mass and inertia describe one wheel; the sweep drops them like with_diameter."""
    explicit = "[flywheel]\nmass = 1.0\ninertia = 0.01"
    text = params_to_toml(design_study()).replace("[flywheel]", explicit)
    path = tmp_path / "explicit.toml"
    path.write_text(text)
    from_file = _size(tmp_path, "--params", str(path), "--diameters", "0.05:0.2:4")
    preset = _size(tmp_path, "--preset", "design-study", "--diameters", "0.05:0.2:4")
    assert from_file["rows"] == preset["rows"]


def test_a_negative_start_can_be_written_without_the_equals_sign(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Probe: `--diameters -1:1:3` was "expected one argument"."""
    err = _one_line_error(capsys, ["size", "--diameters", "-1:1:3"])
    assert "--diameters '-1:1:3': START must not be negative" in err


@pytest.mark.parametrize("option", ["--json", "--csv", "--plot"])
def test_output_paths_are_checked_before_the_study(
    capsys: pytest.CaptureFixture[str], option: str
) -> None:
    err = _one_line_error(capsys, ["size", option, "/nonexistent/out.png"])
    assert f"{option}: /nonexistent is not an existing directory" in err


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("0:0.4", "expected START:STOP:COUNT"),
        ("a:0.4:10", "START and STOP must be numbers"),
        ("0:0.4:2.5", "COUNT must be a whole number"),
        ("0:0.4:0", "COUNT must be at least 1"),
        ("-0.1:0.4:10", "START must not be negative"),
        ("0.4:0.1:10", "STOP must not be less than START"),
        ("0:inf:10", "must be finite"),
        ("0.1:0.2:1", "one diameter needs START = STOP"),
        # Probe: LinAlgError / OverflowError, or hours of work.
        ("0:1e200:3", "STOP 1e+200 m is beyond the largest diameter, 10 m"),
        ("0:0.2:1000000000", "COUNT 1000000000 is more than the 10000 one study takes"),
    ],
)
def test_bad_diameters_exit_2(capsys: pytest.CaptureFixture[str], spec: str, message: str) -> None:
    # The = form, so that argparse does not read "-0.1:…" as an option.
    err = _one_line_error(capsys, ["size", f"--diameters={spec}"])
    assert message in err and spec in err


def test_one_diameter() -> None:
    np.testing.assert_array_equal(parse_diameters("0.1:0.1:1"), [0.1])
    with pytest.raises(UserError):
        parse_diameters("")


def test_negative_mass_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(params_to_toml(design_study()).replace("mass = 0.35", "mass = -0.35", 1))
    err = _one_line_error(capsys, ["size", "--params", str(path)])
    assert f"{path}: [pendulum] mass: must be positive" in err


def test_rotor_without_geometry_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A wheel given only as explicit mass and inertia has no disk to sweep."""
    shipped = Path(__file__).parents[1] / "hardware" / "params" / "rig.toml"
    path = tmp_path / "no-disk.toml"
    path.write_text("\n".join(
        line for line in shipped.read_text(encoding="utf-8").splitlines()
        if not line.startswith(("thickness", "density"))
    ) + "\n", encoding="utf-8")
    err = _one_line_error(capsys, ["size", "--params", str(path)])
    assert f"{path}: [flywheel] thickness, density: missing" in err


def test_bad_output_paths_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = ["size", "--diameters", "0.1:0.1:1", "--method", "linear"]
    err = _one_line_error(capsys, [*spec, "--plot", str(tmp_path / "curve.pdf")])
    assert "the plot is a PNG" in err
    missing = tmp_path / "no-such-dir" / "out.csv"
    err = _one_line_error(capsys, [*spec, "--csv", str(missing)])
    assert f"--csv: {missing.parent} is not an existing directory" in err


def test_bench_size_prints_figures_and_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    argv = ["bench", "size", "--diameters", "0:0.4:21", "--repeats", "1"]
    argv += ["--baseline-points", "2", "--baseline-repeats", "1", "--json", str(out)]
    assert main(argv) == 0
    figures = json.loads(out.read_text())
    assert figures["diameters"] == 21 and figures["baseline_diameters"] == [0.0, 0.4]
    assert figures["max_abs_difference_rad"] <= 2e-4
    assert all(figures[k] > 0 for k in ("linear_sweep_median_s", "ratio_per_diameter"))
    assert "ratio baseline / nonlinear" in capsys.readouterr().out
