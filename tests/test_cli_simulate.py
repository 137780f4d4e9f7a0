"""``rwp-twin simulate``: output, JSON contents and option validation."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.estimators import ESTIMATOR_NAMES
from rwp_twin.params import params_to_toml, rig

HATS = ("theta_hat", "theta_dot_hat", "wheel_speed_hat", "bias_hat")


def simulate_json(tmp_path, *options: str) -> dict:
    path = tmp_path / "run.json"
    assert main(["simulate", *options, "--json", str(path)]) == 0
    return json.loads(path.read_text())


@pytest.mark.parametrize("estimator", list(ESTIMATOR_NAMES))
def test_every_estimator_runs_and_writes_its_estimates(tmp_path, capsys, estimator):
    data = simulate_json(
        tmp_path,
        "--preset",
        "rig",
        "--estimator",
        estimator,
        "--bias",
        "0.01",
        "--theta0",
        "0.05",
        "--duration",
        "1",
        "--rate",
        "500",
    )
    assert "predicted wheel" in capsys.readouterr().out
    n = len(data["t"])
    assert n == 500
    assert np.allclose(np.diff(data["t"]), 1 / 500)
    for key in ("theta", "theta_dot", "wheel_speed", "current"):
        assert len(data[key]) == n
    made = {
        "true": (),
        "homd": HATS[:3],
        "finite-difference": HATS[:3],
    }.get(estimator, HATS)
    assert tuple(h for h in HATS if h in data) == made
    assert set(data["metrics"]["convergence_time"]) == {h[:-4] for h in made}


def test_json_gains_and_predicted_wheel_speed(tmp_path):
    data = simulate_json(
        tmp_path,
        "--preset",
        "rig",
        "--estimator",
        "true",
        "--bias",
        "0.01",
        "--pendulum-cpr",
        "0",
        "--duration",
        "10",
        "--theta0",
        "0.05",
    )
    k1, _, k3 = data["K"]
    assert data["predicted_wheel_speed"] == pytest.approx(-0.01 * k1 / k3)
    assert data["metrics"]["steady_wheel_speed"] == pytest.approx(
        data["predicted_wheel_speed"], rel=1e-4
    )
    assert data["metrics"]["settling_time"] < 2.0


def test_parameter_file_and_direct_gains(tmp_path, capsys):
    heavier = dataclasses.replace(rig(), pendulum=dataclasses.replace(rig().pendulum, mass=0.7))
    path = tmp_path / "heavier.toml"
    path.write_text(params_to_toml(heavier))
    data = simulate_json(
        tmp_path,
        "--params",
        str(path),
        "--gains=-300,-44,-0.8",
        "--duration",
        "2",
        "--kick",
        "1.0:0.01",
        "--seed",
        "3",
        "--noise",
        "1e-4",
    )
    assert data["K"] == [-300.0, -44.0, -0.8]
    assert data["params"]["pendulum"]["mass"] == 0.7
    kicked = np.array(data["theta_dot"])
    assert abs(kicked[1000] - kicked[999]) > 0.2  # 0.01 N·m·s / J ≈ 0.3 rad/s


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--rate", "0"], "--rate"),
        (["--duration", "-1"], "--duration"),
        (["--duration", "0.001", "--rate", "1000"], "--duration"),
        (["--theta0", "nan"], "--theta0"),
        (["--theta0", "4"], "--theta0"),
        (["--noise", "-1"], "--noise"),
        (["--current-lag", "-0.1"], "--current-lag"),
        (["--delay", "-1"], "--delay"),
        (["--kick", "1.0"], "--kick"),
        (["--kick", "20:0.01"], "--kick"),
        (["--gains", "1,2"], "--gains"),
        (["--params", "/nonexistent.toml"], "no such parameter file"),
        # The probe's findings: MemoryError, int64 overflow, blame on the wrong field.
        (["--rate", "1e9"], "--rate: 1e+09 Hz is outside [10, 100000] Hz"),
        (["--duration", "1e7"], "more than the 2000000 one run may hold"),
        (["--delay", "1000000000"], "--delay: 1000000000 is outside [0, 1000] samples"),
        (["--wheel-cpr", str(2**63)], f"--wheel-cpr: {2**63} is outside [0, 16777216]"),
        (["--kick", "0.1:nan"], "--kick 0.1:nan: impulse: must be finite"),
        (["--kick", "-1:0.1"], "--kick -1:0.1: time: -1 s is outside [0, 10) s"),
        (["--kick", "1:9"], "--kick 1:9: impulse: 9 N·m·s is outside [-0.5, 0.5]"),
        (["--preset", "design-study", "--rate", "100", "--gains", "-16570,-3620,-7.586"],
         "--gains: K = (-16570, -3620, -7.586) is unstable at 100 Hz"),
        (["--json", "/nonexistent/x.json"], "--json: /nonexistent is not an existing directory"),
        (["--theta-dot0", "1e300"], "--theta-dot0: 1e+300 rad/s is outside"),
    ],
)
def test_bad_options_give_one_line_errors(capsys, options, message):
    assert main(["simulate", *options]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
