"""The supervisor's tilt band, kept in step with the controller's mode.

Idle and swing-up may turn through the full circle; catch and balance keep to
±tilt_limit. The controller judges a fall on its estimate, the supervisor on
the measured tilt: when the measurement is beyond the cut-off first, the
controller's after-fall policy is applied here, before the supervisor's check,
so that with ``after_fall = swing-up`` the loop pumps again instead of tripping
(0 A for this one tick), and with ``disarm`` it disarms.
"""

from __future__ import annotations

from rwp_twin.control.layout import MODE_BALANCE, MODE_CATCH, MODE_IDLE, MODE_SWING_UP
from rwp_twin.control.step import ControlStep
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.supervisor import EventSink, Supervisor
from rwp_twin.runtime.tilt_band import TiltBand


class ModeBand:
    """Moves ``supervisor``'s tilt band with ``step``'s controller mode, once a tick.

    Only a change of mode moves the band, so a band set for another purpose stays
    while the mode does. ``enabled=False``: an identification experiment replaces
    the controller's command and keeps its own band; nothing is followed.
    """

    def __init__(
        self,
        step: ControlStep,
        supervisor: Supervisor,
        tilt_limit: float,
        emit: EventSink,
        *,
        enabled: bool = True,
    ) -> None:
        """``tilt_limit`` [rad]: the supervisor's, the band of catch and balance."""
        self.step = step
        self.supervisor = supervisor
        self.enabled = enabled
        self._emit = emit
        self._mode = -1
        """The controller mode the band was last set for (−1: none yet)."""
        self._upright = TiltBand(0.0, tilt_limit, "balance")
        """The band of catch and balance (built once: the check runs every tick)."""

    @property
    def mode_name(self) -> str:
        """The controller's mode now (idle, swing-up, catch, balance)."""
        return self.step.mode_name

    def follow(self, m: Measurement | None, request: float) -> float:
        """Set the band for the controller's mode after this tick's ``m``; the current to
        request [A] (``request``, or 0 on the tick the after-fall policy acted)."""
        if not self.enabled:
            return request
        step = self.step
        mode = step.mode
        upright = self._upright
        if (m is not None and (mode == MODE_CATCH or mode == MODE_BALANCE)
                and step.controller.after_fall != "stay" and not upright.contains(m.theta)):
            step.fall()
            if step.mode != mode:
                request = 0.0
            mode = step.mode
        if mode == self._mode:
            return request
        before, self._mode = self._mode, mode
        swinging = mode in (MODE_IDLE, MODE_SWING_UP)
        band = TiltBand(0.0, None, "swing-up") if swinging else upright
        self.supervisor.set_band(band, f"controller {step.mode_name}")
        if before in (MODE_CATCH, MODE_BALANCE) and mode == MODE_IDLE:
            self.supervisor.disarm("the pendulum fell (after_fall = disarm)")
        if before >= 0:
            self._emit("controller", "mode", step.mode_name)
        return request

    def set_mode(self, name: str) -> None:
        """Switch the controller to mode ``name`` now (a client's request); ValueError if the
        name is unknown. The band follows at once, so an arm right after is judged by it."""
        self.step.set_mode(name)
        self.follow(None, 0.0)
