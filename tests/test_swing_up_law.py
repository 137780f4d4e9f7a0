"""The energy-pumping law against its derivation and on the nonlinear model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin import model as M
from rwp_twin.control.swing_up import (
    REST_SPEED,
    SwingUpLaw,
    current_window,
    pendulum_energy,
    swing_up_current,
)
from rwp_twin.params import Params, design_study, rig


@pytest.mark.parametrize("make", [design_study, rig])
def test_energy_rate_is_b1_current_theta_dot_on_the_model(make) -> None:
    """dE/dt along the model's own frictionless accelerations equals b1·I·θ̇ (to rounding:
    1e-9 relative to the largest term)."""
    params = make()
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = rng.uniform([-10, -math.pi, -200, -15], [10, math.pi, 200, 15])
        current = float(rng.uniform(-5, 5))
        theta_ddot = M.derivative_current(params, x, current)[3]
        rate = x[3] * theta_ddot - params.a1 * math.sin(x[1]) * x[3]
        scale = abs(x[3]) * (abs(theta_ddot) + params.a1)
        assert rate == pytest.approx(params.b1 * current * x[3], abs=1e-9 * scale)


def test_energy_is_zero_through_upright_and_minus_two_a1_hanging() -> None:
    a1 = rig().a1
    assert pendulum_energy(a1, 0.0, 0.0) == 0.0
    assert pendulum_energy(a1, math.pi, 0.0) == pytest.approx(-2 * a1, rel=1e-15)
    # On the orbit through upright: ½θ̇² = a1(1 − cos θ).
    theta = 2.0
    assert pendulum_energy(a1, theta, math.sqrt(2 * a1 * (1 - math.cos(theta)))) == pytest.approx(
        0.0, abs=1e-12
    )


def test_current_window_follows_the_back_emf() -> None:
    low, high = current_window(5.0, 24.0, 0.608, 0.0369, 0.0)
    assert (low, high) == (-5.0, 5.0)
    # At 500 rad/s the back-EMF is 18.45 V: only (24 − 18.45)/0.608 = 9.1 A forward, so the
    # clamp still rules; at 600 rad/s, (24 − 22.14)/0.608 = 3.06 A.
    low, high = current_window(5.0, 24.0, 0.608, 0.0369, 600.0)
    assert high == pytest.approx((24.0 - 0.0369 * 600.0) / 0.608, rel=1e-12) and low == -5.0
    # Beyond the no-load speed no forward current is reachable.
    low, high = current_window(5.0, 24.0, 0.608, 0.0369, 700.0)
    assert high < 0


def test_the_law_pushes_from_rest_and_never_spins_the_wheel_past_its_limit() -> None:
    p = rig()
    law = SwingUpLaw().as_array(p.a1)
    # At rest at the bottom: the whole window, forward; also for a θ̇ of rounding size
    # below REST_SPEED, of either sign (a float and a double build pushed opposite ways).
    assert swing_up_current(law, p.a1, p.b2, math.pi, 0.0, 0.0, -5.0, 5.0) == -5.0
    for tiny in (-0.5 * REST_SPEED, -REST_SPEED, 1e-12):
        assert swing_up_current(law, p.a1, p.b2, math.pi, tiny, 0.0, -5.0, 5.0) == -5.0
    assert swing_up_current(law, p.a1, p.b2, math.pi, -2 * REST_SPEED, 0.0, -5.0, 5.0) == 5.0
    # Moving: against the velocity while short of the target energy (I·θ̇ < 0 adds energy).
    assert swing_up_current(law, p.a1, p.b2, math.pi, 3.0, 0.0, -5.0, 5.0) < 0
    assert swing_up_current(law, p.a1, p.b2, math.pi, -3.0, 0.0, -5.0, 5.0) > 0
    # A current that would spin the wheel further out (b2·I·θ̇_r > 0) fades to 0 at the limit,
    # one that brakes it is kept.
    spin_out = swing_up_current(law, p.a1, p.b2, math.pi, -3.0, 460.0, -5.0, 5.0)
    brake = swing_up_current(law, p.a1, p.b2, math.pi, 3.0, 460.0, -5.0, 5.0)
    assert spin_out == 0.0 and brake < 0
    # Halfway between wheel_soft (300) and wheel_limit (450): half the law's current.
    unscaled = 0.05 * pendulum_energy(p.a1, math.pi, -0.6) * -0.6
    half = swing_up_current(law, p.a1, p.b2, math.pi, -0.6, 375.0, -5.0, 5.0)
    assert 0 < unscaled < 5.0 and half == pytest.approx(0.5 * unscaled, rel=1e-12)
    assert swing_up_current(law, p.a1, p.b2, math.nan, 0.0, 0.0, -5.0, 5.0) == 0.0


def test_bad_law_tunables_are_refused() -> None:
    with pytest.raises(ValueError, match="gain"):
        SwingUpLaw(gain=-1.0)
    with pytest.raises(ValueError, match="wheel_limit"):
        SwingUpLaw(wheel_soft=400.0, wheel_limit=300.0)


def _pump(params: Params, law: SwingUpLaw, seconds: float, dt: float = 1e-3) -> dict:
    """The law at ``dt`` (zero-order hold) on the frictionless nonlinear current-input model,
    RK4 with 4 sub-steps a sample, from hanging at rest; records per sample."""
    x = np.array([0.0, math.pi, 0.0, 0.0])
    m = params.motor
    packed = law.as_array(params.a1)
    energies, wheels, currents = [], [], []
    h = dt / 4
    for _ in range(round(seconds / dt)):
        low, high = current_window(
            m.max_current, m.max_voltage, m.resistance, m.torque_constant, x[2]
        )
        current = swing_up_current(packed, params.a1, params.b2, x[1], x[3], x[2], low, high)
        for _ in range(4):
            k1 = M.derivative_current(params, x, current)
            k2 = M.derivative_current(params, x + 0.5 * h * k1, current)
            k3 = M.derivative_current(params, x + 0.5 * h * k2, current)
            k4 = M.derivative_current(params, x + h * k3, current)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        energies.append(pendulum_energy(params.a1, x[1], x[3]))
        wheels.append(x[2])
        currents.append((current, low, high))
    return {"energy": np.array(energies), "wheel": np.array(wheels), "current": currents}


def test_from_hanging_the_rig_is_pumped_to_the_upright_orbit_within_the_limits() -> None:
    """Rig preset, 5 A, 1 kHz: the energy climbs from −2·a1 to within 2 % of that depth of
    the orbit through upright in under 10 s, never falls by more than what one sample's
    sign change of θ̇ can cost (|b1|·I_max·|θ̇|·dt ≤ 0.1 rad²/s² here), and the wheel stays
    under the law's limit (450 rad/s, below the supervisor's 500)."""
    params = rig()
    law = SwingUpLaw()
    run = _pump(params, law, 10.0)
    energy, depth = run["energy"], 2 * params.a1
    reached = np.flatnonzero(np.abs(energy) < 0.02 * depth)
    assert reached.size, f"closest approach {np.min(np.abs(energy)):.3g} of depth {depth:.3g}"
    assert reached[0] * 1e-3 < 10.0
    assert np.min(np.diff(energy[: reached[0]])) > -0.1
    assert np.max(np.abs(run["wheel"])) < law.wheel_limit
    assert all(low - 1e-12 <= i <= high + 1e-12 for i, low, high in run["current"])
