"""``rwp-twin bench export``: the harness builds, steps the export natively and reports figures
(speed itself is a figure, never a pass/fail test)."""

from __future__ import annotations

import json
import shutil

import pytest

from rwp_twin.cli import main


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on PATH")
def test_bench_export_reports_a_step_cost(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "export", "--steps", "2000", "--repeats", "2", "--json", str(path)]) == 0
    figures = json.loads(path.read_text())
    assert figures["best_ns_per_step"] > 0 and figures["best_cpu_ns_per_step"] > 0
    assert figures["mean_ns_per_step"] >= figures["best_ns_per_step"]
    # The harness's trajectory is a balancing one: the controller is still balancing.
    assert figures["final_mode"] == 3
    assert "ns/step" in capsys.readouterr().out


def test_bench_export_refuses_a_silly_step_count(capsys):
    assert main(["bench", "export", "--steps", "0"]) == 2
    assert "--steps" in capsys.readouterr().err
