"""Diagnostics of a fit: the whiteness tests against known signals, the friction curves
against the model's own law, and identify's --json/--plot/--out carrying them and the
covariance."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.identify import model
from rwp_twin.identify.diagnostics import (
    _correlations,
    bearing_torque,
    pivot_torque,
    steady_points,
)
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import LUMPED_NAMES, Lumped
from rwp_twin.params import load_params

TRUE = Lumped(a1=48.9, b1=-1.49, b2=30.6, pendulum_viscous=0.044, pendulum_coulomb=0.05,
              wheel_viscous=0.012, wheel_coulomb=2.4)
K = 0.0369


def test_white_residuals_independent_of_the_input_pass_both_tests():
    """At 95 % each test fails one seed in twenty: of 40 seeds, the number failing is
    Binomial(40, 0.05), mean 2; more than 8 has probability below 1e-4."""
    failures = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        e, u = rng.normal(size=2000), rng.normal(size=2000)
        found = _correlations(e, u, 30)
        assert found["autocorrelation"][0] == pytest.approx(1.0)
        assert found["band"] == pytest.approx(1.96 / math.sqrt(2000), rel=1e-3)
        failures += (not found["white"]) + (not found["independent"])
    assert failures <= 8


def test_a_coloured_residual_and_a_missed_input_dynamic_are_caught():
    rng = np.random.default_rng(1)
    u = rng.normal(size=3000)
    noise = rng.normal(size=3000)
    coloured = np.empty(3000)
    coloured[0] = noise[0]
    for i in range(1, 3000):  # AR(1), ρ(1) = 0.5
        coloured[i] = 0.5 * coloured[i - 1] + noise[i]
    found = _correlations(coloured, u, 20)
    assert not found["white"] and found["independent"]
    assert found["autocorrelation"][1] == pytest.approx(0.5, abs=0.05)
    # The residual is the input 3 samples late: the cross-correlation peaks at lag +3.
    late = np.concatenate([np.zeros(3), u[:-3]]) + 0.1 * noise
    found = _correlations(late, u, 20)
    cross = np.array(found["cross_correlation"])
    assert int(np.argmax(cross)) - 20 == 3 and cross.max() > 0.95
    assert not found["independent"]


def test_the_friction_curves_are_the_models_law():
    p = TRUE.vector()
    speed = np.linspace(-150, 150, 31)
    bearing = K * (TRUE.wheel_viscous * speed + TRUE.wheel_coulomb
                   * np.tanh(speed / model.WHEEL_COULOMB_SPEED)) / TRUE.b2
    np.testing.assert_allclose(bearing_torque(p, speed, K), bearing, rtol=1e-12, atol=1e-15)
    j = -K / TRUE.b1
    pivot = j * (TRUE.pendulum_viscous * speed + TRUE.pendulum_coulomb
                 * np.tanh(speed / model.PENDULUM_COULOMB_SPEED))
    np.testing.assert_allclose(pivot_torque(p, speed, K), pivot, rtol=1e-12, atol=1e-15)


def clamped(current: float, seconds: float, friction: Lumped) -> Log:
    t = np.arange(0.0, seconds, 5e-4)
    x = model.simulate(friction.vector(), model.CLAMPED, t, np.full_like(t, current),
                       np.zeros(4), 4)
    return Log(file=f"vise-{current}", t=t, current=np.full_like(t, current), wheel=x[:, 2],
               theta=np.zeros_like(t))


@pytest.mark.parametrize("seconds", [10.0, 120.0])
def test_a_clamped_runs_point_lies_on_the_law_steady_or_not(seconds):
    """θ̈_r = (b1 + b2)·(I − f_r) clamped: k·(I − ω̇/(b1 + b2)) is the friction torque at ω
    whether the wheel has settled (120 s, nine time constants: ω̇ ≈ 0) or still accelerates
    (10 s); the quadratic fit over the last 2 s, read at its middle, errs by the spin-up's
    curvature to second order in 2 s over its 13 s time constant: ~1e-3 of the current's
    torque (which the ω̇ term cuts by half at 10 s, hence 2e-3 relative to the torque)."""
    law = Lumped(**{**TRUE.as_dict(), "wheel_viscous": 0.08})
    points = steady_points([clamped(0.5, seconds, law)], law.vector(), K)
    assert len(points) == 1
    point = points[0]
    expected = bearing_torque(law.vector(), np.array([point["speed"]]), K)[0]
    assert point["torque"] == pytest.approx(expected, rel=2e-3)
    if seconds == 120.0:
        assert abs(point["acceleration"]) < 0.01
        assert point["torque"] == pytest.approx(K * 0.5, rel=2e-3)


def _write_csv(path, t, current, wheel, theta):
    rows = np.column_stack([t, current, current, wheel, theta])
    np.savetxt(path, rows, delimiter=",", fmt="%.9f", comments="",
               header="time(s),reference current(A),current(A),rw angle(rad),"
                      "pendulum angle(rad)")


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """identify on a noisy synthetic chirp and a clamped run, with every output."""
    folder = tmp_path_factory.mktemp("identify")
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 4.0, 0.002)
    current = 3.0 * np.sin(2 * math.pi * (0.5 * t + 0.4 * t**2))
    x = model.simulate(TRUE.vector(), model.FREE, t, current, np.array([-math.pi, 0, 0, 0]), 8)
    _write_csv(folder / "chirp.csv", t, current, x[:, 2] + rng.normal(0, 0.05, len(t)),
               x[:, 0] + rng.normal(0, 5e-4, len(t)))
    log = clamped(0.5, 4.0, TRUE)
    _write_csv(folder / "vise.csv", log.t, log.current, log.wheel, log.theta)
    outputs = {"json": folder / "fit.json", "out": folder / "twin.toml",
               "plot": folder / "fit.png"}
    assert main(["identify", str(folder / "chirp.csv"), str(folder / "vise.csv"),
                 "--json", str(outputs["json"]), "--out", str(outputs["out"]),
                 "--plot", str(outputs["plot"])]) == 0
    return outputs


def test_identify_json_has_the_covariance_and_the_diagnostics(identified):
    data = json.loads(identified["json"].read_text())
    names, cov = data["names"], np.array(data["covariance"])
    assert names and set(names) <= set(LUMPED_NAMES)
    assert cov.shape == (len(names), len(names))
    np.testing.assert_allclose(cov, cov.T, rtol=1e-12)
    for i, name in enumerate(names):
        assert math.sqrt(cov[i, i]) == pytest.approx(data["stderr"][name], rel=1e-9)
    whiteness = data["diagnostics"]["whiteness"]
    assert [Path(w["file"]).name for w in whiteness] == ["chirp.csv", "vise.csv"]
    assert set(whiteness[0]) >= {"theta", "wheel", "lags", "lag_seconds", "samples"}
    assert "theta" not in whiteness[1]  # clamped: the wheel only
    assert whiteness[0]["theta"]["status"] == "ok"
    friction = data["diagnostics"]["friction"]
    assert len(friction["steady_points"]) == 1
    assert len(friction["bearing"]["speed"]) == len(friction["bearing"]["torque"])


def test_identify_out_carries_the_same_table(identified):
    data = json.loads(identified["json"].read_text())
    table = load_params(identified["out"]).uncertainty
    assert table is not None and list(table.names) == data["names"]
    np.testing.assert_allclose(np.array(table.covariance), np.array(data["covariance"]),
                               rtol=1e-12)
    assert list(table.values) == pytest.approx([data["lumped"][n] for n in data["names"]])


def test_identify_plot_has_the_diagnostic_panels(identified):
    from PIL import Image

    with Image.open(identified["plot"]) as image:
        width, height = image.size
    # Five panels a row (fit traces, autocorrelation, cross-correlation), a row per log and
    # one for the friction laws: 5 × 5 in by 3 × 3 in at 80 dpi.
    assert (width, height) == (2000, 720)
