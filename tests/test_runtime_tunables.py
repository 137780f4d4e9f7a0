"""Tunables: validation with reasons, preparation (LQR, estimator), the loop-side wire check."""

from __future__ import annotations

import numpy as np
import pytest

from rwp_twin.control.lqr import design_lqr
from rwp_twin.estimators import make_estimator
from rwp_twin.estimators.layout import PARAM_SIZE
from rwp_twin.params import design_study, rig
from rwp_twin.runtime.tunables import (
    LQR_TOLERANCE,
    Tunables,
    TunablesError,
    from_wire,
    lqr_deviation,
    prepare,
)

DT = 1e-3


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"estimator": "kalman"}, "unknown 'kalman'"),
        ({"R": 0.0}, "R: must be positive"),
        ({"Q": [1.0, 2.0]}, "Q: expected 3 numbers"),
        ({"Q": [1.0, -2.0, 1.0]}, r"Q\[1\]: must not be negative"),
        ({"K": [1.0, float("nan"), 3.0]}, r"K\[1\]: must be finite"),
        ({"noise_std": -0.1}, "noise_std: must not be negative"),
        ({"sensor_bias": "big"}, "sensor_bias: expected a number"),
        ({"tilt_limit": 2.0}, r"tilt_limit: 2 is outside \[0\.001, 1\]"),
        ({"estimator_options": {"alpha": 0.8, "nope": 1}}, "has no option 'nope'"),
        ({"flywheel": {"colour": 1.0}}, "unknown key 'colour'"),
        ({"speed": 3}, "unknown tunable 'speed'"),
    ],
)
def test_invalid_values_are_rejected_with_the_field_and_reason(changes, reason):
    with pytest.raises(TunablesError, match=reason):
        Tunables.defaults(rig()).replace(**changes)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"max_current": 8.0}, "exceeds the motor's 5 A"),
        ({"estimator": "homd", "estimator_options": {"alpha": 1.5}}, "alpha"),
        ({"flywheel": {"mass": -1.0}}, "flywheel.*mass: must be positive"),
        ({"Q": [0.0, 0.0, 0.0]}, "LQR"),
    ],
)
def test_values_invalid_for_the_rig_are_rejected_by_prepare(changes, reason):
    tunables = Tunables.defaults(rig()).replace(**changes)
    with pytest.raises(TunablesError, match=reason):
        prepare(tunables, rig(), DT)


def test_prepare_builds_what_the_design_functions_build():
    params = rig()
    tunables = Tunables.defaults(
        params, estimator="homd-bias", estimator_options={"bias_gain": -0.05}, Q=[1.0, 0.5, 0.4]
    )
    prepared = prepare(tunables, params, DT)
    np.testing.assert_array_equal(
        prepared.controller.K, design_lqr(params, [1.0, 0.5, 0.4], 1.0, DT)
    )
    expected = make_estimator("homd-bias", params, DT, bias_gain=-0.05)
    assert prepared.estimator.kind == expected.kind
    np.testing.assert_array_equal(prepared.estimator.params_array(), expected.params_array())


def test_direct_gains_bypass_the_lqr():
    prepared = prepare(Tunables.defaults(rig(), K=[-300.0, -44.0, -0.76]), rig(), DT)
    assert prepared.controller.K == (-300.0, -44.0, -0.76)


def test_flywheel_override_changes_the_model_parameters():
    params = design_study()
    prepared = prepare(Tunables.defaults(params, flywheel={"diameter": 0.15}), params, DT)
    assert prepared.params.flywheel.diameter == 0.15
    assert prepared.params.rotor_inertia > params.rotor_inertia


def test_wire_round_trip_is_exact_and_cheap_checks_catch_tampering():
    params = rig()
    prepared = prepare(Tunables.defaults(params, estimator="reduced"), params, DT)
    wire = prepared.to_wire()
    assert from_wire(wire, params, DT) == prepared
    with pytest.raises(TunablesError, match="is not that of 'reduced'"):
        from_wire({**wire, "estimator_kind": 1}, params, DT)
    with pytest.raises(TunablesError, match=f"estimator_params: expected {PARAM_SIZE} numbers"):
        from_wire({**wire, "estimator_params": [0.0] * 3}, params, DT)
    with pytest.raises(TunablesError, match="lacks 'K'"):
        from_wire({k: v for k, v in wire.items() if k != "K"}, params, DT)
    direct = prepare(Tunables.defaults(params, K=[-300.0, -44.0, -0.76]), params, DT).to_wire()
    with pytest.raises(TunablesError, match="differs from tunable K"):
        from_wire({**direct, "K": [-310.0, -44.0, -0.76]}, params, DT)


def test_changing_the_estimator_drops_the_old_ones_options():
    tunables = Tunables.defaults(
        rig(), estimator="homd-bias", estimator_options={"bias_gain": -0.05}
    )
    assert tunables.replace(estimator="homd").estimator_options == ()
    assert Tunables.from_dict(tunables.to_dict()) == tunables


@pytest.mark.parametrize("factor", [1.05, 3.0])
def test_a_k_that_is_not_the_lqr_is_refused_when_the_snapshot_says_lqr(factor):
    """Probe C2: K None means "the LQR of Q, R"; a stable K of 1.05× or 3× that design was
    accepted and status then read K None while the loop ran the other K."""
    params = rig()
    wire = prepare(Tunables.defaults(params), params, DT).to_wire()
    assert wire["tunables"]["K"] is None
    with pytest.raises(TunablesError, match="is not the LQR design of Q, R at this loop's rate"):
        from_wire({**wire, "K": [factor * k for k in wire["K"]]}, params, DT)
    # The same K sent as the user's own is what it is, and accepted.
    own = prepare(Tunables.defaults(params, K=[factor * k for k in wire["K"]]), params, DT)
    assert from_wire(own.to_wire(), params, DT).gains() == {
        "K": [factor * k for k in wire["K"]], "source": "user"}


@pytest.mark.parametrize("rate", [100.0, 500.0, 1000.0, 2000.0])
@pytest.mark.parametrize(
    ("q", "r"),
    [((0.9, 0.6, 0.6), 1.0), ((1e6, 1e6, 1e6), 1e-6), ((1e-3, 0.0, 1e-6), 1e6),
     ((1e6, 0.0, 1e-6), 1e6), ((1.0, 1.0, 1e-6), 1e-6)],
)
def test_every_lqr_design_passes_the_loops_lqr_check(rate, q, r):
    """The loop's check must not refuse what prepare designs, at any rate and extreme weights."""
    params = rig()
    prepared = prepare(Tunables.defaults(params, Q=q, R=r), params, 1.0 / rate)
    assert lqr_deviation(params, q, r, prepared.controller.K, 1.0 / rate) <= LQR_TOLERANCE / 10
    assert from_wire(prepared.to_wire(), params, 1.0 / rate) == prepared


def test_status_reports_the_k_that_runs_and_where_it_came_from():
    from rwp_twin.runtime.config import LoopConfig
    from rwp_twin.runtime.engine import LoopEngine
    from tests.runtime_fakes import ScriptedBackend

    params = rig()
    prepared = prepare(Tunables.defaults(params), params, DT)
    engine = LoopEngine(params, ScriptedBackend(), prepared, LoopConfig(rate=1.0 / DT, arm=False))
    engine.step_headless()
    lqr = list(prepared.controller.K)
    assert engine.report.status()["gains"] == {"K": lqr, "source": "lqr"}
    own = [1.05 * k for k in lqr]
    engine.handle("set_tunables", prepare(Tunables.defaults(params, K=own), params, DT).to_wire())
    engine.step_headless()
    status = engine.report.status()
    assert status["gains"] == {"K": own, "source": "user"} and status["tunables"]["K"] == own
    assert engine.report.summary()["gains"] == {"K": own, "source": "user"}


def _with_friction(params, pivot: float, bearing: float):
    """``params`` with viscous friction [N·m·s] at the pivot and in the wheel's bearing."""
    import dataclasses

    return dataclasses.replace(
        params, pendulum=dataclasses.replace(params.pendulum, friction=pivot),
        flywheel=dataclasses.replace(params.flywheel, friction=bearing))


@pytest.mark.parametrize("rate", [100.0, 1000.0, 2000.0])
def test_an_identified_plants_friction_is_in_the_loops_lqr_check(rate):
    """An identified rig has viscous friction (bearing ≈ 0.0116/s of J_r, as `identify` finds
    on the shipped logs); the design keeps it, and so must the loop's check: a frictionless
    check refused every gain change of the identified twin (off by 0.25 % of |K|)."""
    base = rig()
    params = _with_friction(base, pivot=0.01 * base.J, bearing=0.0116 * base.rotor_inertia)
    q, r, dt = (0.9, 0.6, 0.6), 0.5, 1.0 / rate
    prepared = prepare(Tunables.defaults(params, Q=q, R=r), params, dt)
    assert lqr_deviation(params, q, r, prepared.controller.K, dt) <= LQR_TOLERANCE / 10
    assert from_wire(prepared.to_wire(), params, dt) == prepared
    # What the friction is worth: the same K against the frictionless model is refused.
    assert lqr_deviation(base, q, r, prepared.controller.K, dt) > LQR_TOLERANCE


def test_the_zoh_model_with_friction_tends_to_the_closed_form():
    """The matrix exponential (friction) and the closed form (none) are one model: at a
    friction of 1e-12 N·m·s they agree to 1e-10 of each entry's scale at 1 kHz (the
    difference is then the friction's own effect, ~1e-12·dt/J, plus rounding)."""
    from rwp_twin import checks
    from rwp_twin.control.lqr import zoh_current

    base = rig()
    phi, gamma = zoh_current(_with_friction(base, 1e-12, 1e-12), 1e-3)
    closed_phi, closed_gamma = checks.zoh_current_model(base.a1, base.b1, base.b2, 1e-3)
    np.testing.assert_allclose(phi, closed_phi, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gamma, closed_gamma, rtol=1e-10, atol=1e-14)
