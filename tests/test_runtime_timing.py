"""Time as measured: the engine integrates the measurements' own timestamps (issue 12, item 1).

Every test here runs the engine on a virtual clock (``LoopEngine.tick`` with the times
a test chooses), so stalls are injected exactly and nothing depends on the machine.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rwp_twin.estimators import estimator_step
from rwp_twin.params import Params, design_study
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.faults import FaultInjector
from rwp_twin.runtime.supervisor import MODE_ARMED
from rwp_twin.runtime.tunables import Tunables, prepare

RATE = 1000.0
PERIOD = 1.0 / RATE


def biased(params: Params, bias: float) -> Params:
    return dataclasses.replace(
        params, sensors=dataclasses.replace(params.sensors, pendulum_bias=bias)
    )


class VirtualClock:
    """Drives ``engine.tick`` at times the test picks; the plant follows the clock."""

    def __init__(self, engine: LoopEngine) -> None:
        self.engine, self.index, self.now = engine, -1, 0.0

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            self.tick_after(PERIOD)

    def tick_after(self, elapsed: float) -> None:
        self.index += 1
        self.now += elapsed if self.index > 0 else 0.0
        lateness = max(0.0, elapsed - PERIOD)
        self.engine.tick(self.index, self.now, self.now, lateness)

    def events(self) -> str:
        return "; ".join(f"{e['what']}: {e['reason']}" for e in self.engine.report.safety_events())


def design_study_engine(config: LoopConfig | None = None, faults: bool = False):
    """The dashboard's scenario: design study, homd-bias, δ = 0.01 rad, on the wall-clock
    plant (no fixed step: the plant advances by whatever time the clock says passed)."""
    params = biased(design_study(), 0.01)
    backend = SimBackend(params, theta0=0.0, rng_seed=3)
    if faults:
        backend = FaultInjector(backend)
    prepared = prepare(Tunables.defaults(design_study(), sensor_bias=0.01), design_study(), PERIOD)
    engine = LoopEngine(design_study(), backend, prepared, config or LoopConfig(rate=RATE))
    return engine, backend, VirtualClock(engine)


def test_a_5_ms_stall_after_an_estimator_reset_no_longer_topples_the_design_study():
    """The replay of the dashboard test's failure: δ = 0.01 rad, d̂ on its way, the estimator
    reset, a 5 ms stall 300 ms later. The stall's sample integrates all 6 ms."""
    engine, backend, clock = design_study_engine()
    clock.run(3000)
    assert engine.supervisor.mode == MODE_ARMED, clock.events()
    engine.restart_estimation(encoder_moved=False)
    clock.run(300)
    step = engine.step
    state, last = step.est_state.copy(), step.last_time
    clock.tick_after(PERIOD + 5e-3)
    m = engine.measurement
    assert m.timestamp - last == pytest.approx(6e-3, abs=1e-12)
    expected = np.empty(4)
    estimator_step(step.kind, state, step.est_params, m.theta, m.wheel_angle, m.current,
                   6e-3, expected)
    np.testing.assert_allclose(step.estimate, expected, rtol=0, atol=1e-12)
    clock.run(2000)
    theta = backend.plant.state[1]
    assert engine.supervisor.mode == MODE_ARMED, f"disarmed: {clock.events()}"
    assert abs(theta) < 0.02, f"θ = {theta:+.4f} rad after the stall; events: {clock.events()}"


def test_a_gap_of_max_missed_periods_disarms_with_the_reason_and_restarts_the_estimator():
    engine, backend, clock = design_study_engine(LoopConfig(rate=RATE, max_missed_periods=8))
    clock.run(500)
    clock.tick_after(8 * PERIOD)  # 7 periods missed: under the limit
    assert engine.supervisor.mode == MODE_ARMED, clock.events()
    clock.run(100)
    clock.tick_after(9 * PERIOD)  # 8 missed: the limit
    assert engine.supervisor.mode != MODE_ARMED
    (trip,) = [e for e in engine.report.safety_events() if e["what"] == "missed ticks"]
    assert trip["reason"] == "9.0 ms since the last sample: 8 periods of 1 ms missed (limit 8)"
    assert trip["tick"] == clock.index
    assert backend.plant is not None and engine.supervisor.current == 0.0
    # The estimator starts afresh from the sample after the gap: NaN estimate, then values.
    assert np.all(np.isnan(engine.step.estimate))
    clock.run(1)
    assert np.all(np.isfinite(engine.step.estimate[:3]))


def test_a_repeated_measurement_is_held_not_integrated_twice():
    engine, backend, clock = design_study_engine(faults=True)
    clock.run(400)
    backend.freeze()
    clock.run(1)  # the first frozen tick: the frozen reading is the one just used
    estimate, command = engine.step.estimate.copy(), engine.supervisor.current
    est_state = engine.step.est_state.copy()
    clock.run(5)
    np.testing.assert_array_equal(engine.step.estimate, estimate)
    np.testing.assert_array_equal(engine.step.est_state, est_state)
    assert engine.supervisor.current == command != 0.0
    backend.frozen = None
    before = engine.step.last_time
    clock.run(1)
    # The next new reading integrates the whole 7 ms since the one held.
    assert engine.step.last_time - before == pytest.approx(7 * PERIOD, abs=1e-12)
    assert not np.array_equal(engine.step.estimate, estimate)


def test_max_missed_periods_must_be_a_whole_number_of_at_least_one():
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_missed_periods must be a whole number"):
            LoopConfig(max_missed_periods=bad)
