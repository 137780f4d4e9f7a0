"""mjbots moteus over CAN-FD: the host side, built on mjbots' own ``moteus`` package.

Frames are made by ``moteus.Controller``'s ``make_position`` / ``make_stop`` /
``make_brake`` / ``make_query`` and read by the package's multiplex parser and
``scale_register`` (the register map and the documented scaling of each register are the
package's; :func:`parse_bounded` only bounds the parser's work per frame); only
the CAN-FD framing is done here, as moteus documents it: arbitration id
``prefix << 16 | source << 8 | destination``, bit 15 set when a reply is wanted, the
payload padded with the NOP byte 0x50 to a CAN-FD length.

The torque command is position mode with ``kp_scale = kd_scale = 0``: the feed-forward
torque is then all the controller applies, clamped by ``maximum_torque`` (k times the
rig's current limit), and every command carries moteus's own ``watchdog_timeout``: when
no command comes for that long the controller leaves position mode for mode 11
(TIMEOUT), which the next reply reports. Each command asks for the reply of
:data:`QUERY` (mode, position, velocity, torque, the torque the controller is
applying, voltage, temperature, fault); the pendulum's controller is only queried.
Revolutions become radians and N·m becomes A at this edge only.
"""

from __future__ import annotations

import functools
import io
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can
import moteus
from moteus import multiplex as mp
from moteus.protocol import Mode, ParsedRegisters, Register, Writer, scale_register

from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.protocol import (
    CurrentEstimate,
    Decoded,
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
HOST_ID = 0
"""The twin's own CAN id (moteus's ``source_can_id``): replies come addressed to it."""
NODE_IDS = range(1, 127)
"""Controller ids the twin may address: 0 is the host's, 127 (0x7F) the broadcast address."""
REPLY_BIT = 0x8000
"""Set in a command's arbitration id when the controller must reply."""
PADDING = 0x50
"""The multiplex NOP byte: what pads a payload to a CAN-FD length."""
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The payload lengths a CAN-FD frame can have [bytes]."""

MODE_NAMES: Mapping[int, str] = {int(m): m.name for m in Mode}
"""moteus modes (register 0x000) by number, e.g. 10 POSITION, 11 TIMEOUT."""

FAULT_NAMES: Mapping[int, str] = {
    32: "CALIBRATION_FAULT",
    33: "MOTOR_DRIVER_FAULT",
    34: "OVER_VOLTAGE",
    35: "ENCODER_FAULT",
    36: "MOTOR_NOT_CONFIGURED",
    37: "PWM_CYCLE_OVERRUN",
    38: "OVER_TEMPERATURE",
    39: "OUTSIDE_LIMIT",
    40: "UNDER_VOLTAGE",
    41: "CONFIG_CHANGED",
    42: "THETA_INVALID",
    43: "POSITION_INVALID",
    44: "DRIVER_ENABLE_FAULT",
    46: "TIMING_VIOLATION",
}
"""Fault codes of register 0x00f (moteus reference, "Fault") and their names."""


class _Query(moteus.QueryResolution):
    """The reply the twin asks for every tick: the default query (mode, position,
    velocity, torque as float32; voltage, temperature, fault as int8) and the torque
    the controller is applying (0x03a, float32), the command as the drive took it."""

    _extra = {Register.CONTROL_TORQUE: mp.F32}  # noqa: RUF012 - moteus's own class attribute


QUERY = _Query()
"""The query resolution every command asks for."""


UNKNOWN_REGISTER = 1
"""Error code of a READ_ERROR subframe for a register a controller does not have."""
MAX_SUBFRAMES = 64
"""Most register subframes a frame may hold: each takes at least a byte of a 64-byte frame."""


def parse_bounded(data: bytes) -> ParsedRegisters:
    """``moteus.protocol.parse_registers`` with a bound: the package's parser yields one
    READ subframe per register a frame's length field promises without consuming a byte,
    so one garbage frame (``10 ff ff ff 7f``) would hold it for 2³⁵ iterations; here more
    than :data:`MAX_SUBFRAMES` is a ValueError. Scaling is the package's own."""
    command: dict[int, Any] = {}
    response: dict[int, Any] = {}
    query: list[tuple[int, int]] = []
    errors: list[tuple[int, int]] = []
    for count, sub in enumerate(mp.parse_frame(data)):
        if count >= MAX_SUBFRAMES:
            raise ValueError(f"more than {MAX_SUBFRAMES} subframes")
        if isinstance(sub, mp.ErrorSubframe):
            errors.append((sub.register, sub.error_code))
        elif isinstance(sub, mp.RegisterSubframe):
            if sub.type == mp.SubframeType.READ:
                query.append((sub.register, sub.resolution))
                continue
            value = _scaled(sub.register, sub.resolution, sub.value)
            (command if sub.type == mp.SubframeType.WRITE else response)[sub.register] = value
    return ParsedRegisters(command, response, query, errors)


@dataclass(frozen=True)
class ReplyLayout:
    """A reply's bytes with every value zero, and where each value goes."""

    template: bytes
    fields: tuple[tuple[int, int, int, float, bool], ...]
    """(offset, register, resolution, scale, integer) of each value; an integer register
    (mode, fault) is taken as it stands, as ``scale_register`` takes it."""

    def read(self, data: bytes) -> dict[int, float] | None:
        """The registers of ``data`` if it has exactly this layout (every byte outside the
        values equal, NOP padding after), scaled as ``scale_register`` scales them; else
        None (then the general parser reads it). The multiplex grammar is read left to
        right, so equal header bytes at equal places parse the same."""
        size = len(self.template)
        if len(data) < size or data[size:].strip(bytes([PADDING])):
            return None
        values: dict[int, float] = {}
        start = 0
        for offset, register, resolution, scale, integer in self.fields:
            if data[start:offset] != self.template[start:offset]:
                return None
            raw = struct.unpack_from(mp.TYPES[resolution].format, data, offset)[0]
            if integer:
                values[register] = int(raw)
            elif resolution != mp.F32 and raw == -(1 << (8 * mp.resolution_size(resolution) - 1)):
                values[register] = math.nan  # the protocol's "not a number"
            else:
                values[register] = raw * scale
            start = offset + mp.resolution_size(resolution)
        if data[start:size] != self.template[start:size]:
            return None
        return values


def reply_layout(query: list[tuple[int, int]], known: set[int]) -> ReplyLayout:
    """The reply to ``query``: runs of neighbouring registers with one resolution in one
    subframe, headed as moteus's WriteCombiner heads them (the firmware packs them so),
    READ_ERROR for a register the emulator does not have."""
    buffer = io.BytesIO()
    writer = Writer(buffer)
    fields = []
    for run in _runs([q for q in query if q[0] in known]):
        combiner = mp.WriteCombiner(writer, mp.REPLY_BASE, run[0][0], [r for _, r in run])
        for register, resolution in run:
            if combiner.maybe_write():
                scale = 1.0 if resolution == mp.F32 else scale_register(register, resolution, 1)
                integer = isinstance(scale_register(register, mp.INT8, 1), int)
                fields.append((writer.size(), register, resolution, float(scale), integer))
                writer.write(0, resolution)
    for register, _ in query:
        if register not in known:
            writer.write_int8(mp.READ_ERROR)
            writer.write_varuint(register)
            writer.write_varuint(UNKNOWN_REGISTER)
    return ReplyLayout(buffer.getvalue(), tuple(fields))


def _runs(query: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """Consecutive registers with the same resolution, in the order asked."""
    runs: list[list[tuple[int, int]]] = []
    for register, resolution in query:
        last = runs[-1][-1] if runs else None
        if last is not None and last[0] + 1 == register and last[1] == resolution:
            runs[-1].append((register, resolution))
        else:
            runs.append([(register, resolution)])
    return runs


@functools.cache
def _scale(register: int, resolution: int) -> tuple[float, bool]:
    """(scale, integer) of a register at a resolution, from ``scale_register`` itself: its
    chain of comparisons costs ~50 µs a frame here, so each pair is asked once."""
    integer = isinstance(scale_register(register, mp.INT8, 1), int)
    return float(scale_register(register, resolution, 1)), integer


def _scaled(register: int, resolution: int, raw: Any) -> Any:
    """What ``scale_register(register, resolution, raw)`` gives, from the cached scale."""
    scale, integer = _scale(register, resolution)
    if integer:
        return int(raw)
    if resolution != mp.F32 and raw == -(1 << (8 * mp.resolution_size(resolution) - 1)):
        return math.nan  # the protocol's "not a number"
    return raw * scale


def describe_moteus_fault(code: int) -> str:
    """``MOTOR_DRIVER_FAULT`` for fault 33, ``FAULT_<n>`` for one without a name, '' for 0."""
    if not code:
        return ""
    return FAULT_NAMES.get(code, f"FAULT_{code}")


def fd_length(size: int) -> int:
    """The shortest CAN-FD payload length [bytes] that holds ``size`` bytes."""
    for length in FD_LENGTHS:
        if length >= size:
            return length
    raise ValueError(f"{size} bytes do not fit one CAN-FD frame (64 at most)")


def fd_frame(arbitration_id: int, data: bytes) -> can.Message:
    """A CAN-FD frame with bit-rate switch, ``data`` padded with :data:`PADDING`."""
    padded = data + bytes([PADDING]) * (fd_length(len(data)) - len(data))
    return can.Message(
        arbitration_id=arbitration_id,
        data=padded,
        is_extended_id=arbitration_id > 0x7FF,
        is_fd=True,
        bitrate_switch=True,
    )


def command_frame(command: Any) -> can.Message:
    """The CAN-FD frame of a ``moteus.Command`` (destination, source, reply bit, prefix)."""
    arbitration_id = (
        int(command.destination)
        | (REPLY_BIT if command.reply_required else 0)
        | (int(command.source) << 8)
        | (int(command.can_prefix) << 16)
    )
    return fd_frame(arbitration_id, bytes(command.data))


def reply_id(node: int, host: int = HOST_ID) -> int:
    """The arbitration id of controller ``node``'s reply to ``host``."""
    return node << 8 | host


class MoteusProtocol:
    """Host side of moteus controllers (wheel and pendulum) in SI units.

    ``torque_constant`` [N·m/A] turns the twin's current into the controller's N·m (the
    output torque per ampere of the rig's motor); ``watchdog_timeout`` [s] goes in every
    command; ``pendulum`` is the node only queried (None: none).
    """

    name = "moteus"
    synchronous = True

    def __init__(
        self,
        nodes: Iterable[int],
        torque_constant: float,
        watchdog_timeout: float,
        *,
        wheel: int | None = None,
        pendulum: int | None = None,
        current_limit: float = math.inf,
    ) -> None:
        self.nodes = frozenset(nodes)
        for node in self.nodes:
            if node not in NODE_IDS:
                raise CanConfigError(f"moteus id {node} is outside 1..126")
        if not (math.isfinite(torque_constant) and torque_constant > 0):
            raise CanConfigError(f"torque constant must be positive, got {torque_constant!r}")
        self.torque_constant = torque_constant
        self.watchdog_timeout = watchdog_timeout
        self.maximum_torque = torque_constant * current_limit
        self.wheel, self.pendulum = wheel, pendulum
        self._controllers = {
            n: moteus.Controller(id=n, query_resolution=QUERY, source_can_id=HOST_ID)
            for n in self.nodes
        }
        self._commanded = False
        self._queries: dict[int, can.Message] = {}
        self._templates: dict[tuple[int, float], tuple[bytes, int, can.Message]] = {}
        self.supply: dict[int, tuple[float, float]] = {}
        """Newest (voltage [V], temperature [°C]) each controller reported."""
        query = mp.QueryParser.parse(moteus.Controller(id=1, query_resolution=QUERY)
                                     .make_query().data)  # fmt: skip
        self._expected = reply_layout(query, {r for r, _ in query})
        """The reply a controller gives to this query, laid out as moteus's writer does:
        a reply with exactly its header bytes is read without the general parser."""

    def _controller(self, node: int) -> Any:
        controller = self._controllers.get(node)
        if controller is None:
            controller = self._controllers[node] = moteus.Controller(
                id=node, query_resolution=QUERY, source_can_id=HOST_ID
            )
        return controller

    # --- frames in ------------------------------------------------------------------

    def decode(self, message: can.Message) -> Decoded:
        """The status, encoder and torque a reply carries; raises MalformedFrame if bad."""
        if message.is_error_frame:
            raise MalformedFrame("error_frame")
        if message.is_remote_frame:
            raise MalformedFrame("remote_frame", f"0x{message.arbitration_id:x}")
        if not message.is_fd:
            raise MalformedFrame("not_fd", f"0x{message.arbitration_id:x}")
        arbitration_id = message.arbitration_id
        if arbitration_id >> 16:
            return _OTHER_PREFIX
        source, destination = (arbitration_id >> 8) & 0x7F, arbitration_id & 0x7F
        if destination != HOST_ID:
            return _HOST_COMMAND  # a command to a controller (ours, echoed, or another host's)
        if source not in self.nodes:
            raise MalformedFrame("unknown_node", f"node {source}")
        data = bytes(message.data)
        values = self._expected.read(data)
        if values is not None:
            return self._events(source, message.timestamp, values)
        try:
            values = parse_bounded(data).response
        except Exception as exc:  # struct.error, RuntimeError: a truncated or bad subframe
            raise MalformedFrame("bad_subframe", f"node {source}: {exc}") from None
        return self._events(source, message.timestamp, values)

    def _events(
        self, node: int, t: float, values: Mapping[int, Any]
    ) -> tuple[FeedbackEvent, ...]:
        missing = [r.name for r in (Register.MODE, Register.POSITION, Register.VELOCITY)
                   if r not in values]  # fmt: skip
        if missing:
            raise MalformedFrame("missing_register", f"node {node}: no {missing[0]}")
        position, velocity = values[Register.POSITION], values[Register.VELOCITY]
        if not (math.isfinite(position) and math.isfinite(velocity)):
            raise MalformedFrame("non_finite", f"node {node}: position {position}")
        mode = int(values[Register.MODE])
        fault = int(values.get(Register.FAULT, 0) or 0)
        status = DriveStatus(node, t, mode, MODE_NAMES.get(mode, f"MODE_{mode}"),
                             mode == Mode.POSITION, fault)  # fmt: skip
        events: list[FeedbackEvent] = [status, EncoderEstimate(node, t, TAU * position,
                                                               TAU * velocity)]
        if Register.VOLTAGE in values and Register.TEMPERATURE in values:
            self.supply[node] = (values[Register.VOLTAGE], values[Register.TEMPERATURE])
        target, torque = values.get(Register.CONTROL_TORQUE), values.get(Register.TORQUE)
        if target is not None and torque is not None and math.isfinite(target + torque):
            k = self.torque_constant
            events.append(CurrentEstimate(node, t, target / k, torque / k))
        return tuple(events)

    # --- frames out -----------------------------------------------------------------

    def connect_steps(self) -> list[StartupStep]:
        """None: a controller answers queries from power-on."""
        return []

    def startup_steps(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[StartupStep]:
        """Stop (which clears a fault or a timeout), then position mode at zero torque,
        answered by a reply in POSITION mode. ``current_limit`` [A] sets each command's
        ``maximum_torque``; ``speed_limit`` is the twin's own check (moteus's
        ``velocity_limit`` shapes position trajectories, not torque)."""
        self.maximum_torque = self.torque_constant * current_limit

        def stopped(event: FeedbackEvent) -> bool | str | None:
            if isinstance(event, DriveStatus) and event.node == node:
                if event.state == Mode.STOPPED:
                    return True
            return None

        def position_mode(event: FeedbackEvent) -> bool | str | None:
            if not (isinstance(event, DriveStatus) and event.node == node):
                return None
            if event.state == Mode.FAULT:
                return f"mode FAULT, fault {event.errors} {describe_moteus_fault(event.errors)}"
            return event.state == Mode.POSITION or None

        stop = command_frame(self._controller(node).make_stop(query=True))
        return [
            StartupStep("stop", (stop,), stopped, "stop"),
            StartupStep("position mode, zero gains", (self.current_frame(node, 0.0),),
                        position_mode, "enter position mode"),
        ]

    def cycle_frames(self, now: float) -> list[can.Message]:
        """A query of each controller that no command asked this tick (the pendulum's
        always; the wheel's while no torque goes to it)."""
        commanded, self._commanded = self._commanded, False
        frames = []
        for node in (self.wheel, self.pendulum):
            if node is None or (node == self.wheel and commanded):
                continue
            query = self._queries.get(node)
            if query is None:  # the same frame every tick: made once by moteus
                query = self._queries[node] = command_frame(self._controller(node).make_query())
            frames.append(_copy(query))
        return frames

    def current_frame(self, node: int, current: float) -> can.Message:
        """Position mode, kp = kd = 0, feed-forward k·``current`` [A → N·m], the watchdog,
        and the query."""
        torque = self.torque_constant * current
        if not math.isfinite(torque):
            raise ValueError(f"current must be finite, got {current!r}")
        if node == self.wheel:
            self._commanded = True
        data, offset, frame = self._template(node)
        # moteus laid the frame out once; every tick only the float32 torque differs.
        payload = bytearray(data)
        struct.pack_into("<f", payload, offset, torque)
        return can.Message(arbitration_id=frame.arbitration_id, data=payload,
                           is_extended_id=frame.is_extended_id, is_fd=True,
                           bitrate_switch=True)  # fmt: skip

    def _template(self, node: int) -> tuple[bytes, int, can.Message]:
        """moteus's position command for ``node`` with a marker torque, and the marker's
        offset: the frame every torque command copies (made again if the limit changes)."""
        key = (node, self.maximum_torque)
        template = self._templates.get(key)
        if template is None:
            command = self._controller(node).make_position(
                position=math.nan,
                velocity=0.0,
                feedforward_torque=_MARKER,
                kp_scale=0.0,
                kd_scale=0.0,
                maximum_torque=self.maximum_torque,
                watchdog_timeout=self.watchdog_timeout,
                query=True,
            )
            frame = command_frame(command)
            data = bytes(frame.data)
            offset = data.find(_MARKER_BYTES)
            if offset < 0 or data.find(_MARKER_BYTES, offset + 1) >= 0:
                raise AssertionError("moteus position command: the torque field is not unique")
            template = self._templates[key] = (data, offset, frame)
        return template

    def as_sent(self, current: float) -> float:
        """``current`` [A]: the float32 torque's rounding is within the round-trip match."""
        return current

    def shutdown_frames(self, node: int, estop: bool = False) -> list[can.Message]:
        """Zero torque, then stop (or brake: the windings shorted)."""
        controller = self._controller(node)
        last = controller.make_brake() if estop else controller.make_stop()
        return [self.current_frame(node, 0.0), command_frame(last)]

    def identity_requests(self, node: int) -> list[tuple[str, can.Message, int, int]]:
        """None: can-check listens only, and a moteus sends nothing unasked."""
        return []

    def describe_errors(self, errors: int) -> str:
        """The name of a moteus fault code."""
        return describe_moteus_fault(errors)


_HOST_COMMAND = Ignored("host_command")
_OTHER_PREFIX = Ignored("other_prefix")
_MARKER = -12345.6787109375
"""A torque [N·m] exact in float32, that no other field of a command carries."""
_MARKER_BYTES = struct.pack("<f", _MARKER)


def _copy(frame: can.Message) -> can.Message:
    """A fresh frame with ``frame``'s id and bytes (a sent frame is the bus's to stamp)."""
    return can.Message(arbitration_id=frame.arbitration_id, data=bytes(frame.data),
                       is_extended_id=frame.is_extended_id, is_fd=True, bitrate_switch=True)


def protocol_for_rig(rig: Rig, nodes: Iterable[int] | None = None) -> MoteusProtocol:
    """The moteus protocol for ``rig``: its torque constant, watchdog, current limit."""
    if nodes is None:
        nodes = (rig.wheel.node, rig.pendulum.node)
    return MoteusProtocol(
        nodes,
        rig.wheel.torque_constant,
        rig.wheel.watchdog_timeout,
        wheel=rig.wheel.node,
        pendulum=rig.pendulum.node,
        current_limit=rig.wheel.current_limit,
    )
