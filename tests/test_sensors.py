"""Encoder model of the simulated plant: quantisation, bias, noise, delay, seeds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin.params import Params, rig
from rwp_twin.plant.noise import new_rng_state, next_uint64, standard_normal_pair
from rwp_twin.plant.sensors import quantize
from rwp_twin.plant.simulated import SimulatedPlant


def sensors(params: Params, **changes: float) -> Params:
    return dataclasses.replace(params, sensors=dataclasses.replace(params.sensors, **changes))


def splitmix64(seed: int, count: int) -> list[int]:
    """SplitMix64 written from its definition with Python integers."""
    out, state, mask = [], seed, 2**64 - 1
    for _ in range(count):
        state = (state + 0x9E3779B97F4A7C15) & mask
        z = ((state ^ (state >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        out.append(z ^ (z >> 31))
    return out


def test_generator_is_splitmix64():
    state = new_rng_state(1234567)
    assert [int(next_uint64(state)) for _ in range(5)] == splitmix64(1234567, 5)


def test_normal_pairs_have_unit_moments_and_no_correlation():
    state = new_rng_state(7)
    draws = np.array([standard_normal_pair(state) for _ in range(100_000)])
    # Standard errors for n = 1e5: mean 0.003, std 0.0022, correlation 0.003.
    assert np.abs(draws.mean(axis=0)).max() < 0.015
    assert np.abs(draws.std(axis=0) - 1.0).max() < 0.012
    assert abs(np.corrcoef(draws.T)[0, 1]) < 0.015


def test_quantisation_rounds_to_the_nearest_count():
    step = 2 * math.pi / 10000
    assert quantize(3.4 * step, 10000) == pytest.approx(3 * step)
    assert quantize(-3.6 * step, 10000) == pytest.approx(-4 * step)
    assert quantize(0.123, 0) == 0.123


def test_reading_carries_bias_and_quantisation():
    plant = SimulatedPlant(sensors(rig(), pendulum_bias=0.01, pendulum_cpr=10000, wheel_cpr=48))
    plant.reset(theta0=0.05, wheel_angle0=1.0)
    y_theta, y_wheel = plant.measure()
    assert y_theta == pytest.approx(quantize(0.06, 10000))
    assert abs(y_theta - 0.06) <= math.pi / 10000
    assert y_wheel == pytest.approx(2 * math.pi / 48 * round(1.0 * 48 / (2 * math.pi)))


def readings(seed: int | None, count: int = 2000, noise: float = 1e-3) -> np.ndarray:
    plant = SimulatedPlant(
        sensors(rig(), noise_std=noise, pendulum_cpr=0, wheel_cpr=0), rng_seed=seed
    )
    plant.reset(theta0=0.0)
    out = []
    for _ in range(count):
        plant.advance(0.0, 1e-4)
        out.append(plant.measure())
    return np.array(out)


def test_noise_is_reproducible_with_a_seed_and_has_the_set_spread():
    first, again, other = readings(3), readings(3), readings(4)
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)
    # Over 0.2 s from rest the pendulum moves < 1e-5 rad; the rest is noise.
    assert np.std(first[:, 0]) == pytest.approx(1e-3, rel=0.08)


def test_delay_returns_the_reading_from_n_samples_ago():
    params = sensors(rig(), pendulum_cpr=0, wheel_cpr=0, noise_std=0.0)
    prompt, late = SimulatedPlant(params), SimulatedPlant(params, delay_samples=2)
    for plant in (prompt, late):
        plant.reset(theta0=0.1)
    history = [prompt.measure()]
    for _ in range(10):
        for plant in (prompt, late):
            plant.advance(0.0, 1e-3)
        history.append(prompt.measure())
        assert late.measure() == history[max(0, len(history) - 3)]
    assert late.measure() != prompt.measure()


def test_set_sensors_changes_only_what_is_given():
    plant = SimulatedPlant(sensors(rig(), pendulum_cpr=0, wheel_cpr=0))
    plant.set_sensors(bias=0.02)
    plant.reset(theta0=0.1)
    assert plant.measure()[0] == pytest.approx(0.12)
    plant.set_sensors(pendulum_cpr=100)
    plant.reset(theta0=0.1)
    assert plant.measure()[0] == pytest.approx(quantize(0.12, 100))
    with pytest.raises(ValueError, match="noise_std"):
        plant.set_sensors(noise_std=-1.0)
    with pytest.raises(ValueError, match="wheel_cpr"):
        plant.set_sensors(wheel_cpr=2.5)
