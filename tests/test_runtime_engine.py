"""The loop engine, headless: one code path with the simulator, faults, commands, tunables."""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest

from rwp_twin.params import rig
from rwp_twin.plant.sensors import SP_NOISE_STD
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.channel import CommandClient, CommandRejectedError, CommandServer
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.faults import FaultInjector
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import Tunables, prepare
from rwp_twin.sim.runner import simulate
from tests.runtime_fakes import ScriptedBackend

RATE = 1000.0
PERIOD = 1.0 / RATE


def biased_rig(bias: float = 0.01):
    params = rig()
    sensors = dataclasses.replace(params.sensors, pendulum_bias=bias)
    return dataclasses.replace(params, sensors=sensors)


def make_engine(params=None, theta0=0.05, faults=False, **tunables):
    params = params or biased_rig()
    backend = SimBackend(params, theta0=theta0, fixed_step=PERIOD, rng_seed=1)
    if faults:
        backend = FaultInjector(backend)
    prepared = prepare(Tunables.defaults(params, **tunables), params, PERIOD)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=RATE))
    return engine, backend


def rows(engine):
    return TelemetryReader(engine.telemetry.buffer).latest(10**9)


def column(table, name):
    return table[:, COLUMN_INDEX[name]]


def test_headless_engine_is_the_simulator_tick_for_tick():
    """The runtime runs ControlStep, not a loop of its own: same trajectory as the simulator."""
    params = biased_rig()
    engine, _ = make_engine(params)
    for _ in range(2000):
        engine.step_headless()
    table = rows(engine)
    reference = simulate(
        params, estimator="homd-bias", rate=RATE, duration=2.0, theta0=0.05, rng_seed=1
    )
    np.testing.assert_allclose(column(table, "theta"), reference.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(column(table, "current_command"), reference.command, atol=1e-12)
    np.testing.assert_allclose(column(table, "bias_hat"), reference.estimate[:, 3], atol=1e-12)
    assert np.all(column(table, "armed") == 1.0)


def test_frozen_measurement_gives_zero_current_within_the_stale_limit():
    engine, backend = make_engine(faults=True)
    for _ in range(500):
        engine.step_headless()
    frozen_at = engine.report.summary()["ticks"]
    backend.freeze()
    for _ in range(100):
        engine.step_headless()
    table = rows(engine)
    after = table[frozen_at:]
    age = column(after, "measurement_age")
    current = column(after, "current_command")
    limit = engine.supervisor.limits.stale_limit
    first_zero = int(np.argmax(current == 0.0))
    # Current flows while the reading is young enough, and is zero from the first tick beyond.
    assert np.all(current[:first_zero] != 0.0)
    assert age[first_zero] > limit and age[first_zero - 1] <= limit + 1e-12
    assert np.all(current[first_zero:] == 0.0)
    assert engine.supervisor.mode == 0
    (stale,) = [e for e in engine.report.safety_events() if e["what"] == "stale measurement"]
    assert stale["tick"] == frozen_at + first_zero


class ExplodingStep:
    """Wraps the real ControlStep; its tick raises once ``calls`` ticks have run."""

    def __init__(self, step, calls):
        self.inner, self.calls = step, calls

    def tick(self, *args, **kwargs):
        self.calls -= 1
        if self.calls < 0:
            raise FloatingPointError("injected estimator failure")
        return self.inner.tick(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_an_exception_in_the_estimator_zeroes_the_current_and_stops_the_loop():
    engine, backend = make_engine(faults=True)
    engine.step = ExplodingStep(engine.step, calls=300)
    summary = engine.run_headless(1000)
    assert summary["faulted"] and summary["ticks"] == 301
    assert summary["stop_reason"] == "fault: FloatingPointError: injected estimator failure"
    faults = [e for e in summary["safety_events"] if e["kind"] == "fault"]
    assert len(faults) == 1 and "test_runtime_engine.py" in faults[0]["where"]
    # The fault zeroes and disarms at once; the exit path does it again and closes.
    calls = [c for c, _ in backend.commands]
    assert calls[-6:] == ["apply_current"] * 2 + ["disarm", "apply_current", "disarm", "close"]
    currents = [v for c, v in backend.commands if c == "apply_current"]
    assert currents[-3] != 0.0 and currents[-2:] == [0.0, 0.0]
    assert column(rows(engine), "current_command")[-1] == 0.0
    with pytest.raises(RuntimeError, match="the loop has stopped"):
        engine.step_headless()


def test_a_backend_error_takes_the_same_fault_path():
    engine, backend = make_engine(faults=True)
    for _ in range(10):
        engine.step_headless()
    backend.fail()
    engine.step_headless()
    assert engine.report.faulted and "injected backend error" in engine.report.stop_reason
    assert engine.supervisor.current == 0.0


def test_a_tunables_change_is_in_force_at_the_next_tick():
    params = biased_rig()
    engine, _ = make_engine(params)
    for _ in range(1000):
        engine.step_headless()
    gains = (-250.0, -38.0, -0.6)
    new = prepare(engine.prepared.tunables.replace(K=gains), params, PERIOD)
    reply = engine.handle("set_tunables", new.to_wire())
    assert reply == {"version": 2, "applies_at_tick": 1000}
    engine.step_headless()
    table = rows(engine)
    before, after = table[999], table[1000]
    assert before[COLUMN_INDEX["tunables_version"]] == 1
    assert after[COLUMN_INDEX["tunables_version"]] == 2
    estimate = after[[COLUMN_INDEX[n] for n in ("theta_hat", "theta_dot_hat", "wheel_speed_hat")]]
    expected = -float(np.dot(gains, estimate))
    assert after[COLUMN_INDEX["current_request"]] == pytest.approx(expected, rel=1e-12)
    (applied,) = [e for e in engine.report.events if e["kind"] == "tunables"]
    assert applied["changes"]["K"] == [None, list(gains)] and applied["tick"] == 1000


def test_invalid_tunables_are_rejected_with_a_reason_and_change_nothing():
    engine, _ = make_engine()
    engine.step_headless()
    wire = engine.prepared.to_wire()
    wire["tunables"] = {**wire["tunables"], "noise_std": -1.0}
    with pytest.raises(CommandRejectedError, match="noise_std: must not be negative"):
        engine.handle("set_tunables", wire)
    engine.step_headless()
    assert engine.version == 1


def test_a_rig_backend_refuses_simulation_only_tunables():
    params = rig()
    backend = ScriptedBackend()
    backend.set(0.0)
    prepared = prepare(Tunables.defaults(params), params, PERIOD)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=RATE, arm=False))
    engine.step_headless()
    wire = prepare(prepared.tunables.replace(sensor_bias=0.02), params, PERIOD).to_wire()
    with pytest.raises(CommandRejectedError, match="sensor_bias needs the simulated plant"):
        engine.handle("set_tunables", wire)
    with pytest.raises(CommandRejectedError, match="kick needs the simulated plant"):
        engine.handle("kick", {"impulse": 0.01})


def test_estop_reset_arm_and_kick_commands():
    engine, _ = make_engine(theta0=0.0)
    for _ in range(10):
        engine.step_headless()
    engine.handle("estop", {})
    engine.step_headless()
    assert engine.report.status()["mode"] == "e-stop" and engine.supervisor.current == 0.0
    with pytest.raises(CommandRejectedError, match="e-stop is latched"):
        engine.handle("arm", {})
    engine.handle("reset", {"theta0": 0.45})
    engine.step_headless()
    with pytest.raises(CommandRejectedError, match="tilt"):
        engine.handle("arm", {})
    engine.handle("reset", {"theta0": 0.02})
    engine.step_headless()
    assert engine.handle("arm", {}) == {"mode": "armed"}
    theta_dot = engine.report.summary()["final"]["true_state"]["theta_dot"]
    engine.handle("kick", {"impulse": 0.01})
    engine.step_headless()
    kicked = engine.report.summary()["final"]["true_state"]["theta_dot"]
    assert kicked - theta_dot == pytest.approx(0.01 / rig().J, rel=0.05)
    with pytest.raises(CommandRejectedError, match=r"impulse: 3 N·m·s is outside \[-0\.5, 0\.5\]"):
        engine.handle("kick", {"impulse": 3.0})
    with pytest.raises(CommandRejectedError, match="unknown command 'dance'"):
        engine.handle("dance", {})
    engine.handle("shutdown", {})
    assert engine.report.stop_reason == "shutdown requested by a client"


@pytest.mark.parametrize(
    ("command", "args", "reason"),
    [
        # Probe: the wire accepted "impulse": "0.4" as a string.
        ("kick", {"impulse": "0.4"}, "impulse: expected a number, got '0.4'"),
        ("kick", {"impulse": math.nan}, "impulse: must be finite"),
        ("reset", {"theta0": "0.1"}, "theta0: expected a number, got '0.1'"),
        ("reset", {"theta0": 4.0}, r"theta0: 4 rad is outside \(-3\.14159, 3\.14159\)"),
    ],
)
def test_command_arguments_must_be_numbers_in_range(command, args, reason):
    engine, _ = make_engine()
    engine.step_headless()
    with pytest.raises(CommandRejectedError, match=reason):
        engine.handle(command, args)
    assert engine.report.stop_reason is None


def test_an_arm_pipelined_behind_a_reset_is_judged_on_the_new_state():
    """Probe: `reset theta0=1.0` then `arm` in one burst answered "armed" (14 of 20) and
    tripped on the next tick."""
    engine, _ = make_engine(theta0=0.0)
    engine.step_headless()
    engine.handle("disarm", {})
    engine.handle("reset", {"theta0": 1.0})
    with pytest.raises(CommandRejectedError, match="no measurement yet"):
        engine.handle("arm", {})
    engine.step_headless()
    with pytest.raises(CommandRejectedError,
                       match=r"measured tilt \+1\.0\d\d rad outside the tilt band"):
        engine.handle("arm", {})
    assert engine.report.status()["mode"] == "disarmed"


def _tampered(engine, **changes):
    wire = engine.prepared.to_wire()
    for key, value in changes.items():
        if value == "b1=0":  # the loop's own array with one model constant changed
            wire[key] = [v if i != 1 else 0.0 for i, v in enumerate(wire[key])]
        elif value == "each=1e300":  # the loop's own array's length, every entry huge
            wire[key] = [1e300] * len(wire[key])
        elif key in wire:
            wire[key] = value
        else:
            wire["tunables"] = {**wire["tunables"], key: value}
    return wire


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        # Probe: any finite K was accepted from a raw client.
        ({"K": [1000.0, 0.0, 0.0]}, r"is unstable at 1000 Hz under zero-order hold"),
        ({"K": [1e6, 1e6, 1e6]}, r"is unstable at 1000 Hz"),
        ({"K": [1e300, 0.0, 0.0]}, r"tunable K\[0\]: 1e\+300 is outside"),
        ({"estimator_params": "each=1e300"}, r"estimator_params\[0\]: 1e\+300 is outside"),
        ({"estimator_params": "b1=0"}, r"b1 = 0 is not the loop's"),
        ({"estimator_options": {"bias_gain": -1e308}}, r"bias_gain: -1e\+308 is outside"),
        ({"estimator_options": {"gains": [1e308, 1e308]}},
         r"gains\[0\]: 1e\+308 is outside"),
    ],
)
def test_the_loop_rechecks_what_a_client_prepared(changes, reason):
    engine, _ = make_engine()
    engine.step_headless()
    wire = _tampered(engine, **changes)
    with pytest.raises(CommandRejectedError, match=reason):
        engine.handle("set_tunables", wire)
    engine.step_headless()
    assert engine.version == 1


def test_a_diverged_estimate_trips_the_supervisor_with_a_reason():
    engine, _ = make_engine(theta0=0.0)
    for _ in range(50):
        engine.step_headless()
    assert engine.report.status()["mode"] == "armed"
    engine.step.est_state[:] = math.nan  # what an overflowing differentiator leaves behind
    engine.step_headless()
    assert engine.report.status()["mode"] == "disarmed"
    trips = [e for e in engine.report.events if e["what"] == "estimator diverged"]
    assert trips and "not finite" in trips[0]["reason"]


def test_stop_leaves_zero_current_and_a_final_row():
    engine, _ = make_engine()
    engine.run_headless(200)
    table = rows(engine)
    assert column(table, "current_command")[-1] == 0.0
    assert column(table, "armed")[-1] == 0.0
    assert math.isclose(column(table, "t")[-1], 200 * PERIOD)


def test_sensor_settings_of_the_tunables_reach_the_plant_at_start():
    _, backend = make_engine(rig(), sensor_bias=0.02, noise_std=1e-4)
    assert backend.sensor_bias() == 0.02
    assert backend.plant.sensor_params[SP_NOISE_STD] == 1e-4


def test_shutdown_policy_stops_the_loop_once_its_clients_are_gone(tmp_path):
    """In real time, in this process: a client comes and goes; the loop then stops by itself."""
    params = rig()
    backend = SimBackend(params, theta0=0.02)
    prepared = prepare(Tunables.defaults(params), params, 1 / 200.0)
    server = CommandServer(tmp_path / "loop.sock")
    config = LoopConfig(
        rate=200.0, duration=10.0, rt_priority=0, on_clients_gone="shutdown", client_timeout=0.3
    )
    engine = LoopEngine(params, backend, prepared, config, server=server)

    def visit() -> None:
        client = CommandClient(server.path, timeout=10.0)
        client.request("status")
        client.close()

    visitor = threading.Thread(target=visit)
    visitor.start()
    try:
        summary = engine.run_realtime()
    finally:
        visitor.join()
        server.close()
    assert summary["stop_reason"] == "no client connected for 0.3 s"
    assert summary["final"]["current"] == 0.0 and 0.3 < summary["duration"] < 5.0


WARM_UP_PROBE = """
import json
from rwp_twin.params import rig
from rwp_twin.plant.kernels import plant_kick
from rwp_twin.runtime.backend import SimBackend

backend = SimBackend(rig())
before = len(plant_kick.signatures)
backend.warm_up(1e-3)
print(json.dumps([before, len(plant_kick.signatures)]))
"""


def test_warm_up_loads_the_kick_before_the_first_tick():
    """Probe: the first kick on a fresh loop stalled it ~3 ms while numba loaded the kick's
    compiled code. In a fresh interpreter (fresh dispatchers) warm_up must load it, so a
    client's first kick costs a tick nothing extra."""
    import json
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", WARM_UP_PROBE], capture_output=True, text=True,
                         timeout=600, check=True)
    before, after = json.loads(run.stdout.strip().splitlines()[-1])
    assert before == 0, "the probe's fresh interpreter had loaded the kick already"
    assert after == 1, "warm_up left the kick's compiled code unloaded"
