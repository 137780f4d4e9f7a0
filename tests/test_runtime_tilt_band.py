"""The supervisor's tilt band: around upright by default, moved for swing-up and experiments."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rwp_twin.runtime.supervisor import MODE_ARMED, MODE_DISARMED, SafetyLimits, Supervisor
from rwp_twin.runtime.tilt_band import TiltBand, angle_between, wrap_angle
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


def test_a_huge_centre_does_not_switch_the_band_off():
    """Probe E1: θ − 1e300 rounds to −1e300 for every θ, so subtracting first made the test a
    constant (|remainder(−1e300, 2π)| ≈ 0.72 ≤ 1: every tilt inside)."""
    band = TiltBand(1e300, 1.0, "experiment")
    centre = wrap_angle(1e300)
    assert band.centre == centre and -math.pi < centre <= math.pi
    assert band.contains(centre) and band.contains(centre + 0.9)
    assert not band.contains(centre + 2.0) and not band.contains(centre - 1.5)
    assert not band.contains(centre + math.pi), "the opposite side of the circle is outside"


def test_the_centre_is_wrapped_when_the_band_is_made():
    assert TiltBand(3 * math.pi, 0.5).centre == pytest.approx(math.pi, abs=1e-15)
    assert TiltBand(-math.pi, 0.5).centre == math.pi
    assert TiltBand(2 * math.pi, 0.5).centre == 0.0
    assert "+3.142" in TiltBand(7 * math.pi, 0.5).describe()


finite = st.floats(allow_nan=False, allow_infinity=False)
small = st.floats(-math.pi, math.pi)


@given(turns=st.integers(-10**12, 10**12), centre=small, offset=small)
def test_the_band_judges_where_the_pendulum_is_whatever_the_turn_count(turns, centre, offset):
    """θ = centre + offset + 2π·turns: the band sees offset (wrapped), to round-off of the
    angle itself (θ carries |θ|·2⁻⁵³ of error, the test adds at most an ulp of 2π)."""
    theta = centre + offset + 2.0 * math.pi * turns
    error = 4.0 * math.ulp(abs(theta)) + 4.0 * math.ulp(2.0 * math.pi)
    distance = abs(angle_between(theta, centre))
    assert distance == pytest.approx(abs(wrap_angle(offset)), abs=error)


@given(theta=finite, centre=finite)
def test_the_wrapped_difference_is_exact_to_an_ulp_of_two_pi_for_any_magnitudes(theta, centre):
    """Against the definition on the wrapped angles: wrap(wrap θ − wrap c); nothing is lost
    however large θ or the centre, and the result is always within (−π, π]."""
    d = angle_between(theta, centre)
    assert -math.pi < d <= math.pi
    expected = wrap_angle(wrap_angle(theta) - wrap_angle(centre))
    assert d == expected
    # The same angle to within the one subtraction's round-off, modulo a whole turn.
    gap = abs(wrap_angle(d - (wrap_angle(theta) - wrap_angle(centre))))
    assert gap <= math.ulp(2.0 * math.pi)


@given(centre=finite, width=st.floats(1e-3, math.pi), inside=st.floats(-0.999, 0.999))
def test_an_angle_just_inside_the_band_is_inside_and_the_far_side_outside(centre, width, inside):
    band = TiltBand(centre, width)
    assert band.contains(band.centre + inside * width)
    if width < math.pi - 1e-6:
        assert not band.contains(band.centre + math.pi)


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
