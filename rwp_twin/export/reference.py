"""The twin's loop step as a firmware runs it, in Python: what the C must reproduce.

One :meth:`FirmwareReference.step_at` is the runtime engine's tick
(:meth:`rwp_twin.runtime.engine.LoopEngine.tick`) with a backend that is the firmware's
own encoders: the same :class:`~rwp_twin.control.step.ControlStep`,
:class:`~rwp_twin.runtime.mode_band.ModeBand` and
:class:`~rwp_twin.runtime.supervisor.Supervisor`, in the engine's order (arm if asked,
the gap rule, reset on the first reading, the step on the current last sent, the mode
band, the supervisor's checks and clamp). The firmware measures no current and no wheel
speed of its own: the current is the one last sent, the wheel speed the supervisor's
difference of encoder angles.
"""

from __future__ import annotations

from typing import Any

from rwp_twin.control.step import ControlStep
from rwp_twin.export.spec import ExportSpec
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.mode_band import ModeBand
from rwp_twin.runtime.supervisor import MODE_ARMED, Supervisor


class _Encoders:
    """The firmware's side of the supervisor's backend: nothing to send to."""

    name = "firmware"

    def apply_current(self, current: float) -> None:
        """The current goes out of the step's return value."""

    def arm(self) -> None:
        """Nothing to enable."""

    def disarm(self) -> None:
        """Nothing to disable."""

    def close(self) -> None:
        """Nothing to close."""


class FirmwareReference:
    """The loop step of ``spec`` in Python, stepped like ``rwp_controller_step_at``."""

    def __init__(self, spec: ExportSpec) -> None:
        self.spec = spec
        self.events: list[tuple[str, str, str]] = []
        """(kind, what, reason) of every event the supervisor and the mode band emitted."""
        self.step = ControlStep(spec.params, spec.estimator, spec.controller, spec.period)
        self.supervisor = Supervisor(_Encoders(), spec.limits, self._emit)  # type: ignore[arg-type]
        self.mode_band = ModeBand(
            self.step, self.supervisor, spec.limits.tilt_limit, self._emit
        )
        self.mode_band.follow(None, 0.0)
        self._primed = False
        self._arm_pending = False

    def _emit(self, kind: str, what: str, reason: str, **details: Any) -> None:
        self.events.append((kind, what, reason))

    def arm(self) -> None:
        """Arm at the next step if its reading is safe (``rwp_controller_arm``)."""
        self._arm_pending = True

    @property
    def armed(self) -> bool:
        """Whether current may flow."""
        return self.supervisor.mode == MODE_ARMED

    @property
    def mode(self) -> int:
        """The controller mode (MODE_*)."""
        return self.step.mode

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """One tick at loop clock ``now`` [s] on the reading taken at ``t`` [s]; the current."""
        m = Measurement(t, theta, wheel_angle)
        supervisor, step = self.supervisor, self.step
        if self._arm_pending:
            self._arm_pending = False
            refused = supervisor.arm(now, m, "armed at start")
            if refused is not None:
                self._emit("safety", "arm refused", refused)
        if self._primed:
            self._check_gap(step.interval(t))
        if not self._primed:
            step.reset(theta, wheel_angle, timestamp=t)
            self._primed = True
        request = step.tick(theta, wheel_angle, supervisor.current, None, timestamp=t)
        request = self.mode_band.follow(m, request)
        estimate = step.estimate if step.estimating else None
        return supervisor.command(now, m, request, estimate)

    def _check_gap(self, interval: float) -> None:
        """The engine's rule: after ``max_missed_periods`` without a reading, trip and start
        the estimator afresh from this one."""
        missed = round(interval / self.spec.period) - 1
        if not missed >= self.spec.max_missed_periods:
            return
        if self.supervisor.armed:
            self.supervisor.trip("missed ticks", f"{interval:.4f} s since the last sample")
        self._primed = False
