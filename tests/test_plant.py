"""The simulated plant against independent references: solve_ivp, invariants, analytic laws."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from rwp_twin.model import energy, linearize_current
from rwp_twin.params import Params, rig
from rwp_twin.plant.kernels import FRICTION_STEP_FACTOR, P_SUBSTEP, mean_current
from rwp_twin.plant.sensors import SP_BIAS
from rwp_twin.plant.simulated import SimulatedPlant, plant_params


def ideal_sensors(params: Params, **changes: float) -> Params:
    sensors = dataclasses.replace(
        params.sensors, pendulum_cpr=0, wheel_cpr=0, noise_std=0.0, **changes
    )
    return dataclasses.replace(params, sensors=sensors)


def with_friction(params: Params, pivot: float, bearing: float) -> Params:
    return dataclasses.replace(
        params,
        pendulum=dataclasses.replace(params.pendulum, friction=pivot),
        flywheel=dataclasses.replace(params.flywheel, friction=bearing),
    )


def lqr_gain(params: Params) -> np.ndarray:
    a, b = linearize_current(params)
    k, _, _ = control.lqr(a, b.reshape(3, 1), 0.3 * np.diag([3.0, 2.0, 2.0]), 1.0)
    return np.asarray(k).ravel()


def reference_derivative(params: Params, lag: float, coulomb: tuple[float, float], scale: float):
    """ẋ of (θ_r, θ, θ̇_r, θ̇, I) written from eq. (1) with numpy (independent of the kernels)."""
    jr, j, mlg = params.rotor_inertia, params.J, params.ml * params.gravity
    mass = np.array([[jr, jr], [jr, jr + j]])
    k = params.motor.torque_constant
    cp, cr = params.pendulum.friction, params.flywheel.friction

    def derivative(_t: float, x: np.ndarray, command: float) -> np.ndarray:
        current = x[4] if lag > 0 else command
        forces = np.array(
            [
                -cr * x[2] + k * current - coulomb[1] * math.tanh(x[2] / scale),
                mlg * math.sin(x[1]) - cp * x[3] - coulomb[0] * math.tanh(x[3] / scale),
            ]
        )
        q_ddot = np.linalg.solve(mass, forces)
        current_dot = (command - x[4]) / lag if lag > 0 else 0.0
        return np.array([x[2], x[3], q_ddot[0], q_ddot[1], current_dot])

    return derivative


def closed_loop_pair(params, rate, duration, theta0, lag=0.0, coulomb=(0.0, 0.0), kick=None):
    """θ(t) of the plant and of a solve_ivp reference, each under its own sampled LQR.

    Both loops apply I_k = clamp(−K·X_k) held over the sample, X measured with
    the bias of ``params``. The open-loop plant is unstable (e^{7t}), so
    replaying one loop's currents into the other would amplify round-off past
    any tolerance; two closed loops stay comparable.
    """
    gain, dt, bias = lqr_gain(params), 1.0 / rate, params.sensors.pendulum_bias
    steps = round(duration * rate)
    scale = 1e-3
    plant = SimulatedPlant(
        params,
        current_lag=lag,
        coulomb_pendulum=coulomb[0],
        coulomb_wheel=coulomb[1],
        coulomb_speed=scale,
    )
    plant.reset(theta0=theta0)
    derivative = reference_derivative(params, lag, coulomb, scale)
    ref = np.array([0.0, theta0, 0.0, 0.0, 0.0])

    def law(x: np.ndarray) -> float:
        return float(np.clip(-gain @ [x[1] + bias, x[3], x[2]], -5.0, 5.0))

    ours, theirs = [theta0], [theta0]
    for step in range(steps):
        if kick is not None and step == kick[0]:
            plant.kick(kick[1])
            ref[3] += kick[1] / params.J
            ref[2] -= kick[1] / params.J
        plant.advance(law(plant.state), dt)
        command = law(ref)
        ref = solve_ivp(
            derivative, (0.0, dt), ref, args=(command,), method="DOP853", rtol=1e-10, atol=1e-12
        ).y[:, -1]
        ours.append(plant.state[1])
        theirs.append(ref[1])
    return np.array(ours), np.array(theirs), plant


def test_closed_loop_matches_solve_ivp_over_10_s():
    # Viscous friction, a bias that keeps the wheel spinning, and a kick at 5 s
    # make the trajectory non-trivial for the whole 10 s.
    params = with_friction(ideal_sensors(rig(), pendulum_bias=0.01), 1e-4, 2e-5)
    ours, theirs, plant = closed_loop_pair(params, 1000, 10.0, 0.1, kick=(5000, 0.02))
    assert np.max(np.abs(ours - theirs)) < 1e-6
    assert abs(plant.state[2]) > 1.0  # the bias really spins the wheel


def test_lag_and_coulomb_match_solve_ivp():
    params = ideal_sensors(rig(), pendulum_bias=0.01)
    ours, theirs, _ = closed_loop_pair(
        params, 500, 4.0, 0.08, lag=2e-3, coulomb=(1e-3, 2e-3), kick=(1000, -0.02)
    )
    assert np.max(np.abs(ours - theirs)) < 1e-6


def test_kick_changes_angular_momentum_by_the_impulse():
    params = rig()
    plant = SimulatedPlant(params)
    plant.reset(theta0=0.02, theta_dot0=0.3, wheel_speed0=-4.0)
    jr, j = params.rotor_inertia, params.J

    def momentum(x: np.ndarray) -> float:
        return (j + jr) * x[3] + jr * x[2]

    before = plant.state.copy()
    plant.kick(0.05)
    assert momentum(plant.state) - momentum(before) == pytest.approx(0.05, rel=1e-12)
    assert plant.state[2] + plant.state[3] == pytest.approx(before[2] + before[3], rel=1e-12)
    assert plant.state[:2] == pytest.approx(before[:2], abs=0)


def hanging_swing(coulomb: tuple[float, float], seconds: float = 3.0, dt: float = 1e-3):
    """Energies and friction powers of an unactuated swing about the hanging position."""
    params = ideal_sensors(rig())
    scale = 1e-2
    plant = SimulatedPlant(
        params, coulomb_pendulum=coulomb[0], coulomb_wheel=coulomb[1], coulomb_speed=scale
    )
    plant.reset(theta0=math.pi - 0.6, wheel_speed0=20.0)
    energies, powers = [], []
    for _ in range(round(seconds / dt)):
        x = plant.state
        energies.append(energy(params, x))
        pivot = coulomb[0] * x[3] * math.tanh(x[3] / scale)
        powers.append(pivot + coulomb[1] * x[2] * math.tanh(x[2] / scale))
        plant.advance(0.0, dt)
    return np.array(energies), np.array(powers), dt


def test_without_friction_energy_is_conserved():
    energies, _, _ = hanging_swing((0.0, 0.0))
    assert np.ptp(energies) < 1e-9 * abs(energies).max()


def test_coulomb_friction_dissipates_what_it_consumes():
    energies, powers, dt = hanging_swing((2e-3, 1e-3))
    assert np.all(np.diff(energies) <= 1e-12)
    lost = energies[0] - energies[-1]
    dissipated = np.trapezoid(powers, dx=dt)
    assert lost > 0.01
    # The trapezoid rule over 1 ms samples is the inexact side of this balance.
    assert lost == pytest.approx(dissipated, rel=1e-3)


def test_stiff_coulomb_shortens_the_substep():
    params = rig()
    loose = plant_params(params)
    stiff = plant_params(params, coulomb_wheel=0.01, coulomb_speed=1e-4)
    mobility = (params.J + params.rotor_inertia) / (params.J * params.rotor_inertia)
    assert stiff[P_SUBSTEP] == pytest.approx(FRICTION_STEP_FACTOR * 1e-4 / (0.01 * mobility))
    assert stiff[P_SUBSTEP] < loose[P_SUBSTEP]


def test_current_limit_and_lag():
    params = rig()
    plant = SimulatedPlant(params, current_lag=1e-3)
    plant.advance(100.0, 1e-3)
    limit = params.motor.max_current
    assert plant.state[4] == pytest.approx(limit * (1.0 - math.exp(-1.0)), rel=1e-12)
    assert plant.applied_current == pytest.approx(limit * math.exp(-1.0), rel=1e-12)
    ideal = SimulatedPlant(params)
    ideal.advance(-100.0, 1e-3)
    assert ideal.state[4] == -limit
    assert ideal.applied_current == -limit


def test_mean_current_is_the_integral_of_the_lagged_current():
    p = plant_params(rig(), current_lag=3e-3)
    start, target, dt = -1.0, 2.5, 2e-3
    integral, _ = quad(lambda s: target + (start - target) * math.exp(-s / 3e-3), 0.0, dt)
    assert mean_current(p, start, target, dt) == pytest.approx(integral / dt, rel=1e-12)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="current_lag"):
        SimulatedPlant(rig(), current_lag=-1.0)
    with pytest.raises(ValueError, match="coulomb_speed"):
        SimulatedPlant(rig(), coulomb_speed=0.0)
    with pytest.raises(ValueError, match="delay_samples"):
        SimulatedPlant(rig(), delay_samples=-1)
    plant = SimulatedPlant(rig())
    with pytest.raises(ValueError, match="dt"):
        plant.advance(0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        plant.advance(float("nan"), 1e-3)
    with pytest.raises(ValueError, match="theta0"):
        plant.reset(theta0=float("inf"))


def test_set_params_swaps_physics_and_keeps_state_and_sensors():
    from rwp_twin.params import design_study

    plant = SimulatedPlant(rig(), rng_seed=3)
    plant.set_sensors(bias=0.02)
    plant.reset(theta0=0.1)
    plant.advance(1.0, 1e-3)
    before = plant.state.copy()
    heavier = design_study().with_diameter(0.2)
    plant.set_params(heavier)
    np.testing.assert_array_equal(plant.state, before)
    assert plant.sensor_params[SP_BIAS] == 0.02
    twin = SimulatedPlant(heavier, rng_seed=3)
    twin.state[:] = before
    plant.advance(0.5, 1e-3)
    twin.advance(0.5, 1e-3)
    np.testing.assert_allclose(plant.state, twin.state, rtol=0, atol=1e-15)
