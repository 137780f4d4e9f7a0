"""What the loop remembers: safety events apart from command floods; timing across resets."""

from __future__ import annotations

import math

import pytest

from rwp_twin.params import design_study
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.events import SAFETY_FIRST, SAFETY_RECENT, EventLog
from rwp_twin.runtime.stats import LogHistogram, TimingStats
from rwp_twin.runtime.tunables import Tunables, prepare

RATE = 1000.0
PERIOD = 1.0 / RATE


def _falling_engine() -> LoopEngine:
    """Design-study from 0.2 rad: its 5 A clamp holds only ≈ 0.048 rad, so it falls to the
    0.3 rad tilt cut-off within a second."""
    params = design_study()
    backend = SimBackend(params, theta0=0.2, fixed_step=PERIOD, rng_seed=1)
    prepared = prepare(Tunables.defaults(params), params, PERIOD)
    return LoopEngine(params, backend, prepared, LoopConfig(rate=RATE))


def _run_until_cut_off(engine: LoopEngine, limit: int = 3000) -> None:
    for _ in range(limit):
        engine.step_headless()
        if any(e["what"] == "tilt cut-off" for e in engine.report.safety_events()):
            return
    raise AssertionError(f"no tilt cut-off in {limit} ticks: {engine.report.safety_events()}")


def test_a_flood_of_disarm_commands_keeps_the_tilt_cut_off_in_status_and_summary() -> None:
    engine = _falling_engine()
    _run_until_cut_off(engine)
    for n in range(6911):  # the probe's count, between ticks as a client would send them
        engine.handle("disarm", {})
        if n % 50 == 0:
            engine.step_headless()
    assert sum(e["kind"] == "command" for e in engine.report.events) == 1000
    cut_offs = [e for e in engine.report.status()["safety_events"] if e["what"] == "tilt cut-off"]
    assert len(cut_offs) == 1, engine.report.status()["safety_events"]
    summary = engine.run_headless(1)
    assert [e["what"] for e in summary["safety_events"]] == ["tilt cut-off",
                                                             "zero current on exit"]
    assert summary["safety_events_total"] == 2 and summary["safety_events_dropped"] == 0


def test_a_flood_of_e_stops_keeps_the_first_trip_and_counts_what_was_dropped() -> None:
    engine = _falling_engine()
    _run_until_cut_off(engine)
    floods = 3 * (SAFETY_FIRST + SAFETY_RECENT)
    for _ in range(floods):  # every e-stop is a safety event of its own
        engine.handle("estop", {})
    summary = engine.run_headless(1)
    events = summary["safety_events"]
    assert events[0]["what"] == "tilt cut-off", "the first trip is what explains the rest"
    assert events[-1]["what"] == "zero current on exit", "the newest are kept too"
    assert len(events) == SAFETY_FIRST + SAFETY_RECENT
    total = 1 + floods + 1
    assert summary["safety_events_total"] == total
    assert summary["safety_events_dropped"] == total - len(events)


def test_event_log_orders_both_histories_by_tick() -> None:
    log = EventLog()
    for tick, kind in enumerate(["command", "safety", "status", "fault", "command"]):
        log.add({"tick": tick, "kind": kind})
    assert [e["tick"] for e in log] == [0, 1, 2, 3, 4]
    assert [e["kind"] for e in log.safety()] == ["safety", "fault"]
    assert [e["kind"] for e in log.recent()] == ["command", "status", "command"]


def test_a_timing_reset_mid_run_leaves_the_whole_run_in_the_summary() -> None:
    engine = _falling_engine()
    # Headless ticks do not wait on the scheduler, so its stats are fed as a real loop would.
    stats = engine.scheduler.stats
    for k in range(100):  # 100 ticks 10 µs late, 1 ms apart
        stats.record_wake(k * PERIOD + 10e-6, 10e-6, 0)
    engine.handle("timing", {"reset": True})
    for k in range(100, 150):  # then 50 ticks 2 ms late, one of them skipping a deadline
        stats_now = engine.scheduler.stats
        stats_now.record_wake(k * PERIOD + 2e-3, 2e-3, 1 if k == 120 else 0)
    summary = engine.report.summary()
    whole, window = summary["timing"], summary["timing_window"]
    assert whole["ticks"] == 150 and window["ticks"] == 50
    assert whole["overruns"] == window["overruns"] == 1
    assert whole["late_ticks"] == window["late_ticks"] == 50
    assert whole["lateness_us"]["p50"] == pytest.approx(10.0, rel=0.011)
    assert window["lateness_us"]["p50"] == pytest.approx(2000.0, rel=0.011)
    assert whole["lateness_us"]["max"] == window["lateness_us"]["max"] == pytest.approx(2000.0)
    assert window["resets"] == 1 and window["since_tick"] == 0
    # 99 intervals in the first window, 49 in the second: the one across the reset is not.
    assert whole["period_us"]["mean"] == pytest.approx((99 * 1000 + 49 * 1000) / 148)


def test_without_a_reset_the_summary_says_there_is_no_window() -> None:
    engine = _falling_engine()
    summary = engine.run_headless(10)
    assert summary["timing_window"] is None


def test_combined_histograms_give_the_percentiles_of_all_values() -> None:
    a, b, both = LogHistogram(), LogHistogram(), LogHistogram()
    for i in range(1, 300):
        value = i * 1e-6
        (a if i % 3 else b).add(value)
        both.add(value)
    a.merge(b)
    assert a.percentiles((50.0, 99.0)) == both.percentiles((50.0, 99.0))
    assert (a.count, a.maximum, a.minimum) == (both.count, both.maximum, both.minimum)
    assert math.isclose(a.total, both.total)
    with pytest.raises(ValueError, match="different bins"):
        a.merge(LogHistogram(rel=0.02))
    with pytest.raises(ValueError, match="at least one"):
        TimingStats.combined([])


def test_the_printed_summary_names_the_window_and_the_dropped_events() -> None:
    from rwp_twin.commands.run import format_summary

    engine = _falling_engine()
    _run_until_cut_off(engine)
    engine.handle("timing", {"reset": True})
    for _ in range(2 * (SAFETY_FIRST + SAFETY_RECENT)):
        engine.handle("estop", {})
    summary = engine.run_headless(5)
    text = format_summary(summary)
    dropped = summary["safety_events_dropped"]
    assert dropped > 0
    assert f"safety events: {summary['safety_events_total']} ({dropped} in the middle" in text
    assert "(the whole run; a client's timing reset began a window at t" in text


def test_the_printed_true_state_says_it_is_from_before_the_exit_zero() -> None:
    """Probe E9: "current +0.000 A" beside "true: … I −3.750 A" read as current still flowing;
    the true state is the last reading's, taken before the exit's zero, and says so."""
    from rwp_twin.commands.run import format_summary

    engine = _falling_engine()
    text = format_summary(engine.run_headless(5))
    line = next(x for x in text.splitlines() if "θ̇r" in x and "I " in x and "true" in x)
    assert line.startswith("  true at the last reading (before the exit's zero current): θ ")


@pytest.mark.parametrize(("estimator", "has_bias"), [("finite-difference", False),
                                                     ("homd-bias", True)])
def test_the_final_line_names_a_bias_only_for_an_estimator_that_has_one(
    estimator: str, has_bias: bool
) -> None:
    """Review E7: the summary's final line read "bias nan rad" for an estimator without a
    bias state; it says so instead, and prints the bias of one that has it."""
    from rwp_twin.commands.run import format_summary

    params = design_study()
    backend = SimBackend(params, theta0=0.01, fixed_step=PERIOD, rng_seed=1)
    prepared = prepare(Tunables.defaults(params, estimator=estimator), params, PERIOD)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=RATE))
    text = format_summary(engine.run_headless(20))
    final = next(x for x in text.splitlines() if x.startswith("  final:"))
    assert "nan" not in final.lower(), final
    assert (", bias " in final) is has_bias, final
    assert ("no bias state" in final) is not has_bias, final
