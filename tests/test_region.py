"""The catching region: the early-stopped map equals the full-horizon map at every cell,
an independent scipy simulation agrees at the cells next to the boundary, and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rwp_twin.cli import main
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.estimators import KIND_TRUE
from rwp_twin.params import Params, design_study, rig
from rwp_twin.region.map import catching_map
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.stop_rule import CAUGHT, LOST, cutoff_rule, design_stop_rule

THETA = np.linspace(-0.3, 0.3, 16)
THETA_DOT = np.linspace(-2.0, 2.0, 16)


def noisy(params: Params, bias: float = 0.0, noise: float = 0.0) -> Params:
    sensors = dataclasses.replace(params.sensors, pendulum_bias=bias, noise_std=noise)
    return dataclasses.replace(params, sensors=sensors)


CASES = {
    "rig-true": (rig(), "true"),
    "rig-homd-bias": (rig(), "homd-bias"),
    "rig-homd": (rig(), "homd"),
    "design-study-true": (design_study(), "true"),
    "rig-true-bias-noise": (noisy(rig(), bias=0.004, noise=2e-5), "true"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_early_map_equals_the_full_horizon_map_at_every_cell(case):
    params, estimator = CASES[case]
    early = catching_map(params, THETA, THETA_DOT, estimator=estimator)
    full = catching_map(params, THETA, THETA_DOT, estimator=estimator, early=False)
    assert early.caught.shape == (16, 16)
    assert 0 < full.caught.sum() < full.caught.size, "the grid must cross the boundary"
    mismatch = np.argwhere(early.caught != full.caught)
    assert mismatch.size == 0, f"cells (theta_dot i, theta j) that differ: {mismatch.tolist()}"
    np.testing.assert_array_equal(np.isnan(early.settle_time), np.isnan(full.settle_time))
    caught = full.caught
    np.testing.assert_allclose(early.settle_time[caught], full.settle_time[caught], rtol=0, atol=0)
    # The rule must actually decide: most cells stop well before the horizon.
    assert early.decided_early.mean() > 0.9
    assert early.steps_run.sum() < 0.25 * full.steps_run.sum()
    assert not full.decided_early.any()


def test_the_true_estimator_has_a_caught_certificate_and_every_caught_cell_uses_it():
    early = catching_map(rig(), THETA, THETA_DOT, estimator="true")
    assert early.rule.caught_on, early.rule.why_no_certificate
    # Every cell decided: caught ones by the certificate, the rest lost.
    assert early.decided_early.all()


def test_lost_test_fires_only_beyond_the_holdable_tilt_moving_out():
    params = rig()
    config = ControllerConfig.from_params(params, dt=1e-3)
    rule = design_stop_rule(params, config, 1e-3, KIND_TRUE, 0.01)
    hold = math.asin(abs(params.b1) * config.max_current / params.a1)
    result = run_batch(
        params, theta0=np.array([hold * 1.05, hold * 0.9]), theta_dot0=np.array([0.0, -1.0]),
        estimator="true", controller=config, duration=3.0, stop_rule=rule.vector,
    )
    assert result.verdict[0] == LOST and result.steps_run[0] == 0
    full = run_batch(params, theta0=hold * 1.05, estimator="true", controller=config,
                     duration=3.0)
    assert full.max_abs_theta[0] > config.tilt_limit, "the escape must reach the cut-off"
    assert result.verdict[1] in (CAUGHT, LOST)


def test_without_a_stop_rule_the_batch_runs_every_sample():
    result = run_batch(rig(), theta0=np.array([0.02, 0.5]), estimator="true", duration=1.5)
    assert (result.verdict == 0).all()
    assert (result.steps_run == result.steps).all()


def test_a_stop_rule_is_refused_outside_its_proof():
    params = rig()
    config = ControllerConfig.from_params(params, dt=1e-3)
    rule = design_stop_rule(params, config, 1e-3, KIND_TRUE, 0.01)
    with pytest.raises(ValueError, match="delay"):
        run_batch(params, theta0=0.01, estimator="true", delay_samples=1, stop_rule=rule.vector)
    with pytest.raises(ValueError, match="coulomb"):
        run_batch(params, theta0=0.01, estimator="true", coulomb_wheel=1e-3,
                  stop_rule=rule.vector)


def test_the_cutoff_rule_stops_only_past_the_cut_off_and_catches_as_the_full_horizon():
    """The cut-off rule needs no proof: with a Coulomb bearing, noise, a measurement delay
    and jitter (all outside the proved rule) a scenario is caught with it exactly when it
    is over the full horizon, and it stops only those whose tilt passed the cut-off."""
    from rwp_twin.params import FrictionLaw

    base = noisy(rig(), noise=2e-4)
    params = dataclasses.replace(base, friction=dataclasses.replace(
        base.friction, flywheel=FrictionLaw(law="viscous+coulomb+drag", coulomb=0.003,
                                             coulomb_speed=0.1, drag=2e-7)))
    config = ControllerConfig.from_params(params, dt=1e-3)
    theta, theta_dot = (g.ravel() for g in np.meshgrid(np.linspace(-0.3, 0.3, 6),
                                                       np.linspace(-2.0, 2.0, 4)))
    options = {"theta0": theta, "theta_dot0": theta_dot, "estimator": "homd-bias",
               "controller": config, "duration": 2.0, "delay_samples": 1, "jitter": 0.1}
    early = run_batch(params, stop_rule=cutoff_rule(config.tilt_limit), **options)
    full = run_batch(params, **options)

    def caught(result):
        return result.success & (result.max_abs_theta <= config.tilt_limit)

    np.testing.assert_array_equal(caught(early), caught(full))
    assert caught(full).any() and not caught(full).all()
    stopped = early.steps_run < early.steps
    assert stopped.any() and not (early.verdict == CAUGHT).any()
    np.testing.assert_array_equal(stopped, early.verdict == LOST)
    assert (full.max_abs_theta[stopped] > config.tilt_limit).all()
    assert (early.max_abs_theta[stopped] > config.tilt_limit).all()
    # Where it did not stop, it ran the full horizon to the same figures.
    np.testing.assert_array_equal(early.max_abs_theta[~stopped], full.max_abs_theta[~stopped])
    with pytest.raises(ValueError, match="tilt_limit"):
        cutoff_rule(0.0)


def _independent_outcome(params: Params, config: ControllerConfig, theta0: float,
                         theta_dot0: float, rate: float, horizon: float) -> bool:
    """Nonlinear plant by scipy's RK45 (tight tolerances), sampled LQR with the clamp, the
    cut-off, the pendulum encoder's quantisation and exact velocities: caught or not."""
    j, jr, mlg, k = params.J, params.rotor_inertia, params.ml * params.gravity, \
        params.motor.torque_constant
    step = 2 * math.pi / params.sensors.pendulum_cpr
    gains = np.asarray(config.K)

    def rhs(_t: float, s: np.ndarray, current: float) -> list[float]:
        theta, rate_, _wheel = s
        torque = k * current
        theta_ddot = (mlg * math.sin(theta) - torque) / j
        return [rate_, theta_ddot, torque / jr - theta_ddot]

    state = np.array([theta0, theta_dot0, 0.0])
    dt, samples = 1.0 / rate, round(horizon * rate)
    window = round(1.0 * rate)
    tilts = []
    for _ in range(samples):
        tilts.append(state[0])
        reading = step * math.floor(state[0] / step + 0.5)
        if abs(reading) > config.tilt_limit:
            current = 0.0
        else:
            command = -(gains[0] * reading + gains[1] * state[1] + gains[2] * state[2])
            current = min(max(command, -config.max_current), config.max_current)
        solution = solve_ivp(rhs, (0.0, dt), state, args=(current,), rtol=1e-11, atol=1e-13)
        state = solution.y[:, -1]
    tilts_a = np.abs(np.asarray(tilts))
    return bool(tilts_a.max() <= config.tilt_limit and (tilts_a[-window:] <= 0.01).all())


def test_cells_next_to_the_boundary_agree_with_an_independent_scipy_simulation():
    params, rate, horizon = rig(), 500.0, 2.5
    theta, theta_dot = np.linspace(-0.2, 0.2, 9), np.linspace(-1.0, 1.0, 5)
    result = catching_map(params, theta, theta_dot, estimator="true", rate=rate,
                          horizon=horizon)
    config = ControllerConfig.from_params(params, dt=1.0 / rate)
    caught = result.caught
    edge = caught ^ np.roll(caught, 1, axis=1) | caught ^ np.roll(caught, -1, axis=1)
    picks = [tuple(ix) for ix in np.argwhere(edge & caught)[:2]]
    picks += [tuple(ix) for ix in np.argwhere(edge & ~caught)[:2]]
    assert len(picks) == 4
    for i, jj in picks:
        expected = _independent_outcome(params, config, theta[jj], theta_dot[i], rate, horizon)
        assert caught[i, jj] == expected, (theta[jj], theta_dot[i])


def test_cli_writes_the_documented_json_and_a_plot(tmp_path, capsys):
    out, png = tmp_path / "map.json", tmp_path / "map.png"
    status = main(["region", "--preset", "rig", "--estimator", "true", "--theta", "-0.1:0.1:5",
                   "--theta-dot", "-0.5:0.5:3", "--horizon", "2", "--json", str(out),
                   "--plot", str(png)])
    assert status == 0
    data = json.loads(out.read_text())
    assert data["layout"] == "caught[i][j] is theta_dot[i], theta[j]"
    assert len(data["theta"]) == 5 and len(data["theta_dot"]) == 3
    assert np.asarray(data["caught"]).shape == (3, 5)
    assert np.asarray(data["settle_time"], dtype=float).shape == (3, 5)
    assert data["caught"][1][2] is True, "upright at rest is caught"
    assert png.stat().st_size > 10_000
    assert "caught:" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--theta", "0.3:-0.3:4"], "--theta: A must be below B"),
        (["--theta", "-0.3:0.3:1"], "--theta: N must be a whole number >= 2"),
        (["--theta-dot", "-1:inf:4"], "--theta-dot: A and B must be finite"),
        (["--theta", "-1:1"], "--theta: expected A:B:N"),
        (["--horizon", "0.5"], "--horizon"),
        (["--horizon", "nan"], "--horizon"),
        (["--rate", "0"], "--rate"),
        # Probe R4: a 1 Hz loop leaked numpy's RuntimeWarning lines; such a loop is no loop.
        (["--rate", "1"], "--rate: 1 Hz is outside [10, 100000] Hz"),
        # Probe R1: ≈ 3 h of work, refused up front unless asked for.
        (["--horizon", "60", "--theta", "-0.3:0.3:1000", "--theta-dot", "-2:2:1000"],
         "1000000 cells × 60 s × 1000 Hz is 6e+10 closed-loop samples, more than the 1e+09"),
    ],
)
def test_bad_options_give_one_line_errors(capsys, options, message):
    assert main(["region", *options]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_unknown_estimator_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["region", "--estimator", "kalman"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'kalman'" in capsys.readouterr().err


def test_the_map_is_the_balance_controllers_even_when_the_loop_swings_up():
    params = rig()
    config = ControllerConfig.from_params(params, dt=1e-3)
    swing = ControllerConfig.from_params(params, dt=1e-3, after_fall="swing-up")
    with pytest.raises(ValueError, match="balance controller"):
        design_stop_rule(params, swing, 1e-3, KIND_TRUE, 0.01)
    theta, theta_dot = np.linspace(-0.2, 0.2, 5), np.linspace(-1.0, 1.0, 3)
    a = catching_map(params, theta, theta_dot, estimator="true", controller=swing, horizon=2.0)
    b = catching_map(params, theta, theta_dot, estimator="true", controller=config, horizon=2.0)
    np.testing.assert_array_equal(a.caught, b.caught)


def test_a_slow_rate_map_prints_no_warning(capsys):
    """Probe R4's other half: at the slowest rate accepted nothing of numpy's leaks out."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["region", "--preset", "rig", "--rate", "10", "--theta", "-0.3:0.3:3",
                     "--theta-dot", "-2:2:3"]) == 0
    assert "Warning" not in capsys.readouterr().err


def test_map_is_point_symmetric_and_contains_upright():
    # Exact encoders, no bias: the loop is odd in (θ, θ̇), so is the map; over the whole
    # horizon (early=False) no stop rule enters. Moved here from test_batch.py with the
    # batch's copy of this map (catching_region), which is gone.
    sensors = dataclasses.replace(rig().sensors, pendulum_cpr=0, wheel_cpr=0)
    params = dataclasses.replace(rig(), sensors=sensors)
    grid = np.linspace(-0.3, 0.3, 13)
    region = catching_map(
        params, grid, np.linspace(-2.0, 2.0, 9), estimator="true", horizon=3.0, early=False
    )
    assert region.caught.shape == (9, 13)
    assert np.array_equal(region.caught, region.caught[::-1, ::-1])
    assert region.caught[4, 6]  # upright at rest
    assert not region.caught.all()
    assert np.isnan(region.settle_time[~region.caught]).all()
