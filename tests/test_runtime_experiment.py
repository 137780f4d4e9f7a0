"""An identification experiment through the loop engine (headless): the profile in place of
the controller, its envelope, its end and zero current on every way out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.experiments.profile import ExperimentSpec, profile_current
from rwp_twin.params import rig
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.experiment import ARM_RATE_LIMIT, FLOWING_READINGS, RATE_BASELINE
from rwp_twin.runtime.faults import FaultInjector
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.telemetry import COLUMN_INDEX, TelemetryReader
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.runtime_fakes import ScriptedBackend

RATE = 500.0
PERIOD = 1.0 / RATE


def make_engine(spec: ExperimentSpec, theta0: float = math.pi, limits: SafetyLimits | None = None,
                estimator: str = "homd"):
    params = rig()
    backend = FaultInjector(SimBackend(params, theta0=theta0, fixed_step=PERIOD, rng_seed=3))
    prepared = prepare(Tunables.defaults(params, estimator=estimator), params, PERIOD)
    config = LoopConfig(rate=RATE, experiment=spec, limits=limits, ring_seconds=30.0)
    return LoopEngine(params, backend, prepared, config), backend


def table(engine: LoopEngine) -> dict[str, np.ndarray]:
    rows = TelemetryReader(engine.telemetry.buffer).latest(10**9)
    return {name: rows[:, i] for name, i in COLUMN_INDEX.items()}


def run(engine: LoopEngine, seconds: float) -> dict:
    return engine.run_headless(round(seconds * RATE))


def sent_after_end(backend: FaultInjector, engine: LoopEngine) -> list[float]:
    """Currents the supervisor sent from the tick the experiment ended on."""
    currents = [v for call, v in backend.commands if call == "apply_current"]
    ended = [e for e in engine.report.events if e["kind"] == "experiment"][-1]["tick"]
    return currents[ended:]


def test_the_profile_replaces_the_controller_on_measured_time_and_ends_with_zero_current():
    spec = ExperimentSpec(kind="chirp", amplitude=1.0, duration=2.0, f0=0.5, f1=3.0)
    engine, backend = make_engine(spec)
    summary = run(engine, 3.0)
    # The end is the first reading at least 2 s after the start (the sum of the periods may
    # fall an ulp short of 2 s at the tick that would be exactly 2 s: one period more).
    assert summary["stop_reason"] in ("experiment complete: 2.000 s of chirp",
                                      "experiment complete: 2.002 s of chirp")
    assert not summary["faulted"]
    assert summary["final"]["current"] == 0.0
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    data = table(engine)
    armed = data["armed"] > 0.5
    # The command is the profile at the reading's time since the first armed reading
    # (the wheel stays far below the fade, so nothing is scaled).
    taken = data["t"] - data["measurement_age"]
    start = taken[armed][0]
    expected = [profile_current(engine.experiment.profile, x - start) for x in taken[armed]]
    np.testing.assert_allclose(data["current_command"][armed], expected, rtol=0, atol=1e-12)
    assert np.max(np.abs(data["current_command"])) > 0.95
    assert np.count_nonzero(armed) == pytest.approx(2.0 * RATE, abs=1)
    # Zero current from the end on: the supervisor disarmed, then the loop stopped.
    assert set(sent_after_end(backend, engine)) == {0.0}
    assert backend.commands[-1][0] in ("close", "disarm")
    # The pendulum stayed near hanging: the band never tripped.
    assert np.all(np.abs(data["theta_measured"][armed] - math.pi) < 0.5)


def test_the_estimator_runs_but_a_diverged_estimate_does_not_stop_an_open_loop_experiment():
    # homd-bias is unstable hanging (docs/design.md §8); the profile does not act on it.
    spec = ExperimentSpec(kind="steps", amplitude=1.0, duration=1.5)
    engine, _ = make_engine(spec, estimator="homd-bias")
    summary = run(engine, 2.0)
    assert summary["stop_reason"].startswith("experiment complete")
    assert np.any(np.isfinite(table(engine)["theta_dot_hat"]))


def test_starting_outside_the_band_refuses_to_arm_and_never_sends_current():
    spec = ExperimentSpec(kind="chirp", duration=1.0)
    engine, backend = make_engine(spec, theta0=0.0)  # upright: π away from the band's centre
    summary = run(engine, 1.5)
    reason = summary["stop_reason"]
    assert reason.startswith("experiment not started: arming refused for 1 s: measured")
    assert summary["duration"] == pytest.approx(1.0, abs=0.01)  # it tried for ARM_TIMEOUT
    assert "outside the tilt band (experiment: +3.142 ± 1 rad)" in reason
    assert [e["what"] for e in summary["safety_events"]] == ["arm refused", "zero current on exit"]
    assert {v for call, v in backend.commands if call == "apply_current"} == {0.0}


def test_a_pendulum_falling_through_the_band_is_not_armed_on():
    """Probe E6: from 0.1 rad off upright the pendulum falls through the band around hanging at
    ≈ 10 rad/s; the experiment used to arm as it passed and trip 0.16 s later. Arming needs it
    still (|θ̇| ≤ ARM_RATE_LIMIT) for FLOWING_READINGS readings, so no current ever flows."""
    spec = ExperimentSpec(kind="steps", amplitude=5.0, duration=2.0)
    engine, backend = make_engine(spec, theta0=0.1)
    summary = run(engine, 2.0)
    reason = summary["stop_reason"]
    assert reason.startswith("experiment not started: arming refused for 1 s"), reason
    assert f"arming needs |θ̇| ≤ {ARM_RATE_LIMIT:g} rad/s" in reason
    assert not [e for e in engine.report.events if e["what"] == "armed"]
    assert {v for call, v in backend.commands if call == "apply_current"} == {0.0}


def test_a_pendulum_at_rest_arms_after_readings_spanning_the_rate_baseline():
    spec = ExperimentSpec(kind="chirp", amplitude=1.0, duration=0.5)
    engine, _ = make_engine(spec)
    run(engine, 1.0)
    armed = [e for e in engine.report.events if e["what"] == "armed"]
    assert len(armed) == 1
    # The first reading's θ̇ needs a partner RATE_BASELINE earlier; then FLOWING_READINGS more.
    assert armed[0]["t"] == pytest.approx(RATE_BASELINE + FLOWING_READINGS * PERIOD,
                                          abs=2 * PERIOD)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"band_centre": 1e300}, "band_centre must be an angle within ±2π rad"),
        ({"duration": 1e300}, "experiment duration: 1e+300 s is above 600 s"),
        ({"amplitude": 1e300}, "experiment amplitude: 1e+300 A is above"),
        ({"f0": 1e-300, "f1": 1.0}, "experiment f0: 1e-300 Hz is below 0.001 Hz"),
    ],
)
def test_an_experiment_spec_beyond_what_is_physical_is_refused(changes, message):
    with pytest.raises(ValueError, match=message.replace("+", r"\+")):
        ExperimentSpec(**changes)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"kind": "chirp", "f1": 300.0}, "f1: 300 Hz is above the loop's Nyquist frequency 250 Hz"),
        ({"kind": "steps", "step_time": 1e-300}, "step_time: 1e-300 s is shorter than the loop"),
    ],
)
def test_the_loop_refuses_an_experiment_its_sampling_cannot_play(changes, message):
    with pytest.raises(ValueError, match=message):
        LoopConfig(rate=RATE, experiment=ExperimentSpec(**changes))


def test_a_swing_beyond_the_band_trips_the_supervisor_and_aborts_with_zero_current():
    # A resonant doublet of 2 A swings the hanging pendulum far past a 0.1-rad band.
    spec = ExperimentSpec(kind="free-swing", amplitude=2.0, duration=5.0, push_time=0.45,
                          band_half_width=0.1)
    engine, backend = make_engine(spec)
    summary = run(engine, 5.0)
    trips = [e for e in summary["safety_events"] if e["what"] == "tilt cut-off"]
    assert trips, summary["safety_events"]
    assert "experiment: +3.142 ± 0.1 rad" in trips[0]["reason"]
    assert summary["stop_reason"].startswith("experiment aborted: tilt cut-off")
    assert summary["duration"] < 2.0
    assert set(sent_after_end(backend, engine)) == {0.0}
    assert summary["final"]["current"] == 0.0


def test_the_wheel_fade_keeps_the_wheel_below_the_trip():
    # A push of 3 A for 1 s would spin the wheel to ~90 rad/s; the trip is at 60 rad/s.
    limits = SafetyLimits(wheel_speed_limit=60.0)
    spec = ExperimentSpec(kind="free-swing", amplitude=3.0, duration=3.0, push_time=1.0)
    engine, _ = make_engine(spec, limits=limits)
    summary = run(engine, 3.5)
    assert summary["stop_reason"].startswith("experiment complete"), summary["safety_events"]
    data = table(engine)
    speed = np.abs(data["wheel_speed"])
    soft, limit = spec.fade(60.0)
    assert (soft, limit) == pytest.approx((36.0, 48.0))
    assert np.max(speed) < 60.0  # never at the trip
    assert np.max(speed) > soft  # the profile did push the wheel into the fade
    faded = (np.abs(data["current_command"]) < 3.0 - 1e-9) & (data["armed"] > 0.5)
    assert np.any(faded)


def test_a_fault_in_the_tick_zeroes_the_current_and_ends_the_experiment():
    spec = ExperimentSpec(kind="chirp", amplitude=1.0, duration=5.0)
    engine, backend = make_engine(spec)
    backend.schedule = [("backend-error", 0.5)]
    summary = run(engine, 2.0)
    assert summary["faulted"]
    assert summary["final"]["current"] == 0.0
    currents = [v for call, v in backend.commands if call == "apply_current"]
    assert any(c != 0.0 for c in currents)
    assert backend.commands[-1][0] in ("close", "disarm")
    assert currents[-1] == 0.0


def test_a_client_disarm_aborts_the_experiment():
    spec = ExperimentSpec(kind="chirp", amplitude=1.0, duration=5.0)
    engine, _ = make_engine(spec)
    for _ in range(200):
        engine.step_headless()
    engine.supervisor.disarm("a client said so")
    engine.step_headless()
    assert engine.report.stop_reason == "experiment aborted: disarmed: a client said so"
    engine.stop("test over")
    assert engine.supervisor.current == 0.0


def test_a_stale_first_reading_is_retried_until_the_supervisor_accepts_one():
    """A rig's first reading may predate the loop (the bus was quiet): the experiment arms
    once fresh readings flow instead of giving up at tick 0 (or arming on the old one and
    tripping on the gap to the next)."""
    params = rig()
    backend = ScriptedBackend()
    prepared = prepare(Tunables.defaults(params, estimator="homd"), params, PERIOD)
    spec = ExperimentSpec(kind="free-swing", amplitude=1.0, duration=0.2, push_time=0.05)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=RATE, experiment=spec))
    backend.set(-0.5, theta=math.pi)  # half a second old at tick 0
    for _ in range(10):
        engine.step_headless()
    assert not engine.supervisor.armed and engine.report.stop_reason is None
    for _ in range(140):
        if engine.report.stop_reason is not None:
            break
        backend.set(engine.now + PERIOD, theta=math.pi)  # fresh from now on
        engine.step_headless()
    engine.stop("test over")
    assert engine.report.stop_reason == "experiment complete: 0.200 s of free-swing"
    commands = backend.commands()
    first = next(i for i, c in enumerate(commands) if c != 0.0)
    # Tick 10 brings the first fresh reading; three more in a row show that readings flow.
    assert first == 10 + FLOWING_READINGS
    assert commands[first : first + 25] == [1.0] * 25
    assert commands[first + 25 : first + 50] == [-1.0] * 25
    assert set(commands[first + 50 :]) == {0.0}
    assert len(commands) >= first + 101  # it ran its 0.2 s, then zero on the way out
