"""The safety supervisor against a scripted backend: every check, trip and exit path."""

from __future__ import annotations

import math

import pytest

from rwp_twin.params import rig
from rwp_twin.runtime.supervisor import (
    MODE_ARMED,
    MODE_DISARMED,
    MODE_ESTOP,
    MODE_FAULTED,
    SafetyLimits,
    Supervisor,
)
from tests.runtime_fakes import EventLog, ScriptedBackend

LIMITS = SafetyLimits(
    max_current=5.0, tilt_limit=0.3, wheel_speed_limit=100.0, stale_limit=0.02, speed_window=0.02
)


def armed_supervisor() -> tuple[Supervisor, ScriptedBackend, EventLog]:
    backend, log = ScriptedBackend(), EventLog()
    supervisor = Supervisor(backend, LIMITS, log)
    backend.set(0.0)
    assert supervisor.arm(0.0, backend.latest(), "test") is None
    return supervisor, backend, log


def test_clamps_to_max_current_and_passes_smaller_requests():
    supervisor, backend, _ = armed_supervisor()
    assert supervisor.command(0.0, backend.latest(), 1.25) == 1.25
    assert supervisor.command(0.0, backend.latest(), 12.0) == 5.0
    assert supervisor.command(0.0, backend.latest(), -7.0) == -5.0
    assert backend.commands() == [1.25, 5.0, -5.0]


def test_disarmed_always_sends_zero():
    backend, log = ScriptedBackend(), EventLog()
    supervisor = Supervisor(backend, LIMITS, log)
    backend.set(0.0)
    assert supervisor.command(0.0, backend.latest(), 3.0) == 0.0
    assert backend.commands() == [0.0]


def test_stale_measurement_trips_after_the_stale_limit_by_its_own_timestamp():
    supervisor, backend, log = armed_supervisor()
    backend.set(1.0)  # taken at t = 1.0 and never again
    period = 1e-3
    first_zero = None
    for k in range(40):
        now = 1.0 + k * period
        sent = supervisor.command(now, backend.latest(), 2.0)
        if sent == 0.0 and first_zero is None:
            first_zero = now
    # Zero from the first tick whose measurement is older than the limit: within one tick.
    assert first_zero is not None
    assert LIMITS.stale_limit - 1e-9 <= first_zero - 1.0 <= LIMITS.stale_limit + period
    assert supervisor.mode == MODE_DISARMED
    (trip,) = log.of("safety")
    assert trip["what"] == "stale measurement" and "ms old" in trip["reason"]


def test_no_measurement_at_all_is_stale():
    backend, log = ScriptedBackend(), EventLog()
    supervisor = Supervisor(backend, LIMITS, log)
    assert supervisor.arm(0.0, None, "test") == "no measurement yet"


def test_tilt_cut_off_disarms_and_records_the_angle():
    supervisor, backend, log = armed_supervisor()
    backend.set(0.0, theta=0.31)
    assert supervisor.command(0.0, backend.latest(), 1.0) == 0.0
    assert supervisor.mode == MODE_DISARMED
    assert log.of("safety")[0]["what"] == "tilt cut-off"
    assert "+0.310 rad" in log.of("safety")[0]["reason"]


def test_wheel_speed_limit_from_encoder_differences():
    supervisor, backend, log = armed_supervisor()
    speed = 150.0  # rad/s, above the 100 rad/s limit
    tripped_at = None
    for k in range(50):
        t = k * 1e-3
        backend.set(t, wheel_angle=speed * t)
        if supervisor.command(t, backend.latest(), 1.0) == 0.0 and tripped_at is None:
            tripped_at = t
    # The difference needs one 20 ms window of history.
    assert tripped_at == pytest.approx(0.020)
    assert supervisor.wheel_speed == pytest.approx(speed)
    assert log.of("safety")[0]["what"] == "wheel-speed limit"


def test_wheel_speed_measured_by_the_driver_is_used_directly():
    supervisor, backend, _ = armed_supervisor()
    backend.set(0.0, wheel_speed=-120.0)
    assert supervisor.command(0.0, backend.latest(), 1.0) == 0.0
    assert supervisor.wheel_speed == -120.0


def test_non_finite_request_trips_instead_of_reaching_the_clamp():
    supervisor, backend, log = armed_supervisor()
    assert supervisor.command(0.0, backend.latest(), math.nan) == 0.0
    assert log.of("safety")[0]["what"] == "bad controller output"


@pytest.mark.parametrize("bad", [0, 1, 2])
def test_a_non_finite_estimate_trips_with_its_reason(bad):
    """Probe: HOMD k = 1e308 made θ̂ NaN, the controller gave 0 A, and the supervisor stayed
    "armed" with no event while the pendulum fell."""
    supervisor, backend, log = armed_supervisor()
    good = [0.01, -0.2, 3.0, math.nan]  # an undefined bias estimate is normal
    assert supervisor.command(0.0, backend.latest(), 0.5, good) == 0.5
    assert supervisor.armed and not log.of("safety")
    estimate = list(good)
    estimate[bad] = math.nan
    assert supervisor.command(0.0, backend.latest(), 0.0, estimate) == 0.0
    assert supervisor.mode == MODE_DISARMED
    (trip,) = log.of("safety")
    assert trip["what"] == "estimator diverged" and "nan" in trip["reason"]


def test_estop_latches_until_released():
    supervisor, backend, _ = armed_supervisor()
    supervisor.estop("test")
    assert supervisor.mode == MODE_ESTOP and not backend.armed
    assert supervisor.arm(0.0, backend.latest(), "again") == "e-stop is latched: send reset first"
    assert supervisor.command(0.0, backend.latest(), 2.0) == 0.0
    supervisor.clear_estop()
    assert supervisor.arm(0.0, backend.latest(), "again") is None
    assert supervisor.mode == MODE_ARMED


def test_arm_refused_beyond_the_tilt_limit():
    backend, log = ScriptedBackend(), EventLog()
    supervisor = Supervisor(backend, LIMITS, log)
    backend.set(0.0, theta=-0.4)
    reason = supervisor.arm(0.0, backend.latest(), "test")
    assert reason is not None and "tilt" in reason
    assert not backend.armed


def test_fault_zeroes_disarms_and_reports_once():
    supervisor, backend, log = armed_supervisor()
    supervisor.command(0.0, backend.latest(), 3.0)
    try:
        raise ZeroDivisionError("estimator blew up")
    except ZeroDivisionError as exc:
        supervisor.fault(exc)
        supervisor.fault(exc)
    assert supervisor.mode == MODE_FAULTED
    assert backend.commands()[-1] == 0.0 and not backend.armed
    (fault,) = log.of("fault")
    assert fault["reason"] == "ZeroDivisionError: estimator blew up"
    assert "test_runtime_supervisor.py" in fault["where"]
    assert supervisor.arm(0.0, backend.latest(), "again") is not None


def test_shutdown_zeroes_disarms_closes_and_survives_a_failing_backend():
    supervisor, backend, log = armed_supervisor()
    backend.fail_on_apply = True
    supervisor.shutdown("test exit")
    calls = [c for c, _ in backend.calls]
    # apply_current(0) failed, so disarm and close must still have been tried.
    assert calls[-3:] == ["apply_current", "disarm", "close"]
    assert not backend.armed
    assert log.of("fault")[0]["what"] == "backend refused to stop"
    assert log.of("safety")[-1]["what"] == "zero current on exit"


def test_limits_reject_non_positive_values():
    with pytest.raises(ValueError, match="stale_limit"):
        SafetyLimits(stale_limit=0.0)
    assert SafetyLimits.for_params(rig()).max_current == rig().motor.max_current


@pytest.mark.parametrize(
    ("name", "value", "bound"),
    [("max_current", 1e300, "1e+300 A is above the 10000 A"),
     ("tilt_limit", 4.0, "4 rad is above the 3.14159 rad"),
     ("wheel_speed_limit", 1e300, "1e+300 rad/s is above the 2000 rad/s"),
     ("stale_limit", 1e300, "1e+300 s is above the 1 s"),
     ("speed_window", 10.0, "10 s is above the 0.25 s")],
)
def test_a_limit_beyond_what_is_physical_for_it_is_refused(name, value, bound):
    """Probe E5: 1e300 for a trip is a trip that never fires."""
    with pytest.raises(ValueError, match=f"safety limit {name}: {bound}".replace("+", r"\+")):
        SafetyLimits(**{name: value})
