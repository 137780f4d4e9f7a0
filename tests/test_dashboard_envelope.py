"""The disturbance bounds the dashboard offers, checked against the project's closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin.control.lqr import design_lqr
from rwp_twin.dashboard.envelope import envelope, holdable_tilt, survives
from rwp_twin.dashboard.session import MAX_BIAS, MAX_KICK
from rwp_twin.params import design_study, rig
from rwp_twin.sim.runner import simulate

LIMITS = dict(max_current=5.0, tilt_limit=0.3, wheel_speed_limit=500.0)
PRESETS = {"rig": rig, "design-study": design_study}


def _gains(params):
    return tuple(float(k) for k in design_lqr(params, dt=1e-3))


def _envelope(params):
    return envelope(params, _gains(params), **LIMITS, max_bias=MAX_BIAS, max_kick=MAX_KICK)


def test_holdable_tilt_is_where_full_torque_meets_gravity():
    p = design_study()
    theta = holdable_tilt(p, 5.0)
    assert p.a1 * math.sin(theta) == pytest.approx(abs(p.b1) * 5.0, rel=1e-12)
    assert theta == pytest.approx(abs(p.b1) * 5.0 / p.a1, rel=1e-3)  # the 0.048 rad
    assert theta == pytest.approx(0.048, abs=5e-4)
    assert holdable_tilt(rig(), 5.0) == pytest.approx(0.140, abs=1e-3)


def test_the_ideal_loop_cannot_hold_a_tilt_beyond_the_holdable_one():
    p = design_study()
    beyond = holdable_tilt(p, 5.0) * 1.05
    assert not survives(p, _gains(p), **LIMITS, theta0=beyond)
    assert survives(p, _gains(p), **LIMITS, theta0=0.01)


def test_the_bias_bound_stays_below_the_wheel_speed_limit():
    p = rig()
    k = _gains(p)
    env = envelope(p, k, 5.0, 0.3, 20.0, max_bias=MAX_BIAS, max_kick=MAX_KICK)
    assert env.bias_at_wheel_limit == pytest.approx(20.0 * abs(k[2] / k[0]), rel=1e-12)
    assert env.bias <= env.bias_at_wheel_limit
    assert env.bias * abs(k[0] / k[2]) < 20.0


def test_the_rig_offers_more_than_the_design_study():
    wide, narrow = _envelope(rig()), _envelope(design_study())
    assert wide.bias > 2 * narrow.bias and wide.tilt > 2 * narrow.tilt
    # The finding: δ = 0.02 rad topples the design study; it must be refused there.
    assert narrow.bias < 0.02 < wide.bias


def _stays_up(params, **run) -> bool:
    trajectory = simulate(params, estimator="homd-bias", duration=4.0, **run)
    y = trajectory.measurement[:, 0]
    return bool(np.all(np.abs(y) <= LIMITS["tilt_limit"])
                and np.all(np.abs(trajectory.wheel_speed) <= LIMITS["wheel_speed_limit"])
                and abs(trajectory.theta[-1]) < 0.05)


def _with_bias(params, bias):
    return dataclasses.replace(params, sensors=dataclasses.replace(params.sensors,
                                                                   pendulum_bias=bias))


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_offered_bounds_survive_in_the_real_loop_and_twice_them_topples(name):
    """The loop with the dashboard's estimator (homd-bias) and the presets' encoders: the
    bound is safe, and not so timid that twice it would be safe too."""
    p = PRESETS[name]()
    env = _envelope(p)
    cases = {
        "bias": lambda f: _stays_up(_with_bias(p, f * env.bias)),
        "tilt": lambda f: _stays_up(p, theta0=f * env.tilt),
        "kick": lambda f: _stays_up(p, kicks=[(0.5, f * env.kick)]),
    }
    for what, stays_up in cases.items():
        assert stays_up(1.0), f"{name}: the offered {what} bound topples the loop"
        assert not stays_up(2.0), f"{name}: twice the offered {what} bound still stays up"
