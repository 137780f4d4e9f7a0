"""Batch runs: identical to single runs, independent of threads, catching-region symmetry."""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

from rwp_twin.batch import catching_region, run_batch
from rwp_twin.loop import ControlStep
from rwp_twin.metrics import loop_metrics
from rwp_twin.params import Params, rig
from rwp_twin.plant import SimulatedPlant
from rwp_twin.runner import ClosedLoop


def noisy_rig(**changes: float) -> Params:
    sensors = dataclasses.replace(rig().sensors, noise_std=1e-4, pendulum_bias=0.01, **changes)
    return dataclasses.replace(rig(), sensors=sensors)


def single_run(params: Params, seed_state: int, theta0: float, steps: int, **options):
    loop = ClosedLoop(
        SimulatedPlant(params, rng_seed=seed_state, **options), ControlStep(params, "homd-bias")
    )
    loop.reset(theta0=theta0)
    return loop, loop.run(steps)


def test_each_scenario_is_the_single_run_with_its_seed_stream():
    params, theta0 = noisy_rig(), np.array([0.05, -0.02, 0.08])
    result = run_batch(params, theta0=theta0, duration=2.0, seed=9, current_lag=5e-4)
    seeds = np.random.SeedSequence(9).generate_state(3, np.uint64)
    for i in range(3):
        loop, run = single_run(params, int(seeds[i]), theta0[i], 2000, current_lag=5e-4)
        metrics = loop_metrics(run)
        assert np.array_equal(result.final_state[i], loop.plant.state)
        assert np.array_equal(result.final_estimate[i], loop.step.estimate)
        assert result.max_abs_theta[i] == metrics.max_abs_theta
        assert result.settling_time[i] == pytest.approx(metrics.settling_time)
        assert result.steady_wheel_speed[i] == pytest.approx(metrics.steady_wheel_speed, 1e-12)
        assert result.rms_current[i] == pytest.approx(metrics.rms_current, 1e-12)
    assert result.scenario_steps == 6000


def test_parameter_sets_get_their_own_plant_and_controller():
    light, heavy = (
        rig(),
        dataclasses.replace(rig(), pendulum=dataclasses.replace(rig().pendulum, mass=0.9)),
    )
    result = run_batch([light, heavy, light], theta0=0.05, estimator="true", duration=1.0)
    assert np.array_equal(result.final_state[0], result.final_state[2])
    assert not np.array_equal(result.final_state[0], result.final_state[1])
    for i, params in ((0, light), (1, heavy)):
        loop = ClosedLoop(SimulatedPlant(params, rng_seed=0), ControlStep(params, "true"))
        loop.reset(theta0=0.05)
        loop.run(1000)
        assert result.final_state[i] == pytest.approx(loop.plant.state, abs=1e-12)


def test_results_do_not_depend_on_the_thread_count():
    params = noisy_rig()
    theta0 = np.linspace(-0.08, 0.08, 16)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run_batch(params, theta0=theta0, duration=0.5, seed=2)
    finally:
        numba.set_num_threads(threads)
    many = run_batch(params, theta0=theta0, duration=0.5, seed=2)
    assert np.array_equal(one.final_state, many.final_state)


def test_catching_region_is_point_symmetric_and_contains_upright():
    # Exact encoders, no bias: the loop is odd in (θ, θ̇), so is the region.
    sensors = dataclasses.replace(rig().sensors, pendulum_cpr=0, wheel_cpr=0)
    params = dataclasses.replace(rig(), sensors=sensors)
    grid = np.linspace(-0.3, 0.3, 13)
    region = catching_region(
        params, grid, np.linspace(-2.0, 2.0, 9), estimator="true", duration=3.0
    )
    assert region.success.shape == (9, 13)
    assert np.array_equal(region.success, region.success[::-1, ::-1])
    assert region.success[4, 6]  # upright at rest
    assert not region.success.all()
    assert np.isnan(region.settling_time[~region.success]).any()


def test_bad_batch_arguments():
    with pytest.raises(ValueError, match="different lengths"):
        run_batch(rig(), theta0=[0.0, 0.1], theta_dot0=[0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="theta0"):
        run_batch(rig(), theta0=[0.0, np.nan])
    with pytest.raises(ValueError, match="duration"):
        run_batch(rig(), duration=0.0)
