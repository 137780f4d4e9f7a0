"""The real-time loop on the accelerometers: the simulated backend reports the boards'
readings and the loop's estimator gets the observer's angle, as the fused runner does."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.params import rig
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import Tunables, TunablesError, prepare
from rwp_twin.sim.runner import simulate

RATE = 1000.0
PERIOD = 1.0 / RATE


def make_engine(accelerometers=True, **tunables):
    params = rig()
    backend = SimBackend(params, theta0=0.05, fixed_step=PERIOD, rng_seed=1,
                         accelerometers=accelerometers)
    prepared = prepare(Tunables.defaults(params, **tunables), params, PERIOD)
    return LoopEngine(params, backend, prepared, LoopConfig(rate=RATE)), params


def column(engine, name):
    return TelemetryReader(engine.telemetry.buffer).latest(10**9)[:, COLUMN_INDEX[name]]


def test_headless_loop_on_the_accelerometers_is_the_fused_run():
    engine, params = make_engine(pendulum_sensor="accelerometers")
    for _ in range(1500):
        engine.step_headless()
    reference = simulate(params, estimator="homd-bias", rate=RATE, duration=1.5, theta0=0.05,
                         rng_seed=1, pendulum_sensor="accelerometers")
    np.testing.assert_allclose(column(engine, "theta"), reference.theta, rtol=0, atol=1e-9)
    np.testing.assert_allclose(column(engine, "current_command"), reference.command, atol=1e-9)
    np.testing.assert_allclose(column(engine, "theta_sensed"), reference.measurement[:, 0],
                               atol=1e-9)
    # The encoder's reading stays in the telemetry beside the boards' own tilt.
    assert not np.allclose(column(engine, "theta_sensed"), column(engine, "theta_measured"),
                           atol=1e-4)
    assert np.isfinite(column(engine, "theta_accelerometers")).all()


def test_the_sensor_switches_live_through_the_tunables():
    engine, params = make_engine()
    for _ in range(300):
        engine.step_headless()
    assert np.array_equal(column(engine, "theta_sensed"), column(engine, "theta_measured"))
    switched = prepare(engine.prepared.tunables.replace(pendulum_sensor="accelerometers"),
                       params, PERIOD)
    engine.queue_tunables(switched)
    for _ in range(2000):
        engine.step_headless()
    after = slice(301, None)
    sensed, encoder = column(engine, "theta_sensed")[after], column(engine, "theta_measured")[after]
    assert not np.allclose(sensed, encoder, atol=1e-5)
    assert np.max(np.abs(column(engine, "theta")[after])) < 0.1  # still balancing


def test_a_backend_without_boards_keeps_the_encoder_and_says_so():
    engine, _ = make_engine(accelerometers=False, pendulum_sensor="accelerometers")
    for _ in range(50):
        engine.step_headless()
    assert np.array_equal(column(engine, "theta_sensed"), column(engine, "theta_measured"))
    assert any("reports no accelerometer readings" in e["reason"]
               for e in engine.report.events)


def test_a_bad_sensor_tunable_is_refused():
    with pytest.raises(TunablesError, match="tunable pendulum_sensor"):
        Tunables(pendulum_sensor="gyro")



def test_run_balances_on_the_accelerometers(tmp_path):
    out = tmp_path / "run.json"
    assert main(["run", "--preset", "rig", "--pendulum-sensor", "accelerometers", "--theta0",
                 "0.03", "--duration", "1.5", "--seed", "0", "--no-status",
                 "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["tunables"]["pendulum_sensor"] == "accelerometers"
    assert summary["backend"]["accelerometers"] is True
    assert not summary["faulted"]
    assert abs(summary["final"]["true_state"]["theta"]) < 0.05
