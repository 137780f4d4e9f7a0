"""The supervisor's tilt band: around upright by default, moved for swing-up and experiments."""

from __future__ import annotations

import math

import pytest

from rwp_twin.runtime.supervisor import MODE_ARMED, MODE_DISARMED, SafetyLimits, Supervisor
from rwp_twin.runtime.tilt_band import TiltBand, wrap_angle
from tests.runtime_fakes import EventLog, ScriptedBackend

LIMITS = SafetyLimits(max_current=5.0, tilt_limit=0.3, wheel_speed_limit=100.0)


@pytest.mark.parametrize(
    ("angle", "wrapped"),
    [(0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
     (2 * math.pi + 0.25, 0.25), (-2 * math.pi - 0.25, -0.25), (7.0, 7.0 - 2 * math.pi)],
)
def test_wrap_angle_lands_in_minus_pi_to_pi(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


def test_a_band_around_hanging_judges_the_angle_modulo_whole_turns():
    band = TiltBand(math.pi, 0.5, "experiment")
    assert band.contains(math.pi) and band.contains(-math.pi + 0.4)
    assert band.contains(3 * math.pi - 0.4), "two turns later the pendulum hangs again"
    assert not band.contains(0.0) and not band.contains(math.pi - 0.6)
    assert not band.contains(math.nan)
    assert "experiment" in band.describe() and "0.5" in band.describe()


def test_the_full_circle_allows_every_finite_angle():
    band = TiltBand(0.0, None, "swing-up")
    assert all(band.contains(a) for a in (0.0, 1.0, math.pi, -7.5, 1e3))
    assert not band.contains(math.inf)


@pytest.mark.parametrize("width", [0.0, -0.1, 4.0, math.nan])
def test_a_bad_half_width_is_refused_with_the_value(width):
    with pytest.raises(ValueError, match="half-width"):
        TiltBand(0.0, width)


def _armed() -> tuple[Supervisor, ScriptedBackend, EventLog]:
    backend, log = ScriptedBackend(), EventLog()
    supervisor = Supervisor(backend, LIMITS, log)
    backend.set(0.0)
    assert supervisor.arm(0.0, backend.latest(), "test") is None
    return supervisor, backend, log


def test_default_band_is_the_tilt_limit_around_upright():
    supervisor, backend, log = _armed()
    backend.set(0.0, theta=0.29)
    assert supervisor.command(0.0, backend.latest(), 1.0) == 1.0
    backend.set(0.0, theta=0.31)
    assert supervisor.command(0.0, backend.latest(), 1.0) == 0.0
    assert supervisor.mode == MODE_DISARMED
    assert "±0.3 rad" in log.events[-1]["reason"]


def test_swing_up_band_lets_current_flow_upside_down_and_balance_band_cuts_it_again():
    supervisor, backend, log = _armed()
    supervisor.set_band(TiltBand(0.0, None, "swing-up"), "swing-up")
    backend.set(0.0, theta=math.pi)
    assert supervisor.command(0.0, backend.latest(), 2.0) == 2.0
    assert supervisor.mode == MODE_ARMED
    supervisor.set_band(TiltBand(0.0, 1.0, "balance"), "caught")
    assert supervisor.band.half_width == 0.3, "an upright band never exceeds the tilt limit"
    assert supervisor.command(0.0, backend.latest(), 2.0) == 0.0
    assert [e["what"] for e in log.events if e["kind"] == "command"].count("tilt band") == 2


def test_setting_the_same_band_again_records_nothing():
    supervisor, _, log = _armed()
    before = len(log.events)
    supervisor.set_band(TiltBand(0.0, 0.3, "balance"), "again")
    assert len(log.events) == before
