"""LQR design, the controller config and the compiled current law (rwp_twin.control.lqr)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st
from plant_harness import simulate

from rwp_twin.control.lqr import (
    DEFAULT_Q,
    DEFAULT_R,
    ControllerConfig,
    control_current,
    design_lqr,
)
from rwp_twin.errors import UserError
from rwp_twin.model import linearize_current
from rwp_twin.params import design_study, rig

PRESETS = [rig(), design_study()]


@pytest.mark.parametrize("params", PRESETS, ids=["rig", "design-study"])
def test_continuous_gains_match_python_control_and_an_independent_riccati_solve(params):
    a, b = linearize_current(params)
    k = design_lqr(params)
    direct, _, _ = control.lqr(a, b.reshape(3, 1), DEFAULT_Q, DEFAULT_R)
    np.testing.assert_allclose(k, np.ravel(direct), rtol=1e-12)
    # scipy's CARE solver is a separate implementation: K = R⁻¹BᵀS.
    s = scipy.linalg.solve_continuous_are(a, b.reshape(3, 1), DEFAULT_Q, np.array([[DEFAULT_R]]))
    np.testing.assert_allclose(k, (b @ s) / DEFAULT_R, rtol=1e-8)
    assert np.max(np.linalg.eigvals(a - np.outer(b, k)).real) < 0


def test_rig_gains_have_the_expected_signs_and_authors_weights():
    # I = −K·X must push a forward-leaning pendulum back: b1 < 0, so k1 < 0.
    k = design_lqr(rig())
    assert k[0] < 0 and k[1] < 0 and k[2] < 0
    np.testing.assert_allclose(DEFAULT_Q, np.diag([0.9, 0.6, 0.6]))


def test_discrete_gains_match_the_zoh_riccati_solution():
    params, dt = rig(), 2e-3
    a, b = linearize_current(params)
    ad, bd, *_ = scipy.signal.cont2discrete((a, b.reshape(3, 1), np.eye(3), 0), dt, "zoh")
    s = scipy.linalg.solve_discrete_are(ad, bd, DEFAULT_Q, np.array([[DEFAULT_R]]))
    expected = np.linalg.solve(DEFAULT_R + bd.T @ s @ bd, bd.T @ s @ ad).ravel()
    k = design_lqr(params, dt=dt)
    np.testing.assert_allclose(k, expected, rtol=1e-8)
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k[None, :]))) < 1


@pytest.mark.parametrize(("q", "r"), [((1e-3, 0.0, 1e-6), 1e6), ((1e6, 1e6, 1e6), 1e-6)])
def test_discrete_gains_are_the_riccati_fixed_point_at_extreme_weights(q, r):
    """At 2 kHz and extreme weights the Riccati solver alone is ~1e-5 from optimal (machine-
    dependent); the design's policy-iteration polish makes K the fixed point K = K*(P(K)), where
    P(K) solves P = Q + KᵀRK + AclᵀP·Acl (checked here with scipy's Lyapunov solver)."""
    params, dt = rig(), 5e-4
    a, b = linearize_current(params)
    ad, bd, *_ = scipy.signal.cont2discrete((a, b.reshape(3, 1), np.eye(3), 0), dt, "zoh")
    bd = bd.reshape(3)
    k = design_lqr(params, Q=q, R=r, dt=dt)
    closed = ad - np.outer(bd, k)
    p = scipy.linalg.solve_discrete_lyapunov(closed.T, np.diag(q) + r * np.outer(k, k))
    optimal = (bd @ p @ ad) / (r + bd @ p @ bd)
    # 1e-9 relative: the Lyapunov solve's conditioning (~1e13 here) leaves ~1e-12 of noise.
    assert np.max(np.abs(optimal - k)) / np.max(np.abs(k)) < 1e-9


def test_discrete_gains_tend_to_the_continuous_ones_at_first_order_in_dt():
    params = rig()
    continuous = design_lqr(params)
    errors = [np.linalg.norm(design_lqr(params, dt=dt) - continuous) for dt in (2e-3, 1e-3)]
    # Per-sample weights equal to the continuous ones give the same optimum as
    # dt → 0 (both costs scale by dt); the gap is O(dt), so halving dt halves it.
    assert errors[1] < 0.02 * np.linalg.norm(continuous)
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.1)


def test_vector_q_is_a_diagonal():
    params = rig()
    np.testing.assert_allclose(
        design_lqr(params, Q=[1.0, 2.0, 3.0], R=0.5),
        design_lqr(params, Q=np.diag([1.0, 2.0, 3.0]), R=[[0.5]]),
    )


@pytest.mark.parametrize("params", PRESETS, ids=["rig", "design-study"])
def test_bias_steady_state_is_the_notes_formula(params):
    # Seed §3.3: 0 = (A − BK)X − BK(δ, 0, 0) ⇒ X = (A − BK)⁻¹BK(δ, 0, 0) = (0, 0, −δ·k1/k3).
    a, b = linearize_current(params)
    k = design_lqr(params)
    delta = 0.01
    x = np.linalg.solve(a - np.outer(b, k), np.outer(b, k) @ np.array([delta, 0.0, 0.0]))
    np.testing.assert_allclose(x, [0.0, 0.0, -delta * k[0] / k[2]], atol=1e-12 * abs(x[2]))


def test_nonlinear_plant_with_biased_angle_settles_at_the_predicted_wheel_speed():
    params, delta = rig(), 0.01
    ctrl = ControllerConfig.from_params(params)
    motion = simulate(params, (0.0, 0.03, 0.0, 0.0), 8.0, ctrl=ctrl.as_array(), bias=delta)
    predicted = -delta * ctrl.K[0] / ctrl.K[2]
    assert motion.wheel_speed[-1] == pytest.approx(predicted, rel=5e-3)
    assert abs(motion.theta[-1]) < 1e-6


@pytest.mark.parametrize(
    ("Q", "R", "dt", "message"),
    [
        (np.eye(2), None, None, "3x3 matrix"),
        ([[1, 2, 0], [0, 1, 0], [0, 0, 1]], None, None, "symmetric"),
        (np.diag([1.0, -1.0, 1.0]), None, None, "positive semi-definite"),
        ([1.0, -1.0, 1.0], None, None, "must not be negative"),
        ([1.0, math.nan, 1.0], None, None, "finite"),
        (None, 0.0, None, "R must be one positive"),
        (None, -1.0, None, "R must be one positive"),
        (None, [1.0, 2.0], None, "R must be one positive"),
        (None, math.inf, None, "R must be one positive"),
        (None, None, 0.0, "dt must be positive"),
        (None, None, math.nan, "dt must be positive"),
        (np.zeros(3), None, None, "no stabilising gain"),
        ([1.0, 1.0, 0.0], None, None, "LQR: "),
    ],
)
def test_bad_weights_are_user_errors(Q, R, dt, message):
    with pytest.raises(UserError, match=message):
        design_lqr(rig(), Q=Q, R=R, dt=dt)


def test_config_from_params_uses_the_motor_limit_and_accepts_direct_gains():
    params = rig()
    config = ControllerConfig.from_params(params)
    np.testing.assert_allclose(config.K, design_lqr(params))
    assert config.max_current == params.motor.max_current
    assert config.tilt_limit == 0.3
    direct = ControllerConfig.from_params(params, K=[-1.0, -2.0, -3.0])
    assert direct.K == (-1.0, -2.0, -3.0)
    np.testing.assert_array_equal(direct.as_array(), [-1.0, -2.0, -3.0, 5.0, 0.3])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"K": (1.0, 2.0)},
        {"K": (1.0, math.nan, 2.0)},
        {"K": (1.0, 2.0, 3.0), "max_current": 0.0},
        {"K": (1.0, 2.0, 3.0), "tilt_limit": -0.1},
        {"K": (1.0, 2.0, 3.0), "max_current": math.inf},
    ],
)
def test_bad_config_is_a_user_error(kwargs):
    with pytest.raises(UserError, match="controller: "):
        ControllerConfig(**kwargs)


def test_current_law_inside_the_limits_is_minus_k_x():
    config = ControllerConfig(K=(-300.0, -40.0, -0.8), max_current=5.0, tilt_limit=0.3)
    ctrl = config.as_array()
    assert control_current(ctrl, 0.01, -0.02, 1.5) == pytest.approx(3.0 - 0.8 + 1.2)
    assert control_current(ctrl, 0.1, 0.0, 0.0) == 5.0
    assert control_current(ctrl, -0.1, 0.0, 0.0) == -5.0


def test_current_law_disarms_beyond_the_tilt_limit_and_on_non_finite_input():
    ctrl = ControllerConfig(K=(-300.0, -40.0, -0.8)).as_array()
    assert control_current(ctrl, 0.3001, 0.0, 0.0) == 0.0
    assert control_current(ctrl, -0.31, 0.0, 0.0) == 0.0
    for bad in (math.nan, math.inf, -math.inf):
        assert control_current(ctrl, bad, 0.0, 0.0) == 0.0
        assert control_current(ctrl, 0.0, bad, 0.0) == 0.0
        assert control_current(ctrl, 0.0, 0.0, bad) == 0.0


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-1.0, 1.0),
    st.floats(-50.0, 50.0),
    st.floats(-500.0, 500.0),
    st.floats(0.1, 10.0),
)
def test_current_never_exceeds_the_clamp(theta, theta_dot, wheel_speed, limit):
    ctrl = ControllerConfig(K=tuple(design_lqr(rig())), max_current=limit).as_array()
    current = control_current(ctrl, theta, theta_dot, wheel_speed)
    assert abs(current) <= limit
    if abs(theta) > 0.3:
        assert current == 0.0
