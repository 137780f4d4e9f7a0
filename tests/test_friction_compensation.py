"""Friction compensation in the current law (issue 22 item 6): the cure of a Coulomb
bearing's limit cycle, off by default and then the plain LQR bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rwp_twin.control.layout import CP_BEARING_LAW, CP_COMPENSATION, FRICTION_LAW_SIZE
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.modes import lqr_current
from rwp_twin.dashboard.limit_cycle import CYCLE_THETA, measure
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.params import Friction, params_from_toml, params_to_toml, rig
from rwp_twin.plant.friction import friction_torque
from rwp_twin.plant.simulated import friction_laws, with_coulomb
from rwp_twin.runtime.tunables import Tunables, TunablesError, prepare
from rwp_twin.sim.runner import simulate

BEARING = ('\n[friction.flywheel]\nlaw = "viscous+coulomb"\ncoulomb = 0.00295\n'
           'coulomb_speed = 0.001\n')
"""The identified rig's bearing Coulomb torque (issue 22 item 6)."""


def rig_with_bearing(ideal: bool = False):
    text = params_to_toml(rig()) + BEARING
    if ideal:
        text = text.replace("pendulum_cpr = 10000", "pendulum_cpr = 0")
        text = text.replace("wheel_cpr = 48", "wheel_cpr = 0")
    return params_from_toml(text, "bearing.toml")


def test_the_current_adds_the_bearing_torque_over_k_and_saturates() -> None:
    params = rig_with_bearing()
    on = ControllerConfig.from_params(params, dt=1e-3, friction_compensation=True).block_params()
    off = ControllerConfig.from_params(params, dt=1e-3).block_params()
    law = friction_laws(params)[1]
    assert on[CP_COMPENSATION] == 1.0 and off[CP_COMPENSATION] == 0.0
    assert np.array_equal(on[CP_BEARING_LAW:CP_BEARING_LAW + FRICTION_LAW_SIZE], law)
    k = params.motor.torque_constant
    for theta, rate, wheel in ((0.01, -0.1, 3.0), (-0.002, 0.05, -0.4), (0.0, 0.0, 2e-4)):
        expected = lqr_current(off, theta, rate, wheel) + friction_torque(law, 0, wheel) / k
        assert lqr_current(on, theta, rate, wheel) == pytest.approx(expected, rel=1e-15)
    # Saturation as the LQR's own: the sum is clamped at ±max_current (5 A).
    theta = -(4.99 + off[2] * 1.0) / off[0]  # the LQR alone asks 4.99 A, the bearing 0.08 A
    assert lqr_current(off, theta, 0.0, 1.0) == pytest.approx(4.99)
    assert lqr_current(on, theta, 0.0, 1.0) == 5.0
    assert lqr_current(on, -theta, 0.0, -1.0) == -5.0


def test_off_is_the_plain_lqr_bit_for_bit() -> None:
    # The flag gates the term: the law filled with the flag off runs exactly the default
    # controller's loop; on a rig without friction, on is off too.
    params = rig_with_bearing()
    config = ControllerConfig.from_params(params, dt=1e-3)
    plain = simulate(params, controller=config, duration=2.0, theta0=0.02)
    gated = dataclasses.replace(config, friction_compensation=False)
    again = simulate(params, controller=gated, duration=2.0, theta0=0.02)
    assert np.array_equal(plain.state, again.state)
    assert np.array_equal(plain.command, again.command)
    bare = rig()
    runs = [simulate(bare, controller=ControllerConfig.from_params(
        bare, dt=1e-3, friction_compensation=on), duration=2.0, theta0=0.02)
        for on in (False, True)]
    assert np.array_equal(runs[0].state, runs[1].state)


def test_the_law_in_the_model_and_the_current_removes_the_limit_cycle() -> None:
    # Ideal encoders, the bearing's Coulomb 0.00295 N·m, homd-bias, 20 s from 0.02 rad, the
    # last 10 s: a loop that does not know the law (estimator and current law on a model
    # without it, the friction the plant's alone, as before issue 17) cycles at 5.2 mrad
    # peak to peak, 0.86 Hz; with the law in the estimator's model part and in the current
    # law, 0.031 mrad (measured; the same run without any friction is at 0.037 mrad).
    params = rig_with_bearing(ideal=True)
    bare = dataclasses.replace(params, friction=Friction())
    unaware = simulate(params, estimator=make_estimator("homd-bias", bare, 1e-3),
                       controller=ControllerConfig.from_params(bare, dt=1e-3),
                       duration=20.0, theta0=0.02)
    cured = simulate(params, estimator=make_estimator("homd-bias", params, 1e-3),
                     controller=ControllerConfig.from_params(params, dt=1e-3,
                                                             friction_compensation=True),
                     duration=20.0, theta0=0.02)
    before = measure(unaware.t, unaware.state[:, 1], unaware.state[:, 2])
    after = measure(cured.t, cured.state[:, 1], cured.state[:, 2])
    assert before.cycling and before.theta_pp > 4e-3
    assert not after.cycling and after.theta_pp < 0.1e-3 < CYCLE_THETA


def test_the_tunable_switches_it_and_is_checked() -> None:
    params = rig_with_bearing()
    prepared = prepare(Tunables(friction_compensation=True), params, 1e-3)
    assert prepared.controller.friction_compensation
    assert prepared.controller.block_params()[CP_COMPENSATION] == 1.0
    assert not prepare(Tunables(), params, 1e-3).controller.friction_compensation
    with pytest.raises(TunablesError, match="friction_compensation: expected true or false"):
        Tunables(friction_compensation="yes")  # type: ignore[arg-type]
    with pytest.raises(UserError, match="friction_compensation needs the plant model"):
        ControllerConfig(K=(1.0, 1.0, 1.0), friction_compensation=True)


def test_the_command_line_coulomb_reaches_the_model() -> None:
    model = with_coulomb(rig(), 0.0, 0.00295)
    assert model.friction.flywheel.law == "viscous+coulomb"
    assert friction_laws(model)[1][1] == 0.00295
    assert with_coulomb(rig()) is rig() or with_coulomb(rig()) == rig()
