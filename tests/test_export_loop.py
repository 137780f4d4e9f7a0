"""``simulate --controller c:DIR``: the exported C as the loop step, same plant, same JSON."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rwp_twin.cli import main

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None, reason="no gcc on PATH: the export cannot be compiled"
)

RUN = ["simulate", "--preset", "rig", "--theta0", "0.05", "--bias", "0.01", "--duration", "3",
       "--kick", "1.5:0.01"]


def test_the_c_controller_runs_the_python_steps_loop(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "c", "--preset", "rig", "--out", str(out)]) == 0
    python, c = tmp_path / "python.json", tmp_path / "c.json"
    assert main([*RUN, "--json", str(python)]) == 0
    assert main([*RUN, "--controller", f"c:{out}", "--json", str(c)]) == 0
    a, b = json.loads(python.read_text()), json.loads(c.read_text())
    assert set(a) == set(b)
    assert b["controller"] == f"c:{out}" and a["controller"] == "python"
    # The supervisor of the C never trips on this loop and clamps where the controller
    # does, so the commands are the Python step's (the lockstep proves the rest).
    assert np.max(np.abs(np.array(a["command"]) - np.array(b["command"]))) <= 1e-9
    assert np.max(np.abs(np.array(a["theta"]) - np.array(b["theta"]))) <= 1e-9
    assert a["metrics"]["settling_time"] == pytest.approx(b["metrics"]["settling_time"])


@pytest.mark.parametrize(
    ("controller", "message"),
    [
        ("python", "--controller: expected c:DIR"),
        ("c:/nonexistent-folder", "is not a folder"),
    ],
)
def test_bad_controller_is_one_line(capsys, controller, message):
    assert main([*RUN, "--controller", controller]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_the_rate_must_be_the_exports(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "c", "--rate", "500", "--out", str(out)]) == 0
    assert main([*RUN, "--controller", f"c:{out}"]) == 2
    assert "the export runs at 500 Hz, not --rate 1000" in capsys.readouterr().err
