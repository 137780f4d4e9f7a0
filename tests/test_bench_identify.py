"""``rwp-twin bench identify`` runs and reports its figures (no timing is asserted)."""

from __future__ import annotations

import json
from pathlib import Path

from rwp_twin.cli import main

DATA = Path(__file__).parent / "data" / "rig-2018"


def test_the_bench_reports_both_methods(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "identify", "--data", str(DATA / "vise-constant-0.5a.csv"),
            str(DATA / "vise-constant-0.25a.csv"), "--repeats", "1",
            "--baseline-simulations", "1", "--json", str(out)]
    assert main(argv) == 0
    figures = json.loads(out.read_text())
    assert figures["samples"] == 28683 + 28359  # data rows of the two files
    assert figures["full_fit_median_s"] > 0 and figures["simulation_solve_ivp_s"] > 0
    # The same equations by two integrators: the wheel turns 585 rad here, so 0.5 rad
    # is solve_ivp's rtol 1e-6 accumulated, far below the fit's misfit of about 1 rad.
    assert figures["simulations_largest_difference_rad"] < 0.5
    assert "solve_ivp" in capsys.readouterr().out


def test_the_bench_times_the_cross_validation_when_asked(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "identify", "--data", str(DATA / "vise-constant-0.5a.csv"),
            str(DATA / "vise-constant-0.25a.csv"), "--repeats", "1",
            "--baseline-simulations", "1", "--cross-validate", "--json", str(out)]
    assert main(argv) == 0
    figures = json.loads(out.read_text())
    assert figures["cross_validation_status"] == ["ok", "ok"]  # one refit per log
    assert figures["identify_cross_validate_s"] == (figures["full_fit_median_s"]
                                                    + figures["cross_validation_s"])
    assert "cross-validation: 2 refits" in capsys.readouterr().out
