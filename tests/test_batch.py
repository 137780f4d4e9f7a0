"""Batch runs: identical to single runs, independent of threads, catching-region symmetry."""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.step import ControlStep
from rwp_twin.estimators import make_estimator
from rwp_twin.params import Params, rig
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.metrics import loop_metrics
from rwp_twin.sim.runner import ClosedLoop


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
        wheel = np.abs(np.append(run.state[:, 2], loop.plant.state[2]))
        assert result.max_wheel_speed[i] == wheel.max()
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


def test_bad_batch_arguments():
    with pytest.raises(ValueError, match="different lengths"):
        run_batch(rig(), theta0=[0.0, 0.1], theta_dot0=[0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="theta0"):
        run_batch(rig(), theta0=[0.0, np.nan])
    with pytest.raises(ValueError, match="duration"):
        run_batch(rig(), duration=0.0)


def test_noise_seeds_make_a_scenario_independent_of_its_batch():
    params, theta0 = noisy_rig(), np.array([0.05, -0.02, 0.08, 0.01])
    seeds = np.array([11, 2**63 + 5, 7, 123456789], dtype=np.uint64)
    whole = run_batch(params, theta0=theta0, duration=0.5, noise_seeds=seeds)
    for i in (3, 1):
        alone = run_batch(params, theta0=theta0[i], duration=0.5, noise_seeds=seeds[i : i + 1])
        assert np.array_equal(alone.final_state[0], whole.final_state[i])
    loop, _ = single_run(params, int(seeds[1]), theta0[1], 500)
    assert np.array_equal(whole.final_state[1], loop.plant.state)
    with pytest.raises(ValueError, match="noise_seeds must be 4 integers"):
        run_batch(params, theta0=theta0, duration=0.5, noise_seeds=[1, 2])


def test_per_scenario_estimators_and_controllers_are_used_as_given():
    # The controller designed on a model 20 % heavier than the plant: model error.
    plant = rig()
    model = dataclasses.replace(plant, pendulum=dataclasses.replace(plant.pendulum, mass=0.7))
    ctrl = [ControllerConfig.from_params(p, dt=1e-3) for p in (plant, model)]
    est = [make_estimator("homd-bias", p, 1e-3) for p in (plant, model)]
    mixed = run_batch(plant, theta0=0.05, estimator=est, controller=ctrl, duration=1.0)
    seeds = np.random.SeedSequence(0).generate_state(2, np.uint64)
    for i, design in enumerate((plant, model)):
        loop = ClosedLoop(
            SimulatedPlant(plant, rng_seed=int(seeds[i])),
            ControlStep(design, "homd-bias", controller=ctrl[i]),
        )
        loop.reset(theta0=0.05)
        loop.run(1000)
        assert np.array_equal(mixed.final_state[i], loop.plant.state)
    assert not np.array_equal(mixed.final_state[0], mixed.final_state[1])
    with pytest.raises(ValueError, match=r"different lengths: \[2, 3\]"):
        run_batch(plant, theta0=[0.0, 0.1, 0.2], controller=ctrl, duration=0.1)


def _figures(result) -> dict:
    return {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}


@pytest.mark.parametrize("stop", [False, True])
def test_a_batch_in_chunks_of_one_sample_is_the_batch_in_one_call_to_the_last_bit(
    monkeypatch, stop
):
    """Chunked to stop on Ctrl-C within a second (probe R1, R2): the carry holds everything
    the loop keeps between samples, so how the samples are cut changes no bit of the result,
    with and without a stop rule, across blocks of scenarios."""
    import rwp_twin.sim.batch as batch
    from rwp_twin.sim.stop_rule import design_stop_rule

    params = noisy_rig()
    theta = np.linspace(-0.25, 0.25, 7)
    options = dict(theta0=theta, theta_dot0=-2.0 * theta, rate=100.0, duration=1.5, seed=5)
    if stop:
        config = ControllerConfig.from_params(params, dt=1 / 100.0)
        kind = int(make_estimator("homd-bias", params, 1 / 100.0).kind)
        options["stop_rule"] = design_stop_rule(params, config, 1 / 100.0, kind, 0.02).vector
        options["controller"] = config
    else:
        options["jitter"] = 0.3
    whole = run_batch(params, chunk_seconds=1e9, **options)
    monkeypatch.setattr(batch, "BLOCK_ROWS", 3)  # blocks of 3, 3 and 1 scenarios
    monkeypatch.setattr(batch, "FIRST_CHUNK_SAMPLES", 1)  # and one sample per call
    seen: list[float] = []
    cut = run_batch(params, chunk_seconds=1e-12, progress=seen.append, **options)
    for name, value in _figures(whole).items():
        np.testing.assert_array_equal(getattr(cut, name), value, err_msg=name)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    if not stop:
        assert len(seen) == 151 * 3, "one call per sample per block (chunks of one sample)"
