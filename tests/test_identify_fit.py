"""The lumped model against the project's physics, the fit on synthetic logs with known
constants, and the fit on the authors' real logs against the issue's targets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rwp_twin.identify import model
from rwp_twin.identify.fit import FIT_STEP, Prepared, fit, fit_current_lag, misfit, thinned
from rwp_twin.identify.logs import Log, read_log
from rwp_twin.identify.model import Lumped
from rwp_twin.identify.physical import coulomb_torques, lumped_of, params_of
from rwp_twin.identify.validate import predict
from rwp_twin.model import derivative_current
from rwp_twin.params import rig
from rwp_twin.plant.kernels import constants_of, mechanics_derivative
from rwp_twin.plant.simulated import plant_params

DATA = Path(__file__).parent / "data" / "rig-2018"
TRUE = Lumped(a1=48.9, b1=-1.49, b2=30.6, pendulum_viscous=0.044, pendulum_coulomb=0.05,
              wheel_viscous=0.012, wheel_coulomb=2.4)
"""Constants close to what the authors' logs give, Coulomb at both joints."""


def chirp(t: np.ndarray, amplitude: float = 5.0, f0: float = 0.5, f1: float = 3.0) -> np.ndarray:
    duration = t[-1] - t[0]
    phase = 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t**2)
    return amplitude * np.sin(phase)


def synthetic(p: Lumped, kind: str, t: np.ndarray, current: np.ndarray, *, quantise: bool,
              name: str) -> Log:
    """A log simulated with ``p`` (optionally quantised like the authors' encoders)."""
    kind_id = model.CLAMPED if kind == "clamped" else model.FREE
    theta0 = 0.0 if kind == "clamped" else -math.pi
    x = model.simulate(p.vector(), kind_id, t, current, np.array([theta0, 0, 0, 0]),
                       model.substeps_for(p.vector(), float(np.max(np.diff(t)))) * 4)
    theta, wheel = x[:, 0], x[:, 2]
    if quantise:
        theta = np.round(theta / (2 * math.pi / 10000)) * (2 * math.pi / 10000)
        wheel = np.round(wheel / (2 * math.pi / 48)) * (2 * math.pi / 48)
    return Log(file=name, t=t, current=current, wheel=wheel, theta=theta)


def test_the_simulator_matches_solve_ivp_of_its_own_equations():
    t = np.arange(0, 3.0, 0.002)
    current = chirp(t)
    p = TRUE.vector()

    def rhs(time, y):
        return model.derivative(p, model.FREE, y, float(np.interp(time, t, current)))

    ref = solve_ivp(rhs, (0, t[-1]), [-math.pi, 0, 0, 0], t_eval=t, method="DOP853",
                    rtol=1e-11, atol=1e-11, max_step=2e-4)
    steps = model.substeps_for(p, 0.002)
    # The fit's step: 1e-5 rad over 3 s of swing is 1/60 of the pendulum encoder's count.
    # Eight times finer it must converge to the same equations (RK4: ≈ 8⁴ smaller).
    for factor, tolerance in ((1, 1e-5), (8, 1e-9)):
        x = model.simulate(p, model.FREE, t, current, np.array([-math.pi, 0, 0, 0]),
                           steps * factor)
        assert np.max(np.abs(x[:, 0] - ref.y[0])) < tolerance, factor
        assert np.max(np.abs(x[:, 2] - ref.y[2])) < tolerance, factor


def test_the_lumped_form_is_the_projects_physics():
    base = rig()
    params = params_of(TRUE, base)
    tau_p, tau_r = coulomb_torques(TRUE, params.motor.torque_constant)
    p_plant = plant_params(params, coulomb_pendulum=tau_p, coulomb_wheel=tau_r)
    c = constants_of(p_plant)
    rng = np.random.default_rng(1)
    for _ in range(50):
        # Speeds far outside both tanh zones, where the two smoothings agree to 1e-15.
        theta, thd = rng.uniform(-4, 4), rng.choice([-1, 1]) * rng.uniform(1, 5)
        wd, current = rng.choice([-1, 1]) * rng.uniform(5, 300), rng.uniform(-5, 5)
        wdd_plant, thdd_plant = mechanics_derivative(c, p_plant, theta, thd, wd, current)
        d = model.derivative(TRUE.vector(), model.FREE, np.array([theta, thd, 0.0, wd]),
                             current)
        assert d[1] == pytest.approx(thdd_plant, rel=1e-9, abs=1e-9)
        assert d[3] == pytest.approx(wdd_plant, rel=1e-9, abs=1e-9)
        viscous = Lumped(TRUE.a1, TRUE.b1, TRUE.b2, TRUE.pendulum_viscous, 0.0,
                         TRUE.wheel_viscous, 0.0)
        seed = derivative_current(params, np.array([0.0, theta, wd, thd]), current)
        d = model.derivative(viscous.vector(), model.FREE, np.array([theta, thd, 0.0, wd]),
                             current)
        assert d[1] == pytest.approx(seed[3], rel=1e-9, abs=1e-9)
        assert d[3] == pytest.approx(seed[2], rel=1e-9, abs=1e-9)


def test_the_written_parameters_give_back_the_lumped_constants():
    params = params_of(TRUE, rig())
    back = lumped_of(params)
    for name in ("a1", "b1", "b2", "pendulum_viscous", "wheel_viscous"):
        assert getattr(back, name) == pytest.approx(getattr(TRUE, name), rel=1e-12)
    assert params.flywheel.total_mass == rig().flywheel.total_mass  # weighed, kept
    assert params.pendulum.mass == rig().pendulum.mass
    # Twice the torque constant doubles J: the weighed pendulum mass cannot carry it, the
    # base's centre-of-mass distance is kept instead, and the constants still come back.
    heavy = params_of(TRUE, rig(), torque_constant=2 * rig().motor.torque_constant)
    assert heavy.pendulum.com_distance == rig().pendulum.com_distance
    back = lumped_of(heavy)
    for name in ("a1", "b1", "b2", "pendulum_viscous", "wheel_viscous"):
        assert getattr(back, name) == pytest.approx(getattr(TRUE, name), rel=1e-12)


@pytest.fixture(scope="module")
def synthetic_logs() -> list[Log]:
    t = np.arange(0, 10.0, 0.002)
    logs = [synthetic(TRUE, "free-swing", t, chirp(t), quantise=True, name="chirp")]
    rng = np.random.default_rng(7)
    for amps in (0.25, 0.5, 0.625):
        tv = np.cumsum(rng.uniform(2.8e-4, 7.6e-4, 14000))
        tv -= tv[0]
        logs.append(synthetic(TRUE, "clamped", tv, np.full_like(tv, amps), quantise=True,
                              name=f"vise-{amps}"))
    return logs


def test_known_constants_are_recovered_from_quantised_logs(synthetic_logs):
    prior = Lumped(49.86, -1.391, 30.96)  # the rig preset: 2–8 % off
    result = fit(synthetic_logs, prior)
    # Quantisation (6e-4 rad, 0.13 rad) is the only error: the lumped constants the
    # control needs come back within 0.5 %, the frictions within 5 % (issue target: 2 %).
    for name in ("a1", "b1", "b2"):
        assert getattr(result.lumped, name) == pytest.approx(getattr(TRUE, name), rel=5e-3)
    for name in ("pendulum_viscous", "wheel_viscous", "wheel_coulomb"):
        assert getattr(result.lumped, name) == pytest.approx(getattr(TRUE, name), rel=5e-2)
    assert result.not_identifiable == []
    # The drag terms are not in the default structure (viscous + Coulomb): no error for them.
    assert result.absent == ["pendulum_drag", "wheel_drag"]
    assert all(e is not None and e > 0 for n, e in result.stderr.items() if n not in result.absent)
    assert all(result.stderr[n] is None for n in result.absent)


def test_clamped_runs_alone_say_what_they_cannot_determine(synthetic_logs):
    result = fit(synthetic_logs[1:], Lumped(49.86, TRUE.b1, 30.0))
    assert set(result.not_identifiable) == {"a1", "b1", "pendulum_viscous", "pendulum_coulomb"}
    assert result.stderr["a1"] is None
    # With b1 right, the wheel alone gives b2 through k/J_r = b1 + b2 (0.5 %: quantisation).
    assert result.lumped.b2 == pytest.approx(TRUE.b2, rel=5e-3)


def test_a_fixed_constant_stays_and_has_no_error(synthetic_logs):
    result = fit(synthetic_logs[:1], Lumped(49.86, -1.391, 30.96), {"pendulum_coulomb": 0.05})
    assert result.lumped.pendulum_coulomb == 0.05 and result.stderr["pendulum_coulomb"] is None


def test_the_current_loop_lag_is_recovered():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(2e-4, 8e-4, 5000))
    reference = np.where((t % 0.2) < 0.1, 2.0, -1.0)
    tau = 0.004
    current = np.empty_like(t)
    current[0] = 0.0
    for i in range(len(t) - 1):
        current[i + 1] = reference[i] + (current[i] - reference[i]) * math.exp(
            -(t[i + 1] - t[i]) / tau)
    log = Log("lag", t, current + rng.normal(0, 0.01, len(t)), t * 0, t * 0, reference)
    lag, err = fit_current_lag([log])
    assert lag == pytest.approx(tau, rel=0.02)  # 1 % noise on the current
    assert err is not None and err < 0.01 * tau


@pytest.fixture(scope="module")
def real_fit():
    logs = [read_log(DATA / name) for name in (
        "chirp-a.csv", "vise-constant-0.25a.csv", "vise-constant-0.5a.csv",
        "vise-constant-0.625a.csv")]
    return fit(logs, lumped_of(rig()))


def test_the_real_logs_give_the_constants_design_md_reports(real_fit):
    lumped = real_fit.lumped
    # docs/design.md §8: equation error on smoothed derivatives gives a1 48.5–48.8,
    # b1 −1.48 … −1.57, b2 30.8–31.4; output error lands at the edge of those ranges.
    assert 48.4 < lumped.a1 < 49.2
    assert -1.57 < lumped.b1 < -1.45
    assert 30.0 < lumped.b2 < 31.6
    assert real_fit.current_lag == pytest.approx(0.0059, rel=0.2)  # the drive's current loop


def test_the_held_out_chirp_meets_the_issue_targets(real_fit):
    held_out = read_log(DATA / "chirp-b.csv")
    prediction = predict(held_out, real_fit.lumped)
    preset = misfit(Prepared.of(held_out), lumped_of(rig()).vector())
    assert 0.2 < preset["theta_rms"] < 0.24  # the issue's 0.22 rad for the rig preset
    # Targets: no worse than the plain five-constant fit (0.038 rad, wheel 11 rad) and at
    # most a third of the preset's.
    assert prediction["theta_rms"] <= 0.038
    assert prediction["theta_rms"] <= preset["theta_rms"] / 3
    assert prediction["wheel_rms"] <= 11.0
    assert prediction["wheel_angle"][0] == 0.0
    assert len(prediction["theta"]) == len(held_out.t)


def test_the_vise_runs_wheel_angle_is_predicted(real_fit):
    for row in real_fit.rms()[1:]:
        # The wheel turns 235–755 rad in these runs; a few radians is a fraction of a percent.
        assert row["kind"] == "clamped" and row["wheel_rms"] < 3.0


def test_thinning_keeps_the_impulse_and_the_spacing():
    log = read_log(DATA / "vise-constant-0.5a.csv")
    thin = thinned(log, FIT_STEP)
    # The first raw sample at or after each millisecond: gaps within one raw step of it.
    gaps = np.diff(thin.t)
    raw = float(np.max(np.diff(log.t)))
    assert FIT_STEP - raw <= gaps.min() and gaps.max() <= FIT_STEP + raw
    assert thin.t[0] == log.t[0] and thin.t[-1] == log.t[-1]
    # The charge ∫I dt is what spins the wheel up: trapezoids on both grids agree to
    # 1e-4 relative (the current's 3 kHz ripple is what thinning averages away).
    charge = np.trapezoid(log.current, log.t)
    assert np.trapezoid(thin.current, thin.t) == pytest.approx(charge, rel=1e-4)
