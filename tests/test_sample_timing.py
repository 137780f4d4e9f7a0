"""Uneven sampling in the fused runner and the batch: the estimators integrate measured time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rwp_twin.control.step import ControlStep
from rwp_twin.params import Params, rig
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.runner import ClosedLoop, sample_intervals, simulate

RATE = 1000.0
DT = 1.0 / RATE


def ideal(params: Params, **changes: float) -> Params:
    sensors = dataclasses.replace(
        params.sensors, pendulum_cpr=0, wheel_cpr=0, noise_std=0.0, **changes
    )
    return dataclasses.replace(params, sensors=sensors)


def test_fused_runner_with_uneven_intervals_is_the_python_tick_loop():
    params = dataclasses.replace(rig(), sensors=dataclasses.replace(rig().sensors,
                                                                      pendulum_bias=0.01))
    intervals = sample_intervals(400, DT, jitter=0.5, seed=7)
    intervals[200] = 6e-3  # a stall
    fused = ClosedLoop(SimulatedPlant(params, rng_seed=2), ControlStep(params, dt=DT))
    fused.reset(theta0=0.03)
    run = fused.run(400, intervals=intervals)
    ticked = ClosedLoop(SimulatedPlant(params, rng_seed=2), ControlStep(params, dt=DT))
    ticked.reset(theta0=0.03)
    commands = [ticked.tick(dt) for dt in intervals]
    np.testing.assert_array_equal(run.command, commands)
    np.testing.assert_allclose(run.t[1:], np.cumsum(intervals)[:-1], rtol=0, atol=1e-15)
    assert fused.step.last_time == pytest.approx(run.t[-1], abs=1e-15)


def test_first_sample_after_a_reset_holds_and_the_delay_line_holds_until_a_new_reading():
    """The reading the estimator was reset from is not integrated again; with a delay of d
    samples the first new reading arrives at sample d + 1."""
    for delay in (0, 2):
        run = simulate(rig(), theta0=0.03, duration=0.01, delay_samples=delay)
        assert np.all(run.command[: delay + 1] == 0.0)
        assert np.all(np.isnan(run.estimate[: delay + 1]))
        assert run.command[delay + 1] != 0.0


def velocity_error(run) -> float:
    late = slice(len(run.t) // 2, None)
    return float(np.sqrt(np.mean((run.estimate[late, 1] - run.theta_dot[late]) ** 2)))


def test_jittered_sampling_estimates_as_well_as_even_sampling():
    """The authors' rig sampled at 0.28–0.76 ms for a nominal 0.5 ms (jitter ≈ 0.5): with
    the measured spacing the HOMD's θ̇ error stays that of even sampling (within 30 %), and
    the loop settles the same way."""
    params = ideal(rig(), pendulum_bias=0.01)
    even = simulate(params, estimator="homd-bias", theta0=0.05, duration=6.0)
    uneven = simulate(params, estimator="homd-bias", theta0=0.05, duration=6.0, jitter=0.5)
    assert np.ptp(np.diff(uneven.t)) > 0.9 * DT  # really uneven: 0.5 … 1.5 ms
    assert velocity_error(uneven) < 1.3 * velocity_error(even) + 1e-4
    assert uneven.estimate[-1, 3] == pytest.approx(0.01, rel=0.05)
    assert np.max(np.abs(uneven.theta[-1000:])) < 2e-3


def test_batch_jitter_runs_each_scenario_on_its_own_uneven_clock():
    params = ideal(rig())
    theta0 = np.linspace(-0.04, 0.04, 6)
    even = run_batch(params, theta0=theta0, duration=3.0)
    jittered = run_batch(params, theta0=theta0, duration=3.0, jitter=0.5)
    again = run_batch(params, theta0=theta0, duration=3.0, jitter=0.5)
    assert even.success.all() and jittered.success.all()
    np.testing.assert_array_equal(jittered.settling_time, again.settling_time)
    # Settling times are times on each scenario's own clock, close to the even ones.
    assert not np.array_equal(jittered.settling_time, even.settling_time)
    np.testing.assert_allclose(jittered.settling_time, even.settling_time, atol=0.05)


def test_bad_jitter_is_refused_with_its_range():
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match=r"jitter must be a fraction in \[0, 1\)"):
            simulate(rig(), duration=0.01, jitter=bad)
        with pytest.raises(ValueError, match=r"jitter must be a fraction in \[0, 1\)"):
            run_batch(rig(), duration=0.01, jitter=bad)


def test_estimator_objects_step_with_a_given_interval():
    """The validated classes take the measured interval too: one 3 ms step is the kernel's
    3 ms step, not the nominal 1 ms one."""
    from rwp_twin.estimators import HomogeneousDifferentiator, make_estimator

    estimator, nominal = make_estimator("homd", rig(), DT), make_estimator("homd", rig(), DT)
    for e in (estimator, nominal):
        e.reset(0.0, 0.0)
    stepped = estimator.step(0.003, 0.0, 0.0, dt=3e-3)
    assert not np.array_equal(stepped, nominal.step(0.003, 0.0, 0.0))
    differentiator = HomogeneousDifferentiator(DT)
    differentiator.reset(0.0)
    # Exact on a ramp of slope 1 once converged, whatever the spacing of the samples.
    t = 0.0
    for h in sample_intervals(3000, DT, jitter=0.5, seed=1):
        t += h
        x = differentiator.step(t, dt=h)
    assert x[1] == pytest.approx(1.0, abs=1e-6)
