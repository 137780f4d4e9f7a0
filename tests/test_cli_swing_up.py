"""``rwp-twin simulate --mode swing-up``, its Monte Carlo, and ``run --mode swing-up``."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from rwp_twin.cli import main


def test_simulate_swing_up_writes_the_mode_per_sample_and_when_balance_began(tmp_path, capsys):
    path = tmp_path / "run.json"
    args = ["simulate", "--preset", "rig", "--mode", "swing-up", "--theta0", "3.14159",
            "--duration", "12", "--json", str(path)]
    assert main(args) == 0
    data = json.loads(path.read_text())
    modes = data["controller_mode"]
    assert len(modes) == len(data["t"])
    assert modes[0] == "swing-up" and modes[-1] == "balance" and "catch" in modes
    first_balance = data["t"][modes.index("balance")]
    assert data["balance_start"] == pytest.approx(first_balance, abs=2e-3)
    assert data["balanced_from"] <= 10.0, "rig preset, 5 A: balanced within 10 s"
    theta = np.remainder(np.array(data["theta"]) + np.pi, 2 * np.pi) - np.pi
    assert np.abs(theta[-1000:]).max() < 0.02
    assert np.abs(data["wheel_speed"]).max() < 500.0, "never beyond the supervisor's limit"
    out = capsys.readouterr().out
    assert "controller modes   swing-up 0.00 s → catch" in out and "balance began" in out


def _monte_carlo(tmp_path, *options: str) -> dict:
    path = tmp_path / "mc.json"
    args = ["simulate", "--preset", "rig", "--mode", "swing-up", "--monte-carlo", "50",
            "--json", str(path), *options]
    assert main(args) == 0
    return json.loads(path.read_text())


def test_a_small_monte_carlo_balances_nearly_every_perturbed_plant(tmp_path):
    data = _monte_carlo(tmp_path)
    assert data["runs"] == 50 and data["spread"] == 0.1 and data["delay"] == 1
    assert data["noise"] == 1e-4
    assert data["success_rate"] >= 0.9, data["success_rate"]
    assert data["swing_up_time"]["max"] <= 15.0
    assert data["max_wheel_speed"] < 500.0
    assert sum(data["histogram"]["counts"]) == sum(data["success"])


def test_the_monte_carlo_floor_fails_a_law_that_aims_below_upright(tmp_path):
    data = _monte_carlo(tmp_path, "--target-energy", "0.9")
    assert data["success_rate"] < 0.9, "a swing-up short of upright must fail the floor"


def test_monte_carlo_swings_up_and_refuses_a_mode_that_never_does(capsys):
    # Its runs start hanging at rest: without --mode it is swing-up, and an explicit balance
    # or idle, which never leaves the bottom (a 0 % with no pumping before), is refused.
    for mode in ("balance", "idle"):
        assert main(["simulate", "--preset", "rig", "--mode", mode, "--monte-carlo", "2"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--monte-carlo" in err[0] and "--mode swing-up" in err[0], err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--catch-margin", "1.5"], "--catch-margin"),
        (["--target-energy", "-1"], "--target-energy"),
        (["--swing-gain", "nan"], "--swing-gain"),
        (["--monte-carlo", "0"], "--monte-carlo"),
        (["--monte-carlo", "5", "--spread", "0.7"], "--spread"),
    ],
)
def test_bad_swing_up_options_are_one_line_errors(args, message, capsys):
    assert main(["simulate", "--preset", "rig", "--mode", "swing-up", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.serial  # a 9 s real-time run (docs/testing.md)
def test_run_swings_up_on_the_simulated_plant_armed_throughout(tmp_path, capsys):
    path = tmp_path / "summary.json"
    args = ["run", "--preset", "rig", "--mode", "swing-up", "--theta0", "3.14159",
            "--duration", "9", "--no-status", "--rt-priority", "0",
            "--name", f"swing-cli-{os.getpid()}", "--json", str(path)]
    assert main(args) == 0
    summary = json.loads(path.read_text())
    final = summary["final"]
    trips = [e for e in summary["safety_events"] if e["what"] != "zero current on exit"]
    if any(e["what"] == "missed ticks" for e in trips):
        pytest.skip(f"the machine stalled the real-time loop: {trips[0]['reason']}")
    assert not trips, trips
    assert final["controller_mode"] == "balance"
    assert 0.0 < final["balance_start"] < 9.0
