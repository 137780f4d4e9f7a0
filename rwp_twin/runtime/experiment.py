"""An identification experiment run by the loop engine in place of the controller.

The engine keeps its one tick (backend → estimator → controller → supervisor);
when its config carries an :class:`~rwp_twin.experiments.ExperimentSpec`, the
controller's request is replaced by the profile's current
(:func:`~rwp_twin.experiments.profile.experiment_current`) at the **measured**
time since the experiment started: the timestamp of the first reading taken
while armed. The estimator still runs (its estimates go to telemetry).

The envelope is the supervisor's, as for any run: the current clamp, the
wheel-speed trip, the stale-reading trip and a tilt band around hanging
(:class:`~rwp_twin.runtime.tilt_band.TiltBand` centred on ``band_centre``), plus the
profile's own wheel fade below the trip. The experiment arms the supervisor
itself (when the config says to arm) once readings flow with the pendulum still
(:data:`FLOWING_READINGS` new ones in a row, each with |θ̇| ≤ :data:`ARM_RATE_LIMIT`)
and the supervisor accepts one, trying for :data:`ARM_TIMEOUT`.
It ends, and the loop stops with zero current, when the duration is reached
("experiment complete"), when the supervisor disarms for any reason (a trip, a
client, an e-stop: "experiment aborted"), or when arming is refused for
:data:`ARM_TIMEOUT` ("experiment not started"). With ``arm`` False it waits for
a client to arm.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

from rwp_twin.experiments.profile import ExperimentSpec, experiment_current
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.events import EventLog
from rwp_twin.runtime.supervisor import Supervisor
from rwp_twin.runtime.tilt_band import TiltBand, angle_between

ARM_TIMEOUT = 1.0
"""How long the experiment keeps trying to arm [s]: a rig's first readings may be older than
the stale limit (the bus was quiet before the loop started), and one refusal at the first
tick must not abort it; a pendulum outside the band is refused for as long."""
FLOWING_READINGS = 3
"""New readings in a row, each within the stale limit of the one before and each with the
pendulum still (|θ̇| ≤ :data:`ARM_RATE_LIMIT`), before arming."""
ARM_RATE_LIMIT = 0.5
"""Largest |θ̇| [rad/s] at which the experiment arms: the pendulum must be (nearly) at rest,
not passing through the band on its way over (a pendulum falling from upright crosses the
band around hanging at ≈ 10 rad/s). 0.5 rad/s is a hanging swing of ≈ 0.06 rad on the
authors' rig (ω = √a1 ≈ 8 rad/s), and 6 encoder counts of a 10 000-count encoder over
:data:`RATE_BASELINE`."""
RATE_BASELINE = 0.02
"""θ̇ for arming is the wrapped difference of two readings at least this far apart [s]: one
tick's difference of a coarse encoder is mostly quantisation."""
_HISTORY = 256
"""Readings kept for θ̇ while waiting to arm: RATE_BASELINE at the fastest loop (2 kHz) is 40."""
EXPERIMENT_BAND = "experiment"
"""Name of the tilt band an experiment sets (the safety events say it)."""


class ExperimentRun:
    """The clock and the end of one experiment; :meth:`request` once per tick."""

    def __init__(
        self,
        spec: ExperimentSpec,
        supervisor: Supervisor,
        emit: Callable[..., None],
        stop: Callable[[str], None],
        events: EventLog | None = None,
        *,
        arm: bool = True,
    ) -> None:
        self.spec = spec
        self.supervisor = supervisor
        self.profile = spec.as_array(supervisor.limits.wheel_speed_limit)
        self._emit = emit
        self._stop = stop
        self._events = events
        self._arm = arm
        self._first_try: float | None = None
        self._last_stamp: float | None = None
        self._flowing = 0
        self._history: deque[tuple[float, float]] = deque(maxlen=_HISTORY)
        self.tilt_rate = math.nan
        """θ̇ [rad/s] over :data:`RATE_BASELINE` at the newest reading while waiting to arm
        (NaN until readings span the baseline)."""
        self.started_at: float | None = None
        """Timestamp of the first reading taken while armed [s, loop clock]."""
        self.elapsed = math.nan
        """Measured time since the start at the last tick [s]."""
        self.ended: str | None = None
        """Why the experiment ended (None while it runs or waits to start)."""
        # The first call of a compiled function loads (or compiles) it: do it now, before
        # the loop's schedule starts, not in the first armed tick.
        experiment_current(self.profile, 0.0, 0.0)
        self.band = TiltBand(spec.band_centre, spec.band_half_width, EXPERIMENT_BAND)
        supervisor.set_band(self.band, f"{spec.kind} experiment")
        soft, limit = spec.fade(supervisor.limits.wheel_speed_limit)
        emit(
            "experiment", "configured",
            f"{spec.kind}, {spec.amplitude:g} A for {spec.duration:g} s; wheel fade "
            f"{soft:g}→{limit:g} rad/s (trip at {supervisor.limits.wheel_speed_limit:g})",
            spec=spec.to_dict(),
        )  # fmt: skip

    def request(self, now: float, measurement: Measurement | None) -> float:
        """The current [A] to ask the supervisor for at the tick at loop time ``now`` [s]
        (0 unless the experiment runs)."""
        if self.ended is not None:
            return 0.0
        sup = self.supervisor
        if not sup.armed:
            if self.started_at is not None:
                self._end("experiment aborted", self._why_disarmed())
            elif self._arm:
                self._try_to_arm(now, measurement)
            if not sup.armed:
                return 0.0
        if measurement is None:
            return 0.0
        if self.started_at is None:
            self.started_at = measurement.timestamp
            self._emit("experiment", "started", f"{self.spec.kind} at t {measurement.timestamp:g}")
        self.elapsed = measurement.timestamp - self.started_at
        if self.elapsed >= self.spec.duration:
            sup.disarm("experiment complete")
            self._end("experiment complete", f"{self.elapsed:.3f} s of {self.spec.kind}")
            return 0.0
        return experiment_current(self.profile, self.elapsed, sup.wheel_speed)

    def _try_to_arm(self, now: float, measurement: Measurement | None) -> None:
        """Arm once readings flow and the supervisor accepts one; give up after ARM_TIMEOUT."""
        if self._first_try is None:
            self._first_try = now
        if not self._readings_flow(measurement):
            refused: str | None = "waiting for the readings to flow (a new one each tick)"
            if math.isfinite(self.tilt_rate) and abs(self.tilt_rate) > ARM_RATE_LIMIT:
                refused = (
                    f"the pendulum is moving at {self.tilt_rate:+.2f} rad/s (arming needs "
                    f"|θ̇| ≤ {ARM_RATE_LIMIT:g} rad/s over {FLOWING_READINGS} readings)"
                )
        else:
            refused = self.supervisor.arm(now, measurement, f"{self.spec.kind} experiment")
        if refused is not None and now - self._first_try >= ARM_TIMEOUT:
            self._emit("safety", "arm refused", refused)
            self._end("experiment not started", f"arming refused for {ARM_TIMEOUT:g} s: {refused}")

    def _readings_flow(self, measurement: Measurement | None) -> bool:
        """Whether the last FLOWING_READINGS readings each came within the stale limit of the
        one before (the first reading after a quiet bus may be old, and the loop's gap check
        would trip on the jump to the next one right after arming), each with the pendulum
        still: |θ̇| over RATE_BASELINE at most ARM_RATE_LIMIT."""
        if measurement is None:
            return False
        stamp, last = measurement.timestamp, self._last_stamp
        if last is not None and stamp == last:
            return self._flowing >= FLOWING_READINGS  # held: no news, no change
        self.tilt_rate = self._rate_at(stamp, measurement.theta)
        still = abs(self.tilt_rate) <= ARM_RATE_LIMIT  # False while NaN (too little history)
        if last is not None and 0.0 < stamp - last <= self.supervisor.limits.stale_limit and still:
            self._flowing += 1
        else:
            self._flowing = 0
        if last is not None and not stamp > last:
            self._history.clear()  # the clock went back: older readings say nothing now
        self._history.append((stamp, measurement.theta))
        self._last_stamp = stamp
        return self._flowing >= FLOWING_READINGS

    def _rate_at(self, stamp: float, theta: float) -> float:
        """θ̇ [rad/s] from the newest earlier reading at least RATE_BASELINE before ``stamp``
        (the angle difference wrapped, so a count of whole turns is no motion); NaN when the
        history does not reach that far back."""
        for then, old in reversed(self._history):
            span = stamp - then
            if span >= RATE_BASELINE:
                return angle_between(theta, old) / span
        return math.nan

    def _why_disarmed(self) -> str:
        """The newest trip, e-stop, fault or client disarm, as its events say it."""
        if self._events is None:
            return "the supervisor disarmed"
        candidates = [e for e in self._events.recent() if e["what"] == "disarmed"]
        candidates += self._events.safety()
        if not candidates:
            return "the supervisor disarmed"
        last = max(candidates, key=lambda e: e["tick"])
        return f"{last['what']}: {last['reason']}"

    def _end(self, what: str, reason: str) -> None:
        self.ended = what
        self._emit("experiment", what, reason)
        self._stop(f"{what}: {reason}")
