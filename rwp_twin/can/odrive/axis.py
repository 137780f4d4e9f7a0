"""The drive side of one ODrive axis, as the emulator plays it: a pure state machine.

What it models (firmware 0.6.x behaviour on CAN Simple):

- states IDLE and CLOSED_LOOP_CONTROL; a closed-loop request is refused while
  errors are active or by an axis without a motor (the pendulum encoder);
  other requested states are ignored;
- TORQUE_CONTROL: the input torque [N·m] becomes a current k⁻¹·τ clamped to
  the current limit; when the speed is at the velocity limit, torque that
  would drive it further is cut (the drive's torque-mode velocity limit,
  simplified to a hard cut); other control modes give zero torque here;
- the watchdog: every frame addressed to the axis feeds it; in closed loop,
  no frame for ``watchdog_timeout`` sets WATCHDOG_TIMER_EXPIRED and drops to
  IDLE (timeout 0 = watchdog disabled);
- Estop latches ESTOP_REQUESTED and drops to IDLE; Clear_Errors clears the
  active errors and the disarm reason; any error disarms.

Units: N·m and A for torque and current, rev/s for the velocity limit (the
protocol's units: this class lives on the drive side of the edge), seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rwp_twin.can.odrive.protocol import (
    ESTOP_REQUESTED,
    WATCHDOG_TIMER_EXPIRED,
    AxisState,
    ControlMode,
    OdriveFrame,
)

DEFAULT_VELOCITY_LIMIT = 2.0
"""ODrive's factory velocity limit [rev/s] until the host sends Set_Limits."""

PROCEDURE_SUCCESS = 0
PROCEDURE_DISARMED = 3
"""procedure_result values used in heartbeats."""


@dataclass
class OdriveAxis:
    """One emulated axis; feed it host frames and the time, read the current it drives."""

    node: int
    """CAN node id."""
    torque_constant: float
    """Drive's motor.config.torque_constant [N·m/A]."""
    has_motor: bool = True
    """False for an encoder-only axis (refuses closed loop)."""
    watchdog_timeout: float = 0.0
    """[s]; 0 disables the watchdog."""
    current_limit: float = 10.0
    """[A], until Set_Limits changes it."""
    velocity_limit: float = DEFAULT_VELOCITY_LIMIT
    """[rev/s], until Set_Limits changes it."""
    state: int = AxisState.IDLE
    control_mode: int = ControlMode.POSITION_CONTROL
    input_mode: int = 1
    input_torque: float = 0.0
    """Last Set_Input_Torque [N·m]."""
    active_errors: int = 0
    disarm_reason: int = 0
    procedure_result: int = PROCEDURE_SUCCESS
    last_fed: float = -math.inf
    """When a frame last fed the watchdog [s]."""
    handled: dict[str, int] = field(default_factory=dict)
    """Host commands acted on, by message name."""

    @property
    def closed_loop(self) -> bool:
        """True while the axis drives its motor."""
        return self.state == AxisState.CLOSED_LOOP_CONTROL

    def receive(self, frame: OdriveFrame, now: float) -> None:
        """Act on a host command addressed to this axis (already decoded and validated)."""
        self.last_fed = now
        self.handled[frame.name] = self.handled.get(frame.name, 0) + 1
        s = frame.signals
        if frame.name == "Set_Input_Torque":
            self.input_torque = s["input_torque"]
        elif frame.name == "Set_Axis_State":
            self._request_state(int(s["requested_state"]), now)
        elif frame.name == "Set_Controller_Mode":
            self.control_mode, self.input_mode = int(s["control_mode"]), int(s["input_mode"])
        elif frame.name == "Set_Limits":
            self.velocity_limit = abs(s["velocity_limit"])
            self.current_limit = abs(s["current_limit"])
        elif frame.name == "Estop":
            self.raise_error(ESTOP_REQUESTED)
        elif frame.name == "Clear_Errors":
            self.active_errors = self.disarm_reason = 0
            self.procedure_result = PROCEDURE_SUCCESS

    def _request_state(self, requested: int, now: float) -> None:
        if requested == AxisState.IDLE:
            self.state = AxisState.IDLE
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.active_errors or not self.has_motor:
                self.procedure_result = PROCEDURE_DISARMED
                return
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = PROCEDURE_SUCCESS
            self.last_fed = now

    def raise_error(self, bits: int) -> None:
        """Latch error ``bits`` and disarm, as the drive does on any error."""
        self.active_errors |= bits
        self.disarm_reason |= bits
        if self.closed_loop:
            self.procedure_result = PROCEDURE_DISARMED
        self.state = AxisState.IDLE

    def check_watchdog(self, now: float) -> bool:
        """Trip the watchdog if it has starved; True if it tripped now."""
        if (
            self.closed_loop
            and self.watchdog_timeout > 0
            and now - self.last_fed > self.watchdog_timeout
        ):
            self.raise_error(WATCHDOG_TIMER_EXPIRED)
            return True
        return False

    def torque_setpoint(self, velocity: float) -> float:
        """Torque the drive applies now [N·m] at motor speed ``velocity`` [rev/s]."""
        if not self.closed_loop or self.control_mode != ControlMode.TORQUE_CONTROL:
            return 0.0
        limit = self.current_limit * self.torque_constant
        torque = min(max(self.input_torque, -limit), limit)
        if abs(velocity) >= self.velocity_limit and torque * velocity > 0:
            return 0.0
        return torque

    def motor_current(self, velocity: float) -> float:
        """Current the drive commands now [A] at motor speed ``velocity`` [rev/s]."""
        return self.torque_setpoint(velocity) / self.torque_constant

    def heartbeat_signals(self) -> dict[str, int]:
        """Payload of this axis's Heartbeat (axis_error = active errors | disarm reason)."""
        return {
            "axis_error": self.active_errors | self.disarm_reason,
            "axis_state": int(self.state),
            "procedure_result": self.procedure_result,
            "trajectory_done": 1,
        }

    def error_signals(self) -> dict[str, int]:
        """Payload of Get_Error."""
        return {"active_errors": self.active_errors, "disarm_reason": self.disarm_reason}
