"""The homogeneous differentiator: validation, the implicit solve, convergence, chatter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plant_harness import settling_time, simulate

from rwp_twin.bench.chatter import error_figures, prescribed_motion, run_estimator
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.errors import UserError
from rwp_twin.estimators import HomdEstimator, HomogeneousDifferentiator
from rwp_twin.estimators.homd_kernels import homd2_step, implicit_error, implicit_error_2
from rwp_twin.estimators.homogeneous import homd_exponents
from rwp_twin.estimators.layout import SCHEME_EULER, SCHEME_IMPLICIT
from rwp_twin.params import rig

# --- validation ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("order", "alpha"), [(2, 0.5), (2, 1.0), (2, 0.2), (3, 0.6), (1, 0.0), (2, math.nan)]
)
def test_alpha_outside_the_homogeneous_range_is_rejected(order, alpha):
    gains = {1: (1.0,), 2: (7.0, 12.0), 3: (6.0, 11.0, 6.0)}[order]
    with pytest.raises(UserError, match=r"alpha must lie in"):
        HomogeneousDifferentiator(1e-3, order=order, alpha=alpha, gains=gains)


@pytest.mark.parametrize(
    "gains",
    [
        (7.0, -12.0),
        (0.0, 12.0),
        (-1.0, 1.0),
        (1.0, 2.0, 3.0),  # p³ + p² + 2p + 3: Routh needs 1·2 > 3
        (1.0, 1.0, 0.0),
    ],
)
def test_non_hurwitz_gains_are_rejected(gains):
    with pytest.raises(UserError, match="Hurwitz"):
        HomogeneousDifferentiator(1e-3, order=len(gains), alpha=0.8, gains=gains)


def test_other_bad_arguments_are_rejected():
    with pytest.raises(UserError, match="expected 2 gains"):
        HomogeneousDifferentiator(1e-3, gains=(1.0, 2.0, 3.0))
    with pytest.raises(UserError, match="give gains for order 3"):
        HomogeneousDifferentiator(1e-3, order=3, alpha=0.8)
    with pytest.raises(UserError, match="order must be"):
        HomogeneousDifferentiator(1e-3, order=0)
    with pytest.raises(UserError, match="unknown discretization"):
        HomogeneousDifferentiator(1e-3, discretization="rk4")
    with pytest.raises(UserError, match="dt must be positive"):
        HomogeneousDifferentiator(0.0)
    homd = HomogeneousDifferentiator(1e-3, model=lambda y, u: (0.0, 0.0, 0.0))
    homd.reset(0.0)
    with pytest.raises(UserError, match="model must return 2 values"):
        homd.step(0.0)


def test_exponents_follow_the_alpha_family():
    np.testing.assert_allclose(homd_exponents(3, 0.9), [0.9, 0.8, 0.7])
    np.testing.assert_allclose(homd_exponents(2, 0.75), [0.75, 0.5])


# --- the implicit equation -------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    c=st.floats(-10.0, 10.0).filter(lambda v: abs(v) > 1e-12),
    order=st.integers(1, 4),
    alpha_fraction=st.floats(0.05, 0.95),
    log_h=st.floats(-5.0, -1.0),
    log_gain=st.floats(-1.0, 3.0),
)
def test_implicit_error_solves_its_equation_without_overshoot(
    c, order, alpha_fraction, log_h, log_gain
):
    low = (order - 1) / order
    alpha = low + alpha_fraction * (1.0 - low)
    exponents = homd_exponents(order, alpha)
    gains = 10.0 ** log_gain * np.array([math.comb(order, i) for i in range(1, order + 1)])
    h = 10.0**log_h
    e = implicit_error(c, h, gains, exponents)
    coefficients = h ** np.arange(1, order + 1) * gains
    residual = e + np.sum(coefficients * np.sign(e) * np.abs(e) ** exponents) - c
    assert abs(residual) <= 1e-10 * abs(c)
    assert np.sign(e) == np.sign(c) and abs(e) <= abs(c)


def test_order_two_solver_agrees_with_the_generic_one():
    h, alpha, k = 1e-3, 0.75, np.array([7.0, 12.0])
    exponents = homd_exponents(2, alpha)
    for c in np.geomspace(1e-12, 1.0, 25):
        for sign in (1.0, -1.0):
            e2, e_beta = implicit_error_2(sign * c, alpha, h * k[0], h * h * k[1])
            assert e2 == pytest.approx(implicit_error(sign * c, h, k, exponents), rel=1e-12)
            assert e_beta == pytest.approx(math.copysign(abs(e2) ** 0.5, e2), rel=1e-12)
    assert implicit_error_2(0.0, alpha, 1.0, 1.0) == (0.0, 0.0)
    assert all(math.isnan(v) for v in implicit_error_2(math.nan, alpha, 1.0, 1.0))


@pytest.mark.parametrize("scheme", ["euler", "implicit"])
def test_generic_order_two_equals_the_compiled_pendulum_channel(scheme):
    params = rig()
    a1, b1 = params.a1, params.b1
    motion = prescribed_motion(params, 1e-3, 2.0, amplitude=0.05, frequency=1.0)
    generic = HomogeneousDifferentiator(
        1e-3, model=lambda y, u: (0.0, b1 * u + a1 * math.sin(y)), discretization=scheme
    )
    generic.reset(motion.theta[0])
    code = SCHEME_IMPLICIT if scheme == "implicit" else SCHEME_EULER
    x1, x2 = motion.theta[0], 0.0
    for k in range(1, motion.theta.shape[0]):
        y, i = motion.theta[k], motion.current[k]
        start = b1 * i + a1 * math.sin(motion.theta[k - 1])
        end = b1 * i + a1 * math.sin(y)
        x1, x2, _ = homd2_step(x1, x2, y, start, end, 0.75, 7.0, 12.0, 1e-3, code)
        estimate = generic.step(y, i)
        np.testing.assert_allclose(estimate, [x1, x2], rtol=1e-12, atol=1e-14)


# --- convergence -----------------------------------------------------------------


def test_third_order_differentiator_finds_the_derivatives_of_a_parabola():
    # y = 1.5·t²: ẏ = 3t, ÿ = 3, y⃛ = 0, so the error system is unperturbed and
    # converges in finite time; the implicit scheme integrates the chain exactly.
    dt = 1e-3
    homd = HomogeneousDifferentiator(dt, order=3, alpha=0.9, gains=(6.0, 11.0, 6.0))
    homd.reset(0.0)
    t = np.arange(1, 8001) * dt
    for ti in t:
        estimate = homd.step(1.5 * ti**2)
    np.testing.assert_allclose(estimate, [1.5 * t[-1] ** 2, 3.0 * t[-1], 3.0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("scheme", ["euler", "implicit"])
def test_note_gains_converge_in_about_one_second(scheme):
    # Rig, 1 kHz, ideal encoders, plant under true-state LQR from θ = 0.02 rad.
    # Initial errors: θ̂ − θ = +0.05 rad; θ̇̂ − θ̇ = −0.2 rad/s; θ̇_r̂ − θ̇_r = −5 rad/s.
    params, dt = rig(), 1e-3
    ctrl = ControllerConfig.from_params(params).as_array()
    motion = simulate(params, (0.0, 0.02, 5.0, 0.2), 3.0, dt, ctrl)
    est = HomdEstimator(params, dt, discretization=scheme)
    estimates = run_estimator(est, motion, 0, 0, initial_error=0.05)
    pendulum = settling_time(dt, estimates[:, 1] - motion.theta_dot, 0.01 * 0.2)
    wheel = settling_time(dt, estimates[:, 2] - motion.wheel_speed, 0.01 * 5.0)
    # Measured: pendulum 0.47 s, wheel 0.96 s (both to 1 % of the initial error).
    assert 0.2 < pendulum < 1.0
    assert 0.5 < wheel < 1.5
    late = slice(int(2.0 / dt), None)
    assert np.max(np.abs(estimates[late, 1] - motion.theta_dot[late])) < 1e-6
    assert np.max(np.abs(estimates[late, 2] - motion.wheel_speed[late])) < 1e-5


def test_implicit_scheme_removes_the_euler_velocity_bias_on_a_fast_swing():
    # Free swing from 1.2 rad through the bottom (|θ̈| up to 50 rad/s²): any Euler
    # chain lags by about h·θ̈/2; the exact chain with a linear model part does not.
    params, dt = rig(), 1e-3
    motion = simulate(params, (0.0, 1.2, 0.0, 0.0), 6.0, dt)
    errors = {}
    for scheme in ("euler", "implicit"):
        estimates = run_estimator(HomdEstimator(params, dt, discretization=scheme), motion, 0, 0)
        errors[scheme] = error_figures(motion, estimates, settle=3.0)["pendulum_rms"]
    # Measured: Euler 5.9e-2 rad/s, implicit 8.7e-7 rad/s.
    assert errors["euler"] > 1e-2
    assert errors["implicit"] < 1e-4


# --- chatter -----------------------------------------------------------------------


def _rest_chatter(scale: float, dt: float, scheme: str) -> float:
    """Peak |θ̇̂| late at rest after a 0.05 rad initial error, gains k = (7λ, 12λ²)."""
    params = rig()
    gains = (7.0 * scale, 12.0 * scale**2)
    motion = prescribed_motion(params, dt, 6.0, amplitude=0.0)
    est = HomdEstimator(params, dt, gains=gains, wheel_gains=gains, discretization=scheme)
    estimates = run_estimator(est, motion, 0, 0, initial_error=0.05)
    return error_figures(motion, estimates, settle=4.0)["pendulum_peak"]


def test_euler_chatters_at_rest_with_the_homogeneous_scaling_and_implicit_does_not():
    # Gains (λk1, λ²k2) are the note's differentiator on the time scale λt, so at
    # a fixed h the Euler limit cycle is the note's one at step λh. Homogeneity
    # (weights 1 and α, degree α − 1) makes its velocity amplitude scale as
    # λ·(λh)^(α/(1−α)) = λ⁴h³ for α = 3/4: doubling λ multiplies it by 16.
    # Measured: λ = 10 → 2.4e-4 rad/s, λ = 20 → 3.84e-3 rad/s.
    euler_10 = _rest_chatter(10.0, 1e-3, "euler")
    euler_20 = _rest_chatter(20.0, 1e-3, "euler")
    assert euler_20 / euler_10 == pytest.approx(16.0, rel=0.05)
    assert euler_10 > 1e-5
    assert _rest_chatter(20.0, 1e-3, "implicit") < 1e-12


def test_at_the_note_gains_quantisation_not_the_scheme_dominates_at_1khz():
    # Rig encoders (10000 and 48 counts/rev), slow sine 0.02 rad at 0.5 Hz.
    params, dt = rig(), 1e-3
    motion = prescribed_motion(params, dt, 8.0, amplitude=0.02, frequency=0.5)
    hf = {}
    for scheme in ("euler", "implicit"):
        est = HomdEstimator(params, dt, discretization=scheme)
        estimates = run_estimator(est, motion, 10000, 48)
        hf[scheme] = error_figures(motion, estimates, settle=3.0)["pendulum_hf_rms"]
    # Measured 1.11e-4 vs 1.07e-4 rad/s: within 10 % of each other.
    assert hf["euler"] / hf["implicit"] == pytest.approx(1.0, abs=0.1)
    # The Euler limit cycle at rest, 2.4e-8 rad/s, is far below that noise.
    assert _rest_chatter(1.0, dt, "euler") < 1e-3 * hf["euler"]


def test_at_200_hz_with_faster_gains_euler_chatter_dominates():
    params, dt = rig(), 5e-3
    gains = (70.0, 1200.0)
    motion = prescribed_motion(params, dt, 8.0, amplitude=0.02, frequency=0.5)
    hf = {}
    for scheme in ("euler", "implicit"):
        est = HomdEstimator(params, dt, gains=gains, wheel_gains=gains, discretization=scheme)
        hf[scheme] = error_figures(motion, run_estimator(est, motion, 10000, 48), 3.0)[
            "pendulum_hf_rms"
        ]
    # Measured 9.4e-2 vs 2.2e-2 rad/s, ratio 4.3; the threshold 2 leaves room for the quantisation
    # pattern to change with the trajectory.
    assert hf["euler"] / hf["implicit"] > 2.0
