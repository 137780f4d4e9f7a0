"""Friction in the estimators' known model part (issue 17 item 2): the plant's own law.

The model part of every estimator adds what the joints' friction laws do to θ̈ and θ̈_r
(rwp_twin/estimators/friction.py). Checked here: the terms are the plant kernels' for the
same file at the same speeds; a rig without friction keeps them off; and on a plant whose
bearing has Coulomb + drag friction the estimator that knows the law tracks the wheel speed
and the bias, while the one that does not is off by what the steady-state math says.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin.estimators import make_estimator
from rwp_twin.estimators.friction import friction_accelerations, friction_torques
from rwp_twin.estimators.layout import (
    P_FRICTION,
    P_FRICTION_PENDULUM,
    P_FRICTION_WHEEL,
    P_PENDULUM_ALPHA,
    P_WHEEL_K1,
    P_WHEEL_K2,
)
from rwp_twin.params import Friction, params_from_toml, params_to_toml, rig
from rwp_twin.plant.friction import LAW_SIZE, friction_torque
from rwp_twin.plant.kernels import constants_of, mechanics_derivative
from rwp_twin.plant.simulated import friction_laws, plant_params

KINDS = ("homd", "homd-bias", "reduced", "constant-gain", "canonical")
"""Every estimator with a model part (``true`` and ``finite-difference`` have none)."""

BEARING = """
[friction.flywheel]
law = "viscous+coulomb+drag"
coulomb = 0.00295
coulomb_speed = 0.001
drag = 2e-7
"""
"""The bearing with Coulomb + drag; its Coulomb torque is the identified rig's (issue 22
item 6)."""
LAWS = """
[friction.pendulum]
law = "viscous+coulomb"
coulomb = 0.002
coulomb_speed = 0.01
""" + BEARING
"""Both joints with friction beyond viscous."""


def file_with(laws: str, bias: float = 0.0, ideal: bool = False, viscous: float = 1e-5) -> str:
    """The rig's file with viscous ``friction`` keys, the friction tables ``laws``, a bias
    [rad], and ideal encoders if asked."""
    text = params_to_toml(rig()).replace("friction = 0.0", f"friction = {viscous!r}")
    if ideal:
        text = text.replace("pendulum_cpr = 10000", "pendulum_cpr = 0")
        text = text.replace("wheel_cpr = 48", "wheel_cpr = 0")
    return text.replace("pendulum_bias = 0.0", f"pendulum_bias = {bias!r}") + laws


@pytest.fixture(scope="module")
def laws_params():
    return params_from_toml(file_with(LAWS), "laws.toml")


@pytest.mark.parametrize("kind", KINDS)
def test_the_model_part_carries_the_plants_law_blocks(kind: str, laws_params) -> None:
    p = make_estimator(kind, laws_params, 1e-3).params_array()
    pivot, bearing = friction_laws(laws_params)
    assert p[P_FRICTION] == 1.0
    assert np.array_equal(p[P_FRICTION_PENDULUM:P_FRICTION_PENDULUM + LAW_SIZE], pivot)
    assert np.array_equal(p[P_FRICTION_WHEEL:P_FRICTION_WHEEL + LAW_SIZE], bearing)


@pytest.mark.parametrize("theta_dot, wheel_speed", [
    (0.0, 250.0), (-1.5, -30.0), (0.004, 0.0008), (2.0, -0.05), (-0.3, 600.0)])
def test_the_model_torques_are_the_plants(laws_params, theta_dot: float,
                                          wheel_speed: float) -> None:
    p = make_estimator("homd-bias", laws_params, 1e-3).params_array()
    pivot, bearing = friction_laws(laws_params)
    assert friction_torques(p, theta_dot, wheel_speed) == (
        friction_torque(pivot, 0, theta_dot), friction_torque(bearing, 0, wheel_speed))
    # What the plant's kernels add to (θ̈_r, θ̈) for this file is what the model part adds
    # (unbounded: h = 0), at any angle and current.
    with_laws = plant_params(laws_params)
    without = plant_params(dataclasses.replace(laws_params, friction=Friction(),
                                               pendulum=dataclasses.replace(
                                                   laws_params.pendulum, friction=0.0),
                                               flywheel=dataclasses.replace(
                                                   laws_params.flywheel, friction=0.0)))
    c = constants_of(with_laws)
    plant = np.subtract(mechanics_derivative(c, with_laws, 0.1, theta_dot, wheel_speed, 1.3),
                        mechanics_derivative(c, without, 0.1, theta_dot, wheel_speed, 1.3))
    theta_term, wheel_term = friction_accelerations(p, theta_dot, wheel_speed, 0.0)
    assert (wheel_term, theta_term) == pytest.approx(tuple(plant), rel=1e-12, abs=1e-12)


def test_a_joint_is_at_most_stopped_within_a_sample(laws_params) -> None:
    # At 0.8 mrad/s the bearing's tanh(ω/ω_s) Coulomb term would change the speed estimate by
    # h·f·(1/J_r + 1/J) = 1.6 mrad/s in a 1 ms sample: bounded, it brings it to zero instead.
    p = make_estimator("homd", laws_params, 1e-3).params_array()
    h, speed = 1e-3, 0.0008
    mobility = 1.0 / laws_params.rotor_inertia + 1.0 / laws_params.J
    bounded = friction_accelerations(p, 0.0, speed, h)
    bearing = friction_torque(friction_laws(laws_params)[1], 0, speed)
    assert h * bearing * mobility > speed  # unbounded it would reverse the joint
    # The bearing decelerates its joint by f·(1/J_r + 1/J) (θ̇ = 0: no pivot torque);
    # bounded, by exactly ω/h, and the pendulum feels the bounded torque's reaction.
    assert bounded[1] == pytest.approx(-speed / h, rel=1e-12)
    assert bounded[0] == pytest.approx(speed / (h * mobility) / laws_params.J, rel=1e-12)
    # Far from zero speed the bound does nothing.
    assert friction_accelerations(p, 0.5, 40.0, h) == friction_accelerations(p, 0.5, 40.0, 0.0)


def test_a_rig_without_friction_keeps_the_terms_off() -> None:
    # Both shipped presets have no friction: their estimators skip the terms, and the terms
    # are exactly zero, so they compute what they did before friction entered the model.
    for kind in KINDS:
        p = make_estimator(kind, rig(), 1e-3).params_array()
        assert p[P_FRICTION] == 0.0
        assert friction_accelerations(p, 3.0, -200.0, 1e-3) == (0.0, 0.0)


def replay(params, run, model) -> np.ndarray:
    """The ``homd-bias`` estimates for ``model`` of a recorded run's readings (its current)."""
    est = make_estimator("homd-bias", model, 1e-3)
    est.reset(*run.measurement[0])
    out = np.full((len(run.t), 4), math.nan)
    for i in range(1, len(run.t)):
        out[i] = est.step(run.measurement[i, 0], run.measurement[i, 1], run.current[i])
    return out


def test_knowing_the_bearings_law_tracks_the_wheel_and_the_bias() -> None:
    # Ideal encoders, bias δ = 0.02 rad, the bearing with Coulomb 0.00295 N·m and drag: the
    # loop (homd-bias knowing the law) settles with the wheel at ω̄ ≈ −0.105 rad/s, where the
    # motor holds the bearing's torque. Its readings replayed open loop through homd-bias
    # with and without the law in its model part, over the last 10 s of 30 s:
    from rwp_twin.sim.runner import simulate

    delta = 0.02
    text = file_with(BEARING, bias=delta, ideal=True, viscous=0.0)
    params = params_from_toml(text, "bearing.toml")
    bare = dataclasses.replace(params, friction=Friction())
    run = simulate(params, estimator=make_estimator("homd-bias", params, 1e-3),
                   duration=30.0, theta0=0.02)
    tail = run.t >= 20.0
    wheel = run.state[tail, 2]
    mean_speed = float(np.mean(wheel))
    assert -0.12 < mean_speed < -0.09
    f_r = friction_torque(friction_laws(params)[1], 0, mean_speed)
    knows, ignores = replay(params, run, params)[tail], replay(params, run, bare)[tail]
    # Without the law the model misses a = −f_r(ω̄)/J_r on θ̈_r (the bearing's reaction on
    # the pendulum being absorbed by the bias estimate, below). A 2nd-order HOMD with gains
    # (k1, k2) and exponent α settles with k2·⌈e⌋^(2α−1) = −a, so its speed estimate is off
    # by −sign(a)·k1·(|a|/k2)^(α/(2α−1)): 0.612 rad/s here; measured 0.613 (0.2 %, the
    # wheel speed varies by 0.05 rad/s over the tail).
    p = make_estimator("homd-bias", bare, 1e-3).params_array()
    alpha, k1, k2 = p[P_PENDULUM_ALPHA], p[P_WHEEL_K1], p[P_WHEEL_K2]
    a = -f_r / params.rotor_inertia
    expected = -math.copysign(k1 * (abs(a) / k2) ** (alpha / (2 * alpha - 1)), a)
    assert np.mean(ignores[:, 2] - wheel) == pytest.approx(expected, rel=0.01)
    # ... and the bias estimate absorbs the bearing's reaction f_r/J on the pendulum:
    # a1·(δ − d̂) = f_r/J, i.e. d̂ − δ = −f_r(ω̄)/(ml·g) = 2.23 mrad (measured to 3e-5).
    assert np.mean(ignores[:, 3]) - delta == pytest.approx(
        -f_r / (params.ml * params.gravity), rel=1e-3)
    # Knowing the law: the wheel speed within 1e-5 rad/s and the bias within 1e-6 rad
    # (measured 3.6e-6 rad/s and 6.6e-8 rad), 60 000× and 30 000× better.
    assert abs(np.mean(knows[:, 2] - wheel)) < 1e-5
    assert abs(np.mean(knows[:, 3]) - delta) < 1e-6
