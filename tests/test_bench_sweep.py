"""``rwp-twin bench sweep`` end to end on a small study: figures, not speed (benchmarks are
not pass/fail tests on a shared machine)."""

from __future__ import annotations

import json

import pytest

from rwp_twin.cli import main


def test_bench_sweep_alternates_the_halves_and_reports_medians_of_identical_studies(tmp_path,
                                                                                   capsys):
    out = tmp_path / "bench.json"
    status = main(["bench", "sweep", "--scenarios", "24", "--duration", "0.2", "--rate", "200",
                   "--workers", "2", "--repeats", "2", "--chunk-size", "6", "--json", str(out)])
    assert status == 0
    figures = json.loads(out.read_text())
    assert figures["scenarios"] == 24 and figures["chunks"] == 4 and figures["repeats"] == 2
    assert figures["identical"] is True, "the study and the bare kernel must agree per scenario"
    assert len(figures["batch_seconds"]) == len(figures["dask_seconds"]) == 2
    steps = 24 * figures["steps_per_scenario"]
    assert figures["steps_per_scenario"] == 40
    batch = sorted(figures["batch_seconds"])
    assert figures["batch_scenario_steps_per_s"] == pytest.approx(steps / (sum(batch) / 2))
    assert figures["ratio"] == pytest.approx(
        figures["dask_scenario_steps_per_s"] / figures["batch_scenario_steps_per_s"])
    printed = capsys.readouterr().out
    assert printed.count("run ") == 2 and "medians:" in printed


def test_bench_sweep_refuses_a_bad_count(capsys):
    assert main(["bench", "sweep", "--repeats", "0"]) == 2
    assert "--repeats: must be >= 1" in capsys.readouterr().err
