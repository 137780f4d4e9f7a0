"""Bias observers: their linear algebra, convergence on the true plant, the cos q guard.

Unless stated otherwise: rig preset, 1 kHz, ideal encoders, bias δ = 0.02 rad
on the pendulum angle, every estimate starting at d̂ = 0 with the true plant
integrated alongside (plant_harness).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from plant_harness import settling_time, simulate

from rwp_twin.bench.chatter import prescribed_motion, run_estimator
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.errors import UserError
from rwp_twin.estimators import (
    CanonicalBiasObserver,
    ConstantGainBiasObserver,
    HomdBiasObserver,
    HomdEstimator,
    ReducedOrderBiasObserver,
    make_estimator,
)
from rwp_twin.estimators.bias_observer import canonical_gains, error_matrix
from rwp_twin.estimators.layout import P_CANONICAL_C0, P_REDUCED_L0
from rwp_twin.params import rig

DELTA = 0.02
DT = 1e-3


def _upright_motion(duration: float = 6.0):
    params = rig()
    ctrl = ControllerConfig.from_params(params).as_array()
    return simulate(params, (0.0, 0.05, 0.0, 0.0), duration, DT, ctrl)


def _bias_error(estimator, motion, cpr=(0, 0)) -> np.ndarray:
    with np.errstate(all="ignore"):
        return run_estimator(estimator, motion, *cpr, bias=DELTA)[:, 3] - DELTA


# --- linear algebra of the note's §5 ---------------------------------------------


@pytest.mark.parametrize("cos_q", [1.0, -1.0, 0.3, -0.6])
def test_constant_gain_error_polynomial_is_the_notes(cos_q):
    a1, (l1, l2, l3) = rig().a1, (546.0, 1100.0, -508.0)
    poly = np.poly(error_matrix(a1, cos_q, np.array([l1, l2, l3])))
    np.testing.assert_allclose(poly, [1.0, l1 + l3, l2, -a1 * cos_q * l3], rtol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3), st.floats(1.0, 100.0))
def test_no_constant_gain_is_stable_both_up_and_down(gains, a1):
    # The constant term −a1·cos q·l3 changes sign between cos q = ±1.
    stable = [
        np.max(np.linalg.eigvals(error_matrix(a1, c, np.array(gains))).real) < 0 for c in (1, -1)
    ]
    assert not all(stable)


def test_default_constant_gain_is_stable_up_and_unstable_down():
    a1, gains = rig().a1, np.array([546.0, 1100.0, -508.0])
    assert np.max(np.linalg.eigvals(error_matrix(a1, 1.0, gains)).real) < 0
    assert np.max(np.linalg.eigvals(error_matrix(a1, -1.0, gains)).real) > 0


@pytest.mark.parametrize("q", [0.0, 0.4, 1.2, 2.5, -2.0])
def test_canonical_transform_and_gains_are_the_notes(q):
    a1 = rig().a1
    c = math.cos(q)
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -a1 * c], [0.0, 0.0, 0.0]])
    a0 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    t = np.array([[0.0, 0.0, -a1 * c], [0.0, 1.0, 0.0], [1.0, 0.0, 1.0]])
    np.testing.assert_allclose(a0 @ t, t @ a, atol=1e-12)
    np.testing.assert_allclose(np.array([0.0, 0.0, 1.0]) @ t, [1.0, 0.0, 1.0])
    c2, c1, c0 = 36.0, 428.0, 1680.0  # poles −10, −12, −14
    l0 = -np.array([c0, c1, c2])  # A0 + L0·C0 has characteristic polynomial s³ + c2 s² + c1 s + c0
    np.testing.assert_allclose(np.poly(a0 + np.outer(l0, [0.0, 0.0, 1.0])), [1, c2, c1, c0])
    expected = -np.linalg.solve(t, l0)
    got = canonical_gains(a1, c, c0, c1, c2, 1e-9)
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    np.testing.assert_allclose(
        np.poly(error_matrix(a1, c, np.array(got))), [1, c2, c1, c0], rtol=1e-8
    )


@pytest.mark.parametrize("cos_q", [0.0, 0.05, -0.1, 0.19])
def test_canonical_guard_keeps_the_frozen_polynomial_hurwitz_and_the_gains_bounded(cos_q):
    a1, guard = rig().a1, 0.2
    c2, c1, c0 = 36.0, 428.0, 1680.0
    gains = np.array(canonical_gains(a1, cos_q, c0, c1, c2, guard))
    poly = np.poly(error_matrix(a1, cos_q, gains))
    np.testing.assert_allclose(poly, [1, c2, c1, c0 * abs(cos_q) / guard], rtol=1e-9, atol=1e-9)
    assert max(abs(gains[0]), abs(gains[2])) <= c0 / (a1 * guard) + c2
    assert gains[1] == c1
    if cos_q != 0.0:
        assert np.max(np.roots(poly).real) < 0


# --- convergence near upright ----------------------------------------------------


def test_constant_gain_bias_converges_within_one_second_upright():
    error = _bias_error(ConstantGainBiasObserver(rig(), DT), _upright_motion())
    # Measured: 5 % of δ at 0.60 s, 2 % at 0.82 s, 1 % at 1.03 s.
    assert settling_time(DT, error, 0.02 * DELTA) < 1.0
    assert abs(error[-1]) < 1e-9


def test_canonical_bias_converges_with_its_designed_poles_upright():
    error = _bias_error(CanonicalBiasObserver(rig(), DT), _upright_motion())
    # Poles −10, −12, −14: measured 1 % of δ at 0.72 s.
    assert settling_time(DT, error, 0.01 * DELTA) < 1.0
    assert abs(error[-1]) < 1e-9


@pytest.mark.parametrize("cls", [HomdBiasObserver, ReducedOrderBiasObserver])
def test_homd_based_bias_estimates_converge_in_a_few_seconds_upright(cls):
    error = _bias_error(cls(rig(), DT), _upright_motion(8.0))
    # Measured 1 % of δ: homd-bias 2.6 s, reduced 2.4 s. With α = 0.75 the
    # authors' design ends on a small 9 Hz limit cycle (|d̂ − δ| up to 3e-5 rad,
    # the same at 4 kHz, so a property of the continuous observer), the
    # reduced-order observer below 1e-6 rad.
    assert settling_time(DT, error, 0.01 * DELTA) < 4.0
    assert np.max(np.abs(error[-2000:])) < 5e-3 * DELTA


def test_quantised_bias_estimate_averages_to_the_bias():
    motion = _upright_motion(8.0)
    for name in ("homd-bias", "reduced", "canonical", "constant-gain"):
        error = _bias_error(make_estimator(name, rig(), DT), motion, cpr=(10000, 48))
        # At rest the encoder shows θ + δ rounded to a count (6.3e-4 rad), so d̂
        # can only find δ to that count: here δ = 31.83 counts reads as 32,
        # +0.53 % of δ. The mean over the last second stays within 1 %.
        assert abs(np.mean(error[-1000:])) < 0.01 * DELTA, name


def test_plain_homd_velocity_is_off_by_the_predicted_amount_under_bias():
    # Pendulum held at θ = 0, encoder reads δ. The model part a1·sin(y) then errs by
    # ρ = a1·sin δ, and the steady state of the error system is k2·⌈e⌋^(2α−1) = ρ,
    # x̃2 = k1·⌈e⌋^α: the velocity estimate settles at k1·(ρ/k2)^(α/(2α−1)) = 0.168
    # rad/s. The implicit step's fixed point adds h·ρ/2 (its position channel
    # takes the correction by backward Euler).
    params = rig()
    motion = prescribed_motion(params, DT, 6.0, amplitude=0.0)
    estimates = run_estimator(HomdEstimator(params, DT), motion, 0, 0, bias=DELTA)
    rho = params.a1 * math.sin(DELTA)
    expected = 7.0 * (rho / 12.0) ** (0.75 / 0.5)
    assert estimates[-1, 1] == pytest.approx(expected + 0.5 * DT * rho, rel=1e-9)
    bias_free = run_estimator(HomdBiasObserver(params, DT), motion, 0, 0, bias=DELTA)
    # Left: its limit cycle, about 6e-4 rad/s RMS.
    assert np.max(np.abs(bias_free[-1000:, 1])) < 0.02 * expected


# --- away from upright ---------------------------------------------------------------

HANGING = (0.0, math.pi - 0.3, 0.0, 0.0)
"""Swinging ±0.3 rad about the bottom: cos q ≈ −1 throughout."""
SWINGING = (0.0, 1.2, 0.0, 0.0)
"""Released at 1.2 rad: swings through both horizontals, cos q from 0.36 to −1."""
ROTATING = (0.0, 0.3, 0.0, 4.0)
"""Enough energy to go over the top: cos q sweeps [−1, 1] every revolution."""


@pytest.mark.parametrize("x0", [HANGING, SWINGING, ROTATING], ids=["hanging", "swing", "rotate"])
def test_reduced_order_sign_switch_converges_on_every_trajectory(x0):
    motion = simulate(rig(), x0, 12.0, DT)
    error = _bias_error(ReducedOrderBiasObserver(rig(), DT), motion)
    # Measured 1 % of δ: hanging 2.5 s, swing 8.3 s, rotate 7.8 s.
    assert settling_time(DT, error, 0.01 * DELTA) < 10.0


def test_without_the_sign_switch_the_bias_runs_away_hanging():
    params = rig()
    motion = simulate(params, HANGING, 6.0, DT)
    wrong = ReducedOrderBiasObserver(params, DT)
    # L = +L0·sign(cos q): the kernel accepts what the class forbids.
    wrong._params[P_REDUCED_L0] = -wrong._params[P_REDUCED_L0]
    assert np.nanmax(np.abs(_bias_error(wrong, motion))) > 10 * DELTA
    # The HOMD-bias and constant-gain observers switch their bias gain with sign(cos q)
    # too since issue 18 (item 5); hanging they converge (tests/test_estimators_hanging.py).
    for estimator in (HomdBiasObserver(params, DT), ConstantGainBiasObserver(params, DT)):
        assert abs(_bias_error(estimator, motion)[-1]) < 0.1 * DELTA


@pytest.mark.parametrize("x0", [SWINGING, ROTATING], ids=["swing", "rotate"])
def test_canonical_guard_carries_the_estimate_through_cos_q_zero(x0):
    params = rig()
    motion = simulate(params, x0, 10.0, DT)
    guarded = _bias_error(CanonicalBiasObserver(params, DT, cos_guard=0.2), motion)
    # Measured 1 % of δ: swing 1.8 s, rotate 1.7 s; worst error 0.46 rad while
    # the rotating pendulum first crosses the horizontal with d̂ still far off.
    assert settling_time(DT, guarded, 0.01 * DELTA) < 4.0
    assert np.all(np.isfinite(guarded[1:]))
    bare = _bias_error(CanonicalBiasObserver(params, DT, cos_guard=1e-3), motion)
    # With gains up to c0/(a1·ε) ≈ 3.4e4 the estimate is lost at the first crossing.
    assert np.nanmax(np.abs(bare[-1000:])) > 1.0


# --- validation ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("homd-bias", {"bias_gain": 0.033}, "must be negative"),
        ("homd-bias", {"bias_gain": math.nan}, "must be negative"),
        ("reduced", {"bias_gain": -0.033}, "must be positive"),
        ("constant-gain", {"observer_gains": (546.0, 1100.0, 508.0)}, "unstable at upright"),
        ("constant-gain", {"observer_gains": (546.0, 1100.0)}, "expected 3 finite"),
        ("canonical", {"poles": (-10.0, 12.0, -14.0)}, "negative real part"),
        ("canonical", {"poles": (-10.0, -12.0 + 1j, -14.0)}, "conjugate pairs"),
        ("canonical", {"poles": (-10.0, -12.0)}, "expected 3 finite poles"),
        ("canonical", {"cos_guard": 0.0}, "cos_guard"),
        ("canonical", {"cos_guard": 1.5}, "cos_guard"),
        ("homd-bias", {"gains": (7.0, -12.0)}, "Hurwitz"),
        ("reduced", {"alpha": 0.4}, "alpha must lie"),
        ("constant-gain", {"wheel_gains": (0.0, 1.0)}, "Hurwitz"),
        ("finite-difference", {"pendulum_cutoff_hz": 0.0}, "cutoff"),
        ("finite-difference", {"wheel_cutoff_hz": math.inf}, "cutoff"),
        ("finite-difference", {"wheel_cutoff_hz": "fast"}, "expected a number"),
        ("homd-bias", {"bias_gain": None}, "expected a number"),
        ("homd", {"alpha": "0.7x"}, "expected a number"),
        ("homd", {"gains": ("a", 1.0)}, "gains must be 2 numbers"),
        ("constant-gain", {"observer_gains": "abc"}, "expected 3 finite"),
        ("canonical", {"poles": ["x", 1, 2]}, "expected 3 finite poles"),
    ],
)
def test_bad_observer_options_are_user_errors(name, options, message):
    with pytest.raises(UserError, match=message):
        make_estimator(name, rig(), DT, **options)


def test_complex_conjugate_poles_are_accepted():
    observer = CanonicalBiasObserver(rig(), DT, poles=(-10.0, -12.0 + 3j, -12.0 - 3j))
    c0, c1, c2 = observer.params_array()[P_CANONICAL_C0 : P_CANONICAL_C0 + 3]
    np.testing.assert_allclose(
        np.sort_complex(np.roots([1.0, c2, c1, c0])), [-12 - 3j, -12 + 3j, -10], atol=1e-9
    )
