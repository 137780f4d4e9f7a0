"""ODrive CAN Simple (firmware 0.6.x): the frame codec and the host-side protocol.

:class:`OdriveCodec` encodes and decodes frames by message name with the
layouts of ``hardware/odrive-cansimple.dbc`` (cantools); it is used by both
sides, the twin and the emulator. :class:`OdriveProtocol` is the host side of
:class:`~rwp_twin.can.protocol.DriveProtocol`: it converts at this edge only,
revolutions ↔ radians and N·m ↔ A through the torque constant the drive is
configured with.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import can
from cantools.database.can import Database

from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.odrive.dbc import cached_dbc
from rwp_twin.can.protocol import (
    CurrentEstimate,
    DriveErrors,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    Ignored,
)
from rwp_twin.can.startup import StartupStep

if TYPE_CHECKING:
    from rwp_twin.can.rig import Rig

TAU = 2.0 * math.pi
"""Radians per revolution."""

NODE_SHIFT = 5
"""The 11-bit identifier is ``node_id << 5 | command_id``."""
MAX_NODE = 0x3F
"""Largest node id that fits an 11-bit identifier."""

COMMAND_IDS: Mapping[str, int] = {
    "Heartbeat": 0x01,
    "Estop": 0x02,
    "Get_Error": 0x03,
    "Set_Axis_State": 0x07,
    "Get_Encoder_Estimates": 0x09,
    "Set_Controller_Mode": 0x0B,
    "Set_Input_Torque": 0x0E,
    "Set_Limits": 0x0F,
    "Clear_Errors": 0x18,
    "Get_Torques": 0x1C,
}
"""The commands rwp-twin uses; the DBC must define each with this id."""

HOST, DRIVE = "Host", "Drive"
"""Sender names in the DBC: who transmits a message."""


class AxisState(IntEnum):
    """ODrive axis states used here (the DBC's value table names all of them)."""

    IDLE = 1
    CLOSED_LOOP_CONTROL = 8


class ControlMode(IntEnum):
    """ODrive controller modes."""

    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(IntEnum):
    """ODrive input modes used here."""

    INACTIVE = 0
    PASSTHROUGH = 1


ERROR_BITS: Mapping[int, str] = {
    0x00000001: "INITIALIZING",
    0x00000002: "SYSTEM_LEVEL",
    0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE",
    0x00000010: "BAD_CONFIG",
    0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT",
    0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE",
    0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT",
    0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP",
    0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION",
    0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED",
    0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED",
    0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED",
    0x40000000: "CALIBRATION_ERROR",
}
"""ODrive 0.6.x error bits (axis active_errors and disarm_reason) and their names."""

WATCHDOG_TIMER_EXPIRED = 0x01000000
ESTOP_REQUESTED = 0x02000000


def describe_odrive_errors(errors: int) -> str:
    """``'WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED'`` for a bitmask; unknown bits in hex; '' for 0."""
    names = [name for bit, name in ERROR_BITS.items() if errors & bit]
    unknown = errors & ~sum(ERROR_BITS)
    if unknown:
        names.append(f"0x{unknown:08x}")
    return "|".join(names)


@dataclass(frozen=True, slots=True)
class OdriveFrame:
    """A decoded CAN Simple frame, before any unit conversion."""

    node: int
    """Node id (upper 6 bits of the identifier)."""
    name: str
    """Message name in the DBC, e.g. ``Get_Encoder_Estimates``."""
    signals: dict[str, float]
    """Signal values in the protocol's units (rev, rev/s, N·m, A, raw integers)."""
    sender: str
    """``Host`` or ``Drive``: who transmits this message."""
    remote: bool
    """A remote (RTR) request: no payload, asks the drive to send this message."""
    timestamp: float
    """Receive time [s, wall clock]."""


class OdriveCodec:
    """Encode and decode CAN Simple frames; every byte layout comes from the DBC."""

    def __init__(self, dbc: Database | None = None) -> None:
        db = dbc if dbc is not None else cached_dbc()
        self._by_name = {}
        for name, command in COMMAND_IDS.items():
            try:
                layout = db.get_message_by_name(name)
            except KeyError:
                raise CanConfigError(f"DBC: message {name} is missing") from None
            if layout.frame_id != command:
                raise CanConfigError(
                    f"DBC: message {name} has id 0x{layout.frame_id:x}, "
                    f"CAN Simple says 0x{command:x}"
                )
            self._by_name[name] = layout
        self._by_command = {layout.frame_id: layout for layout in self._by_name.values()}
        self._floats = {
            name: tuple(s.name for s in layout.signals if s.is_float)
            for name, layout in self._by_name.items()
        }

    def frame_id(self, node: int, name: str) -> int:
        """The 11-bit identifier of message ``name`` for ``node``."""
        if not 0 <= node <= MAX_NODE:
            raise ValueError(f"node id {node} is outside 0..{MAX_NODE}")
        return node << NODE_SHIFT | self._by_name[name].frame_id

    def sender(self, name: str) -> str:
        """``Host`` or ``Drive``, from the DBC."""
        return self._by_name[name].senders[0]

    def state_name(self, state: int) -> str:
        """The DBC's name for an axis state number (``UNKNOWN_<n>`` if it has none)."""
        choices = self._by_name["Heartbeat"].get_signal_by_name("axis_state").choices or {}
        return str(choices.get(state, f"UNKNOWN_{state}"))

    def encode(
        self, node: int, name: str, signals: Mapping[str, float] | None = None, remote: bool = False
    ) -> can.Message:
        """A frame of message ``name`` for ``node``; non-finite floats are a ValueError."""
        layout = self._by_name[name]
        arbitration_id = self.frame_id(node, name)
        if remote:
            return can.Message(
                arbitration_id=arbitration_id,
                is_extended_id=False,
                is_remote_frame=True,
                dlc=layout.length,
            )
        values = dict(signals or {})
        for key in self._floats[name]:
            if not math.isfinite(values.get(key, 0.0)):
                raise ValueError(f"{name}.{key} must be finite, got {values[key]!r}")
        data = layout.encode(values, strict=True) if layout.signals else b""
        return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=data)

    def decode(self, message: can.Message) -> OdriveFrame:
        """Decode a received frame; raise :class:`MalformedFrame` with a counter name if bad."""
        if message.is_error_frame:
            raise MalformedFrame("error_frame")
        if message.is_extended_id:
            raise MalformedFrame("extended_id", f"0x{message.arbitration_id:x}")
        if message.is_fd:
            raise MalformedFrame("fd_frame", f"0x{message.arbitration_id:x}")
        node, command = message.arbitration_id >> NODE_SHIFT, message.arbitration_id & 0x1F
        layout = self._by_command.get(command)
        if layout is None:
            raise MalformedFrame("unknown_command", f"0x{message.arbitration_id:03x}")
        if message.is_remote_frame:
            return OdriveFrame(node, layout.name, {}, layout.senders[0], True, message.timestamp)
        if message.dlc != layout.length or len(message.data) != layout.length:
            raise MalformedFrame(
                "wrong_dlc",
                f"{layout.name} with {len(message.data)} bytes, expected {layout.length}",
            )
        signals = layout.decode(bytes(message.data), decode_choices=False, scaling=True)
        for key in self._floats[layout.name]:
            if not math.isfinite(signals[key]):
                raise MalformedFrame("non_finite", f"{layout.name}.{key} = {signals[key]}")
        return OdriveFrame(node, layout.name, signals, layout.senders[0], False, message.timestamp)


_HOST_COMMAND = Ignored("host_command")
_REMOTE_FRAME = Ignored("remote_frame")


class OdriveProtocol:
    """Host side of ODrive CAN Simple for a set of axes (nodes), in SI units.

    ``torque_constant`` [N·m/A] must equal the drive's motor.config.torque_constant:
    the drive turns the N·m we send back into amperes with it.
    """

    name = "odrive"
    synchronous = False

    def __init__(
        self, nodes: Iterable[int], torque_constant: float, codec: OdriveCodec | None = None
    ) -> None:
        self.nodes = frozenset(nodes)
        for node in self.nodes:
            if not 0 <= node <= MAX_NODE:
                raise CanConfigError(f"ODrive node id {node} is outside 0..{MAX_NODE}")
        if not (math.isfinite(torque_constant) and torque_constant > 0):
            raise CanConfigError(f"torque constant must be positive, got {torque_constant!r}")
        self.torque_constant = torque_constant
        self.codec = codec or OdriveCodec()

    def decode(self, message: can.Message) -> FeedbackEvent | Ignored:
        """The feedback a frame carries; raises :class:`MalformedFrame` for a bad frame."""
        frame = self.codec.decode(message)
        if frame.node not in self.nodes:
            raise MalformedFrame("unknown_node", f"node {frame.node} ({frame.name})")
        if frame.remote:
            return _REMOTE_FRAME
        if frame.sender != DRIVE:
            return _HOST_COMMAND
        s, node, t = frame.signals, frame.node, frame.timestamp
        if frame.name == "Get_Encoder_Estimates":
            return EncoderEstimate(node, t, TAU * s["pos_estimate"], TAU * s["vel_estimate"])
        if frame.name == "Heartbeat":
            state = int(s["axis_state"])
            return DriveStatus(
                node,
                t,
                state,
                self.codec.state_name(state),
                state == AxisState.CLOSED_LOOP_CONTROL,
                int(s["axis_error"]),
            )
        if frame.name == "Get_Error":
            return DriveErrors(node, t, int(s["active_errors"]), int(s["disarm_reason"]))
        k = self.torque_constant
        return CurrentEstimate(node, t, s["torque_target"] / k, s["torque_estimate"] / k)

    def startup_frames(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[can.Message]:
        """Torque mode with passthrough input, limits, clear errors, zero torque, closed loop.

        ``current_limit`` [A], ``speed_limit`` [rad/s] (sent in rev/s).
        """
        return [
            self.codec.encode(
                node,
                "Set_Controller_Mode",
                {"control_mode": ControlMode.TORQUE_CONTROL, "input_mode": InputMode.PASSTHROUGH},
            ),
            self.codec.encode(
                node,
                "Set_Limits",
                {"velocity_limit": speed_limit / TAU, "current_limit": current_limit},
            ),
            self.codec.encode(node, "Clear_Errors", {"identify": 0}),
            self.current_frame(node, 0.0),
            self.codec.encode(
                node, "Set_Axis_State", {"requested_state": AxisState.CLOSED_LOOP_CONTROL}
            ),
        ]

    def connect_steps(self) -> list[StartupStep]:
        """None: an ODrive sends its cyclic messages without being asked."""
        return []

    def startup_steps(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[StartupStep]:
        """One step: the start-up frames, answered by a heartbeat in closed loop, error-free.

        A heartbeat with errors is not a refusal: it may predate Clear_Errors.
        """

        def closed_loop(event: FeedbackEvent) -> bool | None:
            if isinstance(event, DriveStatus) and event.node == node:
                return (event.enabled and not event.errors) or None
            return None

        frames = tuple(self.startup_frames(node, current_limit, speed_limit))
        return [StartupStep("closed-loop request", frames, closed_loop, "reach closed loop")]

    def cycle_frames(self, now: float) -> list[can.Message]:
        """None: the torque frame itself feeds the drive's watchdog."""
        return []

    def current_frame(self, node: int, current: float) -> can.Message:
        """Set_Input_Torque with k·``current`` [A → N·m]."""
        return self.codec.encode(
            node, "Set_Input_Torque", {"input_torque": self.torque_constant * current}
        )

    def as_sent(self, current: float) -> float:
        """``current`` [A]: the float32 torque's rounding is within the round-trip match."""
        return current

    def shutdown_frames(self, node: int, estop: bool = False) -> list[can.Message]:
        """Zero torque, then IDLE (or Estop, which also latches ESTOP_REQUESTED)."""
        last = (
            self.codec.encode(node, "Estop")
            if estop
            else self.codec.encode(node, "Set_Axis_State", {"requested_state": AxisState.IDLE})
        )
        return [self.current_frame(node, 0.0), last]

    def identity_requests(self, node: int) -> list[tuple[str, can.Message, int, int]]:
        """None: can-check only listens to an ODrive."""
        return []

    def describe_errors(self, errors: int) -> str:
        """Names of the ODrive 0.6 error bits set in ``errors``."""
        return describe_odrive_errors(errors)


def protocol_for_rig(rig: Rig, nodes: Iterable[int] | None = None) -> OdriveProtocol:
    """The ODrive protocol for ``rig``'s wheel torque constant, decoding ``nodes``.

    ``nodes`` defaults to the wheel's and the pendulum encoder's.
    """
    if nodes is None:
        nodes = (rig.wheel.node, rig.pendulum.node)
    return OdriveProtocol(nodes, rig.wheel.torque_constant)
