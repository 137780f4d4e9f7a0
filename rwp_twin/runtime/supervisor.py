"""The safety supervisor: the only component that commands the backend.

Every tick the controller's request passes through :meth:`Supervisor.command`,
which sends the backend zero unless the loop is armed and every check holds:

- the measurement is fresh: its own timestamp is at most ``stale_limit`` old;
- the measured tilt is inside the current :class:`~rwp_twin.runtime.tilt_band.TiltBand`
  (±``tilt_limit`` around upright unless the loop set another band for what it runs:
  swing-up allows the full circle, an experiment a band around hanging);
- the wheel speed is within ``wheel_speed_limit`` (the driver's reading when it
  has one, else a difference of encoder angles over ``speed_window``, wide
  enough to average a coarse encoder's counts);
- the estimate the controller acted on (θ̂, θ̇̂, θ̇_r̂) is finite: a diverged estimator
  makes the controller command 0 A, which would otherwise look like a quiet, armed loop;
- the request is a finite number; it is then clamped to ``max_current``.

A failed check disarms (a trip) and records a safety event with its reason.
An e-stop disarms and latches until a reset. An exception anywhere in a tick
reaches :meth:`Supervisor.fault`: zero current, disarmed, reported once. Every
exit path of the loop ends in :meth:`Supervisor.shutdown`.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.params import MAX_CURRENT, Params
from rwp_twin.runtime.backend import Backend, Measurement
from rwp_twin.runtime.safety_bounds import MAX_STALE_LIMIT, MAX_WHEEL_SPEED_LIMIT
from rwp_twin.runtime.tilt_band import TiltBand

MODE_DISARMED, MODE_ARMED, MODE_ESTOP, MODE_FAULTED = range(4)
MODE_NAMES = ("disarmed", "armed", "e-stop", "faulted")

EventSink = Callable[..., None]
"""``emit(kind, what, reason, **details)``: records one event at the current tick."""


MAX_SPEED_WINDOW = 0.25
"""Longest baseline of the encoder-difference wheel speed [s] (a trip judged on a longer
average comes too late)."""
LIMIT_BOUNDS: dict[str, tuple[float, str]] = {
    "max_current": (MAX_CURRENT, "A"),
    "tilt_limit": (math.pi, "rad"),
    "wheel_speed_limit": (MAX_WHEEL_SPEED_LIMIT, "rad/s"),
    "stale_limit": (MAX_STALE_LIMIT, "s"),
    "speed_window": (MAX_SPEED_WINDOW, "s"),
}
"""Upper bound and unit of each safety limit: what is physical for it."""


@dataclass(frozen=True)
class SafetyLimits:
    """Limits fixed for the life of a loop (clients cannot change them at run time)."""

    max_current: float = 5.0
    """Largest current magnitude ever commanded [A]."""
    tilt_limit: float = 0.3
    """Largest measured |θ| before the loop disarms [rad]."""
    wheel_speed_limit: float = 500.0
    """Largest |θ̇_r| before the loop disarms [rad/s]."""
    stale_limit: float = 0.02
    """Oldest measurement the loop acts on [s]."""
    speed_window: float = 0.02
    """Baseline of the encoder-difference wheel speed [s]."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise UserError(f"safety limit {name} must be a positive number, got {value!r}")
            high, unit = LIMIT_BOUNDS[name]
            if value > high:
                raise UserError(
                    f"safety limit {name}: {value:.6g} {unit} is above the {high:g} {unit} "
                    "that is physical for it"
                )

    @classmethod
    def for_params(cls, params: Params, **overrides: float) -> SafetyLimits:
        """Defaults with the current clamp at the motor's ``max_current``."""
        values: dict[str, float] = {"max_current": params.motor.max_current}
        values.update(overrides)
        return cls(**values)


class Supervisor:
    """Arms, disarms, trips and zeroes the backend; see the module docstring."""

    def __init__(self, backend: Backend, limits: SafetyLimits, emit: EventSink) -> None:
        self.backend = backend
        self.limits = limits
        self._emit = emit
        self.mode = MODE_DISARMED
        self.current = 0.0
        """The current commanded at the last tick [A]."""
        self.wheel_speed = 0.0
        """The wheel speed last checked [rad/s]."""
        self._ref: tuple[float, float] | None = None
        self._fault_reported = False
        self.band = TiltBand(0.0, limits.tilt_limit, "balance")
        """Where the measured tilt may be while armed (default ±tilt_limit around upright)."""

    @property
    def armed(self) -> bool:
        """Whether current may flow."""
        return self.mode == MODE_ARMED

    # --- requests from clients --------------------------------------------------

    def arm(self, now: float, measurement: Measurement | None, reason: str) -> str | None:
        """Arm if safe (``reason`` goes into the event); returns None, or why it refused."""
        if self.mode == MODE_FAULTED:
            return "the loop has faulted; restart it"
        if self.mode == MODE_ESTOP:
            return "e-stop is latched: send reset first"
        unsafe = self._unsafe(now, measurement, 0.0)
        if unsafe is not None:
            return unsafe[1]
        if self.mode != MODE_ARMED:
            self.backend.arm()
            self.mode = MODE_ARMED
            self._emit("command", "armed", reason)
        return None

    def disarm(self, reason: str) -> None:
        """Disarm (zero current from now on); recorded when it changes anything."""
        if self.mode == MODE_ARMED:
            self._zero()
            self.mode = MODE_DISARMED
            self._emit("command", "disarmed", reason)

    def estop(self, reason: str) -> None:
        """Zero current, disarm and latch until :meth:`clear_estop`."""
        if self.mode == MODE_FAULTED:
            return
        self._zero()
        self.mode = MODE_ESTOP
        self._emit("safety", "e-stop", reason)

    def clear_estop(self) -> None:
        """Release a latched e-stop (the loop stays disarmed)."""
        if self.mode == MODE_ESTOP:
            self.mode = MODE_DISARMED
            self._emit("command", "e-stop released", "reset")

    def set_band(self, band: TiltBand, reason: str) -> None:
        """Judge the tilt by ``band`` from now on; recorded when it changes anything.

        A band centred on upright is never wider than ``tilt_limit``: the limit is
        fixed for the life of the loop, and only a band for another purpose (full
        circle, around hanging) may differ from it.
        """
        if band.centre == 0.0 and band.half_width is not None:
            band = TiltBand(0.0, min(band.half_width, self.limits.tilt_limit), band.name)
        if band != self.band:
            self.band = band
            self._emit("command", "tilt band", reason, band=band.describe())

    # --- every tick ---------------------------------------------------------------

    def command(
        self,
        now: float,
        measurement: Measurement | None,
        request: float,
        estimate: Sequence[float] | np.ndarray | None = None,
    ) -> float:
        """Check, clamp and send the controller's ``request`` [A]; returns what was sent.

        ``estimate``: the (θ̂ [rad], θ̇̂ [rad/s], θ̇_r̂ [rad/s], …) the request was computed
        from; only its first three entries are checked (the bias may be undefined).
        """
        self._track_speed(measurement)
        current = 0.0
        if self.mode == MODE_ARMED:
            unsafe = self._unsafe(now, measurement, request, estimate)
            if unsafe is None:
                limit = self.limits.max_current
                current = max(-limit, min(limit, request))
            else:
                self._trip(*unsafe)
        self.backend.apply_current(current)
        self.current = current
        return current

    def restart_speed(self) -> None:
        """Forget the encoder history (after a reset moved the wheel angle)."""
        self._ref = None
        self.wheel_speed = 0.0

    # --- faults and exits -------------------------------------------------------

    def fault(self, error: BaseException) -> None:
        """An exception escaped the tick: zero current, disarm, report it once."""
        self._zero()
        self.mode = MODE_FAULTED
        if not self._fault_reported:
            self._fault_reported = True
            frames = traceback.extract_tb(error.__traceback__)
            last = frames[-1] if frames else None
            where = f"{last.filename}:{last.lineno} in {last.name}" if last else ""
            self._emit(
                "fault",
                "exception in tick",
                f"{type(error).__name__}: {error}",
                where=where,
                traceback="".join(traceback.format_exception(error)),
            )

    def shutdown(self, reason: str) -> None:
        """Zero current, disarm and close the backend; safe to call more than once."""
        self._zero()
        if self.mode == MODE_ARMED:
            self.mode = MODE_DISARMED
        try:
            self.backend.close()
        except Exception as exc:  # the exit must go on: record and continue
            self._emit("fault", "backend close failed", f"{type(exc).__name__}: {exc}")
        self._emit("safety", "zero current on exit", reason)

    # --- internals --------------------------------------------------------------

    def _unsafe(
        self,
        now: float,
        m: Measurement | None,
        request: float,
        estimate: Sequence[float] | np.ndarray | None = None,
    ) -> tuple[str, str] | None:
        """None when safe, else (which check failed, why)."""
        limits = self.limits
        if m is None:
            return "stale measurement", "no measurement yet"
        age = now - m.timestamp
        if age > limits.stale_limit:
            return "stale measurement", (
                f"the newest measurement is {1e3 * age:.1f} ms old "
                f"(limit {1e3 * limits.stale_limit:.1f} ms)"
            )
        if not self.band.contains(m.theta):
            return "tilt cut-off", (
                f"measured tilt {m.theta:+.3f} rad outside the tilt band ({self.band.describe()})"
            )
        if not abs(self.wheel_speed) <= limits.wheel_speed_limit:
            return "wheel-speed limit", (
                f"wheel speed {self.wheel_speed:+.1f} rad/s beyond "
                f"±{limits.wheel_speed_limit:g} rad/s"
            )
        if estimate is not None and not all(math.isfinite(v) for v in estimate[:3]):
            theta, theta_dot, wheel_speed = (float(v) for v in estimate[:3])
            return "estimator diverged", (
                f"the estimate is not finite (θ̂ {theta!r} rad, θ̇̂ {theta_dot!r} rad/s, "
                f"θ̇r̂ {wheel_speed!r} rad/s), so the controller cannot act"
            )
        if not math.isfinite(request):
            return "bad controller output", f"the requested current is {request!r}"
        return None

    def trip(self, what: str, reason: str) -> None:
        """A check made outside the supervisor failed (the engine's timing): zero current,
        disarm, record a safety event ``what`` with its ``reason``."""
        self._trip(what, reason)

    def _trip(self, what: str, reason: str) -> None:
        self._zero()
        self.mode = MODE_DISARMED
        self._emit("safety", what, reason)

    def _track_speed(self, m: Measurement | None) -> None:
        if m is None:
            return
        if m.wheel_speed == m.wheel_speed:  # not NaN: the driver measures it
            self.wheel_speed = m.wheel_speed
            return
        if self._ref is None or m.timestamp < self._ref[0]:
            self._ref = (m.timestamp, m.wheel_angle)
            return
        span = m.timestamp - self._ref[0]
        if span >= self.limits.speed_window:
            self.wheel_speed = (m.wheel_angle - self._ref[1]) / span
            self._ref = (m.timestamp, m.wheel_angle)

    def _zero(self) -> None:
        """Command zero and disable the drive, whatever state the backend is in."""
        self.current = 0.0
        for action in (lambda: self.backend.apply_current(0.0), self.backend.disarm):
            try:
                action()
            except Exception as exc:  # keep trying the other way of stopping the drive
                self._emit("fault", "backend refused to stop", f"{type(exc).__name__}: {exc}")

