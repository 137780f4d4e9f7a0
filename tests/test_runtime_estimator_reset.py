"""The reset_estimator command: the estimator restarts from the next reading, nothing else moves.

Headless, tick by tick: the HOMD with bias estimation has converged to the injected δ;
after the command the very next tick's estimate is exactly that of a fresh estimator
started from that tick's reading (so d̂ is back at its initial value, 0), the plant,
the supervisor's mode and its wheel-speed check carry on, and d̂ converges again.
"""

from __future__ import annotations

import numpy as np
import pytest

from rwp_twin.control.step import ControlStep
from rwp_twin.params import design_study
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import Tunables, prepare

RATE = 1000.0
PERIOD = 1.0 / RATE
BIAS = 0.01
# d̂ reaches 95% of δ in about 5 s with the note's gains (L = −0.033, α = 0.75, k = (7, 12)).
SETTLE_TICKS = 7000
ESTIMATE = ("theta_hat", "theta_dot_hat", "wheel_speed_hat", "bias_hat")


def _engine() -> LoopEngine:
    params = design_study()
    backend = SimBackend(params, fixed_step=PERIOD, rng_seed=3)
    tunables = Tunables.defaults(params, estimator="homd-bias", sensor_bias=BIAS)
    return LoopEngine(params, backend, prepare(tunables, params, PERIOD), LoopConfig(rate=RATE))


def _rows(engine: LoopEngine) -> np.ndarray:
    return TelemetryReader(engine.telemetry.buffer).latest(10**9)


def _col(table: np.ndarray, name: str) -> np.ndarray:
    return table[:, COLUMN_INDEX[name]]


def test_reset_estimator_restarts_the_bias_estimate_and_nothing_else():
    engine = _engine()
    for _ in range(SETTLE_TICKS):
        engine.step_headless()
    converged = _col(_rows(engine), "bias_hat")[-1]
    assert converged == pytest.approx(BIAS, rel=0.05)

    reply = engine.handle("reset_estimator", {})
    assert reply == {"estimator": "homd-bias", "restarts_at_tick": SETTLE_TICKS}
    engine.step_headless()
    table = _rows(engine)
    before, after = table[SETTLE_TICKS - 1], table[SETTLE_TICKS]
    assert after[COLUMN_INDEX["tick"]] == SETTLE_TICKS

    # Exactly a fresh estimator started from this tick's reading: this tick holds (the
    # reading it was reset from is not integrated again), the next one steps it once.
    fresh = ControlStep(engine.prepared.params, engine.prepared.estimator,
                        engine.prepared.controller, PERIOD)
    y_theta, y_wheel = after[COLUMN_INDEX["theta_measured"]], after[
        COLUMN_INDEX["wheel_angle_measured"]]
    fresh.reset(y_theta, y_wheel, timestamp=0.0)
    assert fresh.tick(y_theta, y_wheel, 0.0, timestamp=0.0) == 0.0
    assert np.all(np.isnan(after[[COLUMN_INDEX[n] for n in ESTIMATE]]))
    assert after[COLUMN_INDEX["current_command"]] == 0.0
    engine.step_headless()
    following = _rows(engine)[SETTLE_TICKS + 1]
    fresh.tick(following[COLUMN_INDEX["theta_measured"]],
               following[COLUMN_INDEX["wheel_angle_measured"]],
               following[COLUMN_INDEX["current_measured"]], timestamp=PERIOD)
    restarted = following[[COLUMN_INDEX[n] for n in ESTIMATE]]
    np.testing.assert_allclose(restarted, fresh.estimate, rtol=0, atol=1e-12)
    assert abs(following[COLUMN_INDEX["bias_hat"]]) < 1e-3 * BIAS  # back near its initial 0

    # The plant, the drive and the tunables are untouched by it.
    assert after[COLUMN_INDEX["armed"]] == 1.0 and engine.supervisor.armed
    assert after[COLUMN_INDEX["bias_injected"]] == BIAS
    assert after[COLUMN_INDEX["tunables_version"]] == before[COLUMN_INDEX["tunables_version"]]
    assert abs(after[COLUMN_INDEX["theta"]] - before[COLUMN_INDEX["theta"]]) < 1e-4
    (event,) = [e for e in engine.report.events if e["kind"] == "command"
                and e["what"] == "reset_estimator"]
    assert event["reason"] == "accepted" and event["tick"] == SETTLE_TICKS - 1

    # And it converges again from scratch.
    for _ in range(SETTLE_TICKS):
        engine.step_headless()
    assert _col(_rows(engine), "bias_hat")[-1] == pytest.approx(BIAS, rel=0.05)
    assert engine.supervisor.armed


def test_reset_estimator_keeps_the_supervisors_wheel_speed_check():
    """Unlike a plant reset, the encoders did not jump: the supervisor's encoder-difference
    wheel speed (one value per 20 ms window) must not drop to 0 for a window."""
    engine = _engine()
    for _ in range(700):  # the wheel spins at about −75 rad/s while d̂ is still small
        engine.step_headless()
    assert abs(engine.supervisor.wheel_speed) > 30.0
    engine.handle("reset_estimator", {})
    for _ in range(25):
        engine.step_headless()
    checked = _col(_rows(engine), "wheel_speed_checked")[700:]
    assert np.all(np.abs(checked) > 30.0)
    engine.handle("reset", {"theta0": 0.0})  # a plant reset does restart the speed check
    engine.step_headless()
    assert engine.supervisor.wheel_speed == 0.0
