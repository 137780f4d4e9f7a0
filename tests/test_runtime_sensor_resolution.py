"""Encoder resolution as a simulated-sensor tunable: validated, applied from the plant's next
reading, refused on a rig.

The check is the quantiser's defining property: with no noise, a reading y of an encoder
with c counts per revolution is a whole number of steps 2π/c (plant/sensors.py), and an ideal
encoder (c = 0) reads the true angle exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.params import rig
from rwp_twin.plant.sensors import SP_PENDULUM_CPR, SP_WHEEL_CPR
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.channel import CommandRejectedError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import MAX_CPR, Tunables, TunablesError, prepare
from tests.runtime_fakes import ScriptedBackend

PERIOD = 1e-3
SWITCH_AT = 40
"""Tick at which the new resolution is swapped in (the pendulum still moves from θ0)."""


def on_grid(angles: np.ndarray, cpr: int) -> np.ndarray:
    """Whether each angle [rad] is a whole number of steps 2π/cpr (to rounding error)."""
    counts = angles * cpr / (2 * math.pi)
    return np.abs(counts - np.round(counts)) < 1e-6


def test_the_defaults_are_the_parameters_encoders():
    tunables = Tunables.defaults(rig())
    assert (tunables.pendulum_cpr, tunables.wheel_cpr) == (10000, 48)
    assert Tunables.from_dict(tunables.to_dict()) == tunables
    assert Tunables.defaults(rig(), wheel_cpr=4096.0).wheel_cpr == 4096  # a JSON float


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (-1, rf"pendulum_cpr: -1 is outside \[0, {MAX_CPR}\]"),
        (10.5, "pendulum_cpr: must be a whole number, got 10.5"),
        (MAX_CPR + 1, rf"pendulum_cpr: {MAX_CPR + 1} is outside \[0, {MAX_CPR}\]"),
        (True, "pendulum_cpr: expected a number"),
        ("4096", "pendulum_cpr: expected a number"),
        (math.inf, "pendulum_cpr: must be finite"),
    ],
)
def test_invalid_resolutions_are_rejected_with_the_reason(value, reason):
    with pytest.raises(TunablesError, match=reason):
        Tunables.defaults(rig(), pendulum_cpr=value)


def _engine(theta0=0.05):
    params = rig()
    backend = SimBackend(params, theta0=theta0, fixed_step=PERIOD, rng_seed=2)
    prepared = prepare(Tunables.defaults(params), params, PERIOD)
    return LoopEngine(params, backend, prepared, LoopConfig(rate=1000.0)), backend


def test_a_new_resolution_applies_from_the_plants_next_reading():
    engine, backend = _engine()
    for _ in range(SWITCH_AT):
        engine.step_headless()
    change = engine.prepared.tunables.replace(pendulum_cpr=4096, wheel_cpr=0)
    reply = engine.handle("set_tunables", prepare(change, rig(), PERIOD).to_wire())
    assert reply["applies_at_tick"] == SWITCH_AT
    for _ in range(200):
        engine.step_headless()
    table = TelemetryReader(engine.telemetry.buffer).latest(10**9)
    theta = table[:, COLUMN_INDEX["theta_measured"]]
    wheel = table[:, COLUMN_INDEX["wheel_angle_measured"]]
    true_wheel = table[:, COLUMN_INDEX["wheel_angle"]]
    version = table[:, COLUMN_INDEX["tunables_version"]]
    assert version[SWITCH_AT - 1] == 1 and version[SWITCH_AT] == 2
    # The snapshot is in force at tick SWITCH_AT, whose reading was already taken: the
    # readings on the new grids start at the next tick.
    old, new = slice(0, SWITCH_AT + 1), slice(SWITCH_AT + 1, None)
    assert on_grid(theta[old], 10000).all() and on_grid(wheel[old], 48).all()
    assert on_grid(theta[new], 4096).all()
    assert not on_grid(theta[new], 10000).all()  # the grid really changed (it is not 0 only)
    np.testing.assert_array_equal(wheel[new], true_wheel[new])  # ideal: no rounding at all
    assert not on_grid(wheel[new], 48).all()
    params = backend.plant.sensor_params
    assert (params[SP_PENDULUM_CPR], params[SP_WHEEL_CPR]) == (4096, 0)
    (applied,) = [e for e in engine.report.events if e["kind"] == "tunables"]
    assert applied["changes"] == {"pendulum_cpr": [10000, 4096], "wheel_cpr": [48, 0]}


def test_the_tunables_resolution_reaches_the_plant_at_start():
    params = rig()
    backend = SimBackend(params, fixed_step=PERIOD)
    prepared = prepare(Tunables.defaults(params, pendulum_cpr=2000, wheel_cpr=0), params, PERIOD)
    LoopEngine(params, backend, prepared, LoopConfig(rate=1000.0))
    assert (backend.plant.sensor_params[SP_PENDULUM_CPR], backend.plant.sensor_params[
        SP_WHEEL_CPR]) == (2000, 0)


def test_a_rig_refuses_a_resolution_change():
    """On a real rig the encoders decide: the loop refuses the change with the reason."""
    params = rig()
    backend = ScriptedBackend()
    backend.set(0.0)
    prepared = prepare(Tunables.defaults(params), params, PERIOD)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=1000.0, arm=False))
    engine.step_headless()
    for field in ("pendulum_cpr", "wheel_cpr"):
        wire = prepare(prepared.tunables.replace(**{field: 4096}), params, PERIOD).to_wire()
        with pytest.raises(CommandRejectedError, match=f"{field} needs the simulated plant"):
            engine.handle("set_tunables", wire)
    assert engine.version == 1
