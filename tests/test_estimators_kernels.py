"""The dispatcher, the factory and the contract the closed loop relies on."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from numba import njit

import rwp_twin.estimators as estimators
from rwp_twin.errors import UserError
from rwp_twin.estimators import (
    BIAS_KINDS,
    ESTIMATE_SIZE,
    ESTIMATOR_CLASSES,
    ESTIMATOR_NAMES,
    KIND_TRUE,
    PARAM_SIZE,
    STATE_SIZE,
    FiniteDifferenceEstimator,
    estimator_options,
    estimator_reset,
    estimator_step,
    make_estimator,
)
from rwp_twin.params import design_study, rig

DT = 1e-3
NAMES = list(ESTIMATOR_NAMES)


def test_names_kinds_and_sizes_are_the_contract():
    assert ESTIMATOR_NAMES == {
        "true": 0,
        "homd": 1,
        "homd-bias": 2,
        "constant-gain": 3,
        "canonical": 4,
        "reduced": 5,
        "finite-difference": 6,
    }
    assert (ESTIMATE_SIZE, STATE_SIZE, PARAM_SIZE) == (4, 8, 31)
    assert set(ESTIMATOR_CLASSES) == set(ESTIMATOR_NAMES)
    for name, cls in ESTIMATOR_CLASSES.items():
        assert cls.kind == ESTIMATOR_NAMES[name] and cls.name == name
    for kind in ("KIND_HOMD", "KIND_HOMD_BIAS", "KIND_CONSTANT_GAIN", "KIND_CANONICAL"):
        assert getattr(estimators, kind) == ESTIMATOR_NAMES[kind[5:].lower().replace("_", "-")]


def test_kernel_signatures_are_the_contract():
    assert list(inspect.signature(estimator_reset.py_func).parameters) == [
        "kind", "state", "est_params", "y_theta", "y_wheel"
    ]
    assert list(inspect.signature(estimator_step.py_func).parameters) == [
        "kind", "state", "est_params", "y_theta", "y_wheel", "current", "dt", "out"
    ]


def test_unknown_name_or_option_is_a_user_error_listing_the_choices():
    with pytest.raises(UserError, match=r"unknown estimator 'kalman'.*homd-bias.*finite-diff"):
        make_estimator("kalman", rig(), DT)
    with pytest.raises(UserError, match=r"unknown option 'gain'.*bias_gain"):
        make_estimator("homd-bias", rig(), DT, gain=-0.01)
    with pytest.raises(UserError, match="none"):
        make_estimator("true", rig(), DT, alpha=0.8)
    with pytest.raises(UserError, match="dt must be positive"):
        make_estimator("homd", rig(), -1e-3)
    assert "discretization" in estimator_options("reduced")


def test_defaults_are_the_notes():
    homd = make_estimator("homd", rig(), DT).params_array()
    np.testing.assert_array_equal(homd[5:11], [0.75, 7.0, 12.0, 0.75, 7.0, 12.0])
    assert make_estimator("homd-bias", rig(), DT).params_array()[11] == -0.033
    np.testing.assert_array_equal(
        make_estimator("constant-gain", rig(), DT).params_array()[11:14], [546.0, 1100.0, -508.0]
    )
    p = rig()
    np.testing.assert_allclose(homd[:3], [p.a1, p.b1, p.b2])
    assert homd[3] == 1.0  # implicit
    assert make_estimator("homd", rig(), DT, discretization="euler").params_array()[3] == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_reset_then_steps_give_finite_estimates_with_nan_only_where_promised(name):
    est = make_estimator(name, rig(), DT)
    est.reset(0.01, 0.2)
    for k in range(50):
        out = est.step(0.01 + 1e-5 * k, 0.2 + 3e-3 * k, 0.1)
    if est.kind == KIND_TRUE:
        assert np.all(np.isnan(out))
        return
    assert np.all(np.isfinite(out[:3]))
    assert np.isfinite(out[3]) == (est.kind in BIAS_KINDS)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "bad",
    [
        {"y_theta": math.nan},
        {"y_wheel": math.inf},
        {"current": math.nan},
        {"dt": 0.0},
        {"dt": math.nan},
        {"dt": -1e-3},
    ],
)
def test_non_finite_input_holds_the_state_and_writes_nan(name, bad):
    est = make_estimator(name, rig(), DT)
    state, params = np.zeros(STATE_SIZE), est.params_array()
    out = np.zeros(ESTIMATE_SIZE)
    estimator_reset(est.kind, state, params, 0.01, 0.0)
    estimator_step(est.kind, state, params, 0.0101, 0.001, 0.1, DT, out)
    before = state.copy()
    args = {"y_theta": 0.0102, "y_wheel": 0.002, "current": 0.1, "dt": DT} | bad
    estimator_step(est.kind, state, params, args["y_theta"], args["y_wheel"], args["current"],
                   args["dt"], out)
    np.testing.assert_array_equal(state, before)
    if est.kind != KIND_TRUE:
        assert np.all(np.isnan(out))
        estimator_step(est.kind, state, params, 0.0102, 0.002, 0.1, DT, out)
        assert np.all(np.isfinite(out[:3]))


def test_unknown_kind_writes_nan():
    out = np.zeros(ESTIMATE_SIZE)
    estimator_step(99, np.zeros(STATE_SIZE), np.zeros(PARAM_SIZE), 0.0, 0.0, 0.0, DT, out)
    assert np.all(np.isnan(out))


def test_true_kind_leaves_out_to_the_loop():
    out = np.arange(4.0)
    state = np.full(STATE_SIZE, 7.0)
    estimator_reset(KIND_TRUE, state, np.zeros(PARAM_SIZE), 0.1, 0.2)
    estimator_step(KIND_TRUE, state, np.zeros(PARAM_SIZE), 0.1, 0.2, 0.0, DT, out)
    np.testing.assert_array_equal(out, np.arange(4.0))
    np.testing.assert_array_equal(state, 7.0)


@pytest.mark.parametrize("name", NAMES)
def test_reset_starts_at_the_measurement_with_zero_rates(name):
    est = make_estimator(name, design_study(), DT)
    est.state[:] = 5.0
    est.reset(0.03, -1.0)
    if est.kind == KIND_TRUE:
        np.testing.assert_array_equal(est.state, 5.0)
        return
    np.testing.assert_array_equal(est.state, [0.03, 0.0, 0.0, -1.0, 0.0, 0.03, -1.0, 0.0])


def test_finite_difference_low_pass_is_the_exact_first_order_response():
    # A ramp y = v·t gives raw differences v; the filter started at 0 then reads
    # v·(1 − exp(−ω_c·t)) at every sample, exactly (ZOH discretisation).
    v, cutoff_hz = 0.7, 10.0
    est = FiniteDifferenceEstimator(rig(), DT, pendulum_cutoff_hz=cutoff_hz, wheel_cutoff_hz=2)
    est.reset(0.0, 0.0)
    for k in range(1, 201):
        t = k * DT
        out = est.step(v * t, -3.0 * v * t, 0.0)
        # The differences of the rounded samples are v only to ~1e-13 relative.
        assert out[1] == pytest.approx(v * (1 - math.exp(-2 * math.pi * cutoff_hz * t)), rel=1e-9)
        assert out[2] == pytest.approx(-3 * v * (1 - math.exp(-2 * math.pi * 2.0 * t)), rel=1e-9)
        assert out[0] == v * t


@njit(cache=True)
def _many_ticks(kind, state, params, steps):
    out = np.zeros(4)
    for k in range(steps):
        estimator_step(kind, state, params, 0.01 * math.sin(k * 1e-3), 0.003 * k, 0.1, 1e-3, out)
    return out[0]


@pytest.mark.parametrize("name", NAMES)
def test_steps_do_not_allocate(name):
    nrt = pytest.importorskip("numba.core.runtime._nrt_python")
    from numba.core.runtime import rtsys

    est = make_estimator(name, rig(), DT)
    state, params = np.zeros(STATE_SIZE), est.params_array()
    estimator_reset(est.kind, state, params, 0.0, 0.0)
    _many_ticks(est.kind, state, params, 2)
    nrt.memsys_enable_stats()
    try:
        counts = []
        for steps in (10, 10_000):
            before = rtsys.get_allocation_stats().alloc
            _many_ticks(est.kind, state, params, steps)
            counts.append(rtsys.get_allocation_stats().alloc - before)
    finally:
        nrt.memsys_disable_stats()
    # The loop's own `out` is one allocation per call; the steps add none.
    assert counts[0] == counts[1]
