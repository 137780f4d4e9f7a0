"""The real-time engine with the controller's modes: tilt band, falls, telemetry, commands."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.can.odrive.protocol import OdriveCodec, OdriveProtocol
from rwp_twin.can.protocol import EncoderEstimate
from rwp_twin.control.layout import MODE_BALANCE, MODE_SWING_UP
from rwp_twin.params import rig
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.channel import CommandRejectedError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import Tunables, TunablesError, prepare

RATE = 1000.0
PERIOD = 1.0 / RATE
HANGING = 3.14159  # the reset command's θ0 range is open at ±π


def make_engine(theta0=HANGING, **tunables):
    params = rig()
    backend = SimBackend(params, theta0=theta0, fixed_step=PERIOD, rng_seed=1)
    prepared = prepare(Tunables.defaults(params, **tunables), params, PERIOD)
    config = LoopConfig(rate=RATE, arm=True, ring_seconds=20.0)
    return LoopEngine(params, backend, prepared, config), backend


def table(engine):
    return TelemetryReader(engine.telemetry.buffer).latest(10**9)


def wrapped(theta):
    return np.remainder(np.asarray(theta) + math.pi, 2 * math.pi) - math.pi


def test_the_loop_swings_up_from_hanging_and_balances_armed_throughout():
    engine, _ = make_engine(start_mode="swing-up", after_fall="swing-up")
    assert engine.supervisor.band.half_width is None, "swing-up starts on the full circle"
    for _ in range(9000):
        engine.step_headless()
    rows = table(engine)
    assert engine.supervisor.armed, engine.report.safety_events()
    modes = rows[:, COLUMN_INDEX["controller_mode"]]
    assert modes[-1] == MODE_BALANCE and (modes == MODE_SWING_UP).any()
    assert abs(wrapped(rows[-1, COLUMN_INDEX["theta"]])) < 0.02
    assert engine.supervisor.band.half_width == engine.supervisor.limits.tilt_limit
    status = engine.report.status()
    assert status["mode"] == "armed" and status["controller_mode"] == "balance"
    assert 0.0 < status["balance_start"] < 9.0
    assert rows[-1, COLUMN_INDEX["balance_start"]] == pytest.approx(status["balance_start"])
    assert np.abs(rows[:, COLUMN_INDEX["wheel_speed"]]).max() < 500.0


def _balanced_then_tilted(policy):
    """Balance, then the measured tilt jumps beyond the cut-off (a bias step) before the
    estimate can follow: the loop's check order decides what happens."""
    engine, backend = make_engine(theta0=0.0, after_fall=policy)
    for _ in range(200):
        engine.step_headless()
    assert engine.supervisor.armed
    backend.set_sensors(bias=0.32, noise_std=0.0, pendulum_cpr=10000, wheel_cpr=48)
    engine.step_headless()
    return engine


def test_after_a_fall_with_swing_up_the_controller_leaves_balance_before_the_supervisor_cuts():
    engine = _balanced_then_tilted("swing-up")
    assert engine.step.mode_name == "swing-up"
    assert engine.supervisor.armed, engine.report.safety_events()
    assert engine.supervisor.band.half_width is None


def test_after_a_fall_with_stay_the_supervisor_cuts_as_before():
    engine = _balanced_then_tilted("stay")
    assert not engine.supervisor.armed
    assert engine.report.safety_events()[-1]["what"] == "tilt cut-off"
    assert engine.step.mode_name == "balance"


def test_after_a_fall_with_disarm_the_loop_disarms_and_goes_idle():
    engine = _balanced_then_tilted("disarm")
    assert engine.step.mode_name == "idle"
    assert not engine.supervisor.armed


def test_the_swing_up_command_switches_the_mode_and_an_arm_at_hanging_is_then_allowed():
    engine, _ = make_engine(start_mode="idle", after_fall="swing-up")
    engine.step_headless()
    engine.handle("disarm", {})
    engine.handle("controller_mode", {"mode": "balance"})
    with pytest.raises(CommandRejectedError, match="outside the tilt band"):
        engine.handle("arm", {})
    assert engine.handle("controller_mode", {"mode": "swing-up"}) == {
        "controller_mode": "swing-up"
    }
    engine.handle("arm", {})
    engine.step_headless()
    assert engine.supervisor.armed and engine.supervisor.current != 0.0
    with pytest.raises(CommandRejectedError, match="controller mode must be one of"):
        engine.handle("controller_mode", {"mode": "sideways"})
    with pytest.raises(CommandRejectedError, match="mode must be a name"):
        engine.handle("controller_mode", {"mode": 3})


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"start_mode": "upside-down"}, "tunable start_mode: unknown 'upside-down'"),
        ({"after_fall": "cry"}, "tunable after_fall: unknown 'cry'"),
        ({"swing_gain": -1.0}, "tunable swing_gain"),
        ({"catch_margin": 0.99}, "tunable catch_margin"),
    ],
)
def test_bad_mode_tunables_are_rejected_with_the_field(changes, match):
    with pytest.raises(TunablesError, match=match):
        Tunables.defaults(rig(), **changes)


def test_the_emulated_can_rig_lets_the_pendulum_turn_past_hanging_unwrapped():
    """Swing-up needs the full circle: the emulator's plant must not clamp θ, and the angle
    the host decodes must be the unwrapped one (raw = −θ + 0.5 rad on this rig)."""
    host = OdriveProtocol([0, 1], 0.0369, OdriveCodec())
    config = EmulatorConfig(theta0=0.3, watchdog_timeout=0.0, hold_when_idle=False)
    emulator = OdriveEmulator(rig(), config, rng_seed=1)
    emulator.start(0.0)
    for message in host.startup_frames(0, 5.0, 300.0):
        emulator.handle(message, 0.0)
    t, deepest = 0.0, 0.0
    while t < 1.5:  # released near upright, no friction: it falls through hanging
        t += 1e-3
        emulator.update(t)
        deepest = max(deepest, emulator.plant.state[1])
    assert deepest > 1.5 * math.pi, f"θ reached only {deepest:.3f} rad"
    decoded = [host.decode(m) for m in emulator.pop_due(t)]
    pendulum = [e for e in decoded if isinstance(e, EncoderEstimate) and e.node == 1][-1]
    assert -(pendulum.position - 0.5) == pytest.approx(emulator.plant.state[1], abs=1e-3)
