"""Host side of the CANopen drives: CiA 402 cyclic synchronous torque and EPOS2 Current Mode.

:class:`CanopenProtocol` is a :class:`~rwp_twin.can.protocol.DriveProtocol`
for the CAN backend, in SI units at its edges:

- connect steps (before the loop starts; nothing moves): NMT pre-operational,
  the drive's producer heartbeat (0x1017) and its consumer heartbeat on the
  twin (0x1016:01), the interpolation period = SYNC period (0x60C2, CST),
  the rated torque and current read back (0x6076, 0x6075), the PDO mapping
  written (if ``[canopen] configure_pdos``), NMT start;
- start-up steps on arming, each an acknowledged SDO write, the state changes
  gated on the statusword the drive reports: fault reset, mode of operation
  (10 CST or −3 Current Mode), current limit, then shutdown → READY_TO_SWITCH_ON,
  switch on → SWITCHED_ON, enable operation → OPERATION_ENABLED;
- per tick: the set-point RPDO (‰ of the rated torque for CST; mA for
  Current Mode), then SYNC (CST) and, when due, the twin's heartbeat;
- on the way out: zero set-point, then quick stop or shutdown by SDO;
- decoding: TPDOs → encoder estimates, drive status (statusword), current;
  heartbeats → NMT state; EMCY → named emergencies; SDO answers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import can
from canopen.objectdictionary import ObjectDictionary

from rwp_twin.can.canopen import sdo
from rwp_twin.can.canopen.dictionary import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    MODE_CYCLIC_SYNCHRONOUS_TORQUE,
    MODE_EPOS2_CURRENT,
    NMT_ID,
    NMT_PRE_OPERATIONAL,
    NMT_START,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC_ID,
    Control,
    DriveState,
    drive_state,
    emcy_name,
    nmt_state_name,
    object_dictionary,
    state_name,
)
from rwp_twin.can.canopen.heartbeat import consumer_heartbeat
from rwp_twin.can.canopen.layout import (
    Entry,
    Pdo,
    PdoCodec,
    drive_pdos,
    encoder_pdos,
    variable,
)
from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.protocol import (
    CurrentEstimate,
    Decoded,
    DriveEmergency,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    Ignored,
    NodeHeartbeat,
    SdoAnswer,
)
from rwp_twin.can.rig import Rig
from rwp_twin.can.startup import StartupStep, StepCheck

TAU = 2.0 * math.pi
RPM = TAU / 60.0
"""rad/s per rpm (velocity actual value 0x606C is in rpm on EPOS drives and the emulator)."""
FAULT_BIT = 0x0008
"""Statusword bit 3: fault (what :class:`DriveStatus` ``errors`` carries)."""
_EMCY_SIZE = 8

_HOST_COMMAND = Ignored("host_command")
_SYNC = Ignored("sync")
_HOST_HEARTBEAT = Ignored("host_heartbeat")


@dataclass
class _Feedback:
    """Per-node decoding state: the pieces of an estimate that arrive in different PDOs."""

    velocity: float = 0.0
    position: float | None = None
    position_time: float | None = None
    rated_torque: float | None = None
    """[N·m], 0x6076 read from the drive."""
    rated_current: float | None = None
    """[A], 0x6075 read from the drive."""
    last_emcy: str = ""
    statusword: int | None = None


def _ms(seconds: float) -> int:
    return max(round(seconds * 1e3), 1) if seconds > 0 else 0


class CanopenProtocol:
    """The twin as the CANopen master of one rig (``cia402`` or ``epos2-current``)."""

    def __init__(self, rig: Rig, nodes: Iterable[int] | None = None) -> None:
        if rig.protocol not in ("cia402", "epos2-current"):
            raise CanConfigError(f"{rig.path}: protocol {rig.protocol!r} is not CANopen")
        self.name = rig.protocol
        self.rig = rig
        self.csp = rig.protocol == "cia402"
        """True for cyclic synchronous torque (SYNC-driven), False for event-driven PDOs."""
        self.synchronous = self.csp
        wheel, pendulum, settings = rig.wheel, rig.pendulum, rig.canopen
        self.wheel_node, self.pendulum_node = wheel.node, pendulum.node
        self.host_node = settings.host_node
        self.nodes = frozenset(nodes if nodes is not None else (wheel.node, pendulum.node))
        self.od: ObjectDictionary = object_dictionary(rig.protocol, settings.eds, wheel.node)
        event_ms = _ms(rig.messages.encoder)
        auxiliary = pendulum.object if pendulum.source == "auxiliary" else None
        self.drive_pdos = drive_pdos(rig.protocol, event_ms, auxiliary)
        self._tpdos: dict[int, tuple[int, Pdo, PdoCodec]] = {}
        self._rpdo = PdoCodec(self.drive_pdos[0], self.od)
        for pdo in self.drive_pdos[1:]:
            self._tpdos[pdo.cob_id(wheel.node)] = (wheel.node, pdo, PdoCodec(pdo, self.od))
        self.encoder_od: ObjectDictionary | None = None
        self.encoder_pdos: tuple[Pdo, ...] = ()
        if pendulum.source == "cia406":
            self.encoder_od = object_dictionary("cia406", settings.encoder_eds, pendulum.node)
            self.encoder_pdos = encoder_pdos(self.csp, event_ms)
            for pdo in self.encoder_pdos:
                self._tpdos[pdo.cob_id(pendulum.node)] = (
                    pendulum.node,
                    pdo,
                    PdoCodec(pdo, self.encoder_od),
                )
        self._feedback = {node: _Feedback() for node in (wheel.node, pendulum.node)}
        self._next_heartbeat = -math.inf

    # --- decoding -------------------------------------------------------------------

    def decode(self, message: can.Message) -> Decoded:
        """The feedback a frame carries; raises :class:`MalformedFrame` for a bad frame."""
        if message.is_error_frame:
            raise MalformedFrame("error_frame")
        if message.is_extended_id:
            raise MalformedFrame("extended_id", f"0x{message.arbitration_id:x}")
        if message.is_fd:
            raise MalformedFrame("fd_frame", f"0x{message.arbitration_id:x}")
        cob = message.arbitration_id
        if message.is_remote_frame:
            return Ignored("remote_frame")
        if cob == NMT_ID:
            return _HOST_COMMAND
        if cob == SYNC_ID:
            return _SYNC
        data, t = bytes(message.data), message.timestamp
        if cob in self._tpdos:
            return self._decode_tpdo(cob, data, t)
        function, node = cob & 0x780, cob & 0x7F
        if function == HEARTBEAT_BASE and node == self.host_node:
            return _HOST_HEARTBEAT
        if node not in self.nodes:
            raise MalformedFrame("unknown_node", f"0x{cob:03x}")
        if function == HEARTBEAT_BASE:
            if len(data) != 1:
                raise MalformedFrame("wrong_dlc", f"heartbeat of node {node}: {len(data)} bytes")
            try:
                return NodeHeartbeat(node, t, nmt_state_name(data[0]))
            except KeyError:
                raise MalformedFrame("bad_nmt_state", f"node {node}: 0x{data[0]:02x}") from None
        if function == EMCY_BASE:
            return self._decode_emcy(node, data, t)
        if function == SDO_TX_BASE:
            return sdo.parse_answer(node, data, t)
        if function == SDO_RX_BASE or cob == self.drive_pdos[0].cob_id(self.wheel_node):
            return _HOST_COMMAND
        raise MalformedFrame("unknown_cob_id", f"0x{cob:03x}")

    def _decode_emcy(self, node: int, data: bytes, t: float) -> DriveEmergency:
        if len(data) != _EMCY_SIZE:
            raise MalformedFrame("wrong_dlc", f"EMCY of node {node}: {len(data)} bytes")
        code = int.from_bytes(data[0:2], "little")
        name = emcy_name(code)
        state = self._feedback.get(node)
        if state is not None:
            state.last_emcy = "" if code == 0 else name
        return DriveEmergency(node, t, code, data[2], name)

    def _decode_tpdo(self, cob: int, data: bytes, t: float) -> Decoded:
        node, pdo, codec = self._tpdos[cob]
        if len(data) != pdo.size:
            raise MalformedFrame("wrong_dlc", f"{pdo.name} of node {node}: {len(data)} bytes")
        values = dict(zip((e.index for e in pdo.entries), codec.unpack(data), strict=True))
        state = self._feedback[node]
        events: list[FeedbackEvent] = []
        if 0x6004 in values:  # CiA 406 position value: uint32 counts, wraps like int32
            counts = values[0x6004] - (1 << 32) if values[0x6004] >= 1 << 31 else values[0x6004]
            events.append(self._pendulum_estimate(node, t, counts, auxiliary=False))
        if self.rig.pendulum.object in values and self.rig.pendulum.source == "auxiliary":
            events.append(self._pendulum_estimate(node, t, values[self.rig.pendulum.object], True))
        if 0x606C in values:
            state.velocity = values[0x606C] * RPM
        if 0x6064 in values:
            position = values[0x6064] * TAU / self.rig.wheel.counts_per_rev
            events.append(EncoderEstimate(node, t, position, state.velocity))
        if 0x6041 in values:
            events.append(self._status(node, t, values[0x6041]))
        if 0x6077 in values and state.rated_torque is not None:
            per_mille = state.rated_torque / 1000.0 / self.rig.wheel.torque_constant
            events.append(
                CurrentEstimate(node, t, values[0x6074] * per_mille, values[0x6077] * per_mille)
            )
        if 0x6078 in values and not self.csp:
            # Current Mode reports no set-point echo: the measured current stands for both.
            current = values[0x6078] / 1000.0
            events.append(CurrentEstimate(node, t, current, current))
        if not events:
            return Ignored("tpdo_without_feedback")
        return tuple(events)

    def _pendulum_estimate(
        self, node: int, t: float, counts: int, auxiliary: bool
    ) -> EncoderEstimate:
        key = self.pendulum_node
        state = self._feedback[key]
        position = counts * TAU / self.rig.pendulum.counts_per_rev
        velocity = 0.0
        if state.position is not None and state.position_time is not None:
            dt = t - state.position_time
            if dt > 0:
                velocity = (position - state.position) / dt
        state.position, state.position_time = position, t
        return EncoderEstimate(node, t, position, velocity, auxiliary=auxiliary)

    def _status(self, node: int, t: float, statusword: int) -> DriveStatus:
        self._feedback[node].statusword = statusword
        state = drive_state(statusword)
        return DriveStatus(
            node,
            t,
            statusword,
            state_name(statusword),
            state == DriveState.OPERATION_ENABLED,
            statusword & FAULT_BIT,
        )

    def describe_errors(self, errors: int) -> str:
        """``FAULT`` and the last emergency heard from the wheel drive, '' for no fault."""
        if not errors & FAULT_BIT:
            return ""
        emcy = self._feedback[self.wheel_node].last_emcy
        return f"FAULT ({emcy})" if emcy else "FAULT"

    def identity_requests(self, node: int) -> list[tuple[str, can.Message, int, int]]:
        """SDO reads of the identity object 0x1018 and, for the drive, the statusword."""
        names = ("vendor_id", "product_code", "revision", "serial")
        requests = [
            (n, sdo.upload(node, 0x1018, i + 1), 0x1018, i + 1) for i, n in enumerate(names)
        ]
        if node == self.wheel_node:
            requests.append(("statusword", sdo.upload(node, 0x6041, 0), 0x6041, 0))
        return requests

    # --- set-points -----------------------------------------------------------------

    def _per_mille_torque(self, current: float) -> int:
        rated = self._feedback[self.wheel_node].rated_torque
        if current == 0.0 or rated is None:
            if current != 0.0:
                raise RuntimeError("the rated torque 0x6076 has not been read yet")
            return 0
        value = round(current * self.rig.wheel.torque_constant / rated * 1000.0)
        return max(-32768, min(32767, value))

    def current_frame(self, node: int, current: float) -> can.Message:
        """The set-point RPDO for motor current ``current`` [A]: ‰ of rated torque, or mA."""
        if self.csp:
            payload = self._rpdo.pack([self._per_mille_torque(current)])
        else:
            milliamps = max(-32768, min(32767, round(current * 1000.0)))
            payload = self._rpdo.pack([milliamps, 0])
        cob = self.drive_pdos[0].cob_id(node)
        return can.Message(arbitration_id=cob, data=payload, is_extended_id=False)

    def as_sent(self, current: float) -> float:
        """``current`` [A] as the drive receives it, after the set-point's quantisation."""
        if not self.csp:
            return round(current * 1000.0) / 1000.0
        rated = self._feedback[self.wheel_node].rated_torque
        if rated is None:
            return current
        return self._per_mille_torque(current) * rated / 1000.0 / self.rig.wheel.torque_constant

    def cycle_frames(self, now: float) -> list[can.Message]:
        """SYNC (CST), and the twin's heartbeat when its period is due."""
        frames = []
        if self.csp:
            frames.append(can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False))
        period = self.rig.canopen.host_heartbeat_period
        if period > 0 and now >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + period, now)
            frames.append(
                can.Message(
                    arbitration_id=HEARTBEAT_BASE + self.host_node,
                    data=b"\x05",  # OPERATIONAL
                    is_extended_id=False,
                )
            )
        return frames

    def shutdown_frames(self, node: int, estop: bool = False) -> list[can.Message]:
        """Zero set-point, quick stop (``estop``) or shutdown by the controlword, consumer off.

        The consumer heartbeat goes off last: the twin stops its heartbeat when it exits,
        and a disabled drive need not fault for that.
        """
        command = Control.QUICK_STOP if estop else Control.SHUTDOWN
        return [
            self.current_frame(node, 0.0),
            self._write(node, 0x6040, 0, int(command)),
            self._write(node, 0x1016, 1, 0),
        ]

    def _consumer_setting(self) -> int:
        """0x1016:01: the twin's node id and the drive's timeout [ms] (0 = no consumer)."""
        if self.rig.canopen.host_heartbeat_period <= 0:
            return 0  # the rig file refuses a watchdog time without the twin's heartbeat
        return consumer_heartbeat(self.host_node, self.rig.wheel.watchdog_timeout)

    # --- SDO and NMT ----------------------------------------------------------------

    def _write(self, node: int, index: int, subindex: int, value: int) -> can.Message:
        od = self.encoder_od if node == self.pendulum_node and self.encoder_od else self.od
        return sdo.download(node, variable(od, _entry(index, subindex)), value)

    def _nmt(self, command: int) -> StartupStep:
        name = "NMT start" if command == NMT_START else "NMT pre-operational"
        frames = tuple(
            can.Message(arbitration_id=NMT_ID, data=bytes([command, node]), is_extended_id=False)
            for node in sorted({self.wheel_node, self.pendulum_node})
        )
        return StartupStep(name, frames)

    def _sdo_step(self, node: int, index: int, subindex: int, value: int, what: str) -> StartupStep:
        frame = self._write(node, index, subindex, value)
        return StartupStep(
            f"{what}: 0x{index:04X}:{subindex:02X} = {value}",
            (frame,),
            _acknowledged(node, index, subindex),
            f"acknowledge the SDO write 0x{index:04X}:{subindex:02X}",
        )

    def _read_step(self, index: int, what: str, store: str, scale: float) -> StartupStep:
        node, state = self.wheel_node, self._feedback[self.wheel_node]
        var = variable(self.od, _entry(index, 0))

        def check(event: FeedbackEvent) -> bool | str | None:
            if not isinstance(event, SdoAnswer) or event.node != node or event.index != index:
                return None
            if event.abort_code:
                return sdo.abort_text(event.abort_code)
            value = int(var.decode_raw(event.data.ljust(len(var) // 8, b"\0")))
            if value <= 0:
                return f"{what} 0x{index:04X} is {value}: set the motor data in the drive"
            setattr(state, store, value * scale)
            return True

        return StartupStep(
            f"read {what} 0x{index:04X}",
            (sdo.upload(node, index, 0),),
            check,
            f"answer the SDO read of 0x{index:04X}",
        )

    def _mapping_steps(self, node: int, pdos: tuple[Pdo, ...]) -> list[StartupStep]:
        steps = []
        for pdo in pdos:
            cob, comm, mapping = pdo.cob_id(node), pdo.communication_index, pdo.mapping_index
            writes = [(comm, 1, cob | 0x8000_0000, "disable"), (mapping, 0, 0, "clear map")]
            writes += [(mapping, i + 1, e.mapping, "map") for i, e in enumerate(pdo.entries)]
            writes += [
                (mapping, 0, len(pdo.entries), "map count"),
                (comm, 2, pdo.transmission, "transmission type"),
            ]
            if pdo.kind == "tx":
                writes.append((comm, 5, pdo.event_timer_ms, "event timer"))
            writes.append((comm, 1, cob, "enable"))
            steps += [
                self._sdo_step(node, index, sub, value, f"{pdo.name} {what}")
                for index, sub, value, what in writes
            ]
        return steps

    def connect_steps(self) -> list[StartupStep]:
        """Pre-operational, heartbeats, SYNC period, motor data, PDO mapping, NMT start."""
        rig, wheel = self.rig, self.wheel_node
        steps = [self._nmt(NMT_PRE_OPERATIONAL)]
        heartbeat = _ms(rig.messages.heartbeat)
        for node in sorted({wheel, self.pendulum_node}):
            if node == wheel or self.encoder_od is not None:
                steps.append(self._sdo_step(node, 0x1017, 0, heartbeat, "producer heartbeat"))
        # The consumer stays off until arming: the twin's heartbeat pauses between set-up
        # and the loop's first tick, and a drive that faults then only makes noise.
        steps.append(self._sdo_step(wheel, 0x1016, 1, 0, "consumer heartbeat off"))
        if self.csp:
            period_ms = rig.messages.encoder * 1e3
            if abs(period_ms - round(period_ms)) > 1e-9 or round(period_ms) < 1:
                raise CanConfigError(
                    f"{rig.path}: [messages] encoder_period: the SYNC period must be a whole "
                    f"number of ms for 0x60C2, got {rig.messages.encoder!r}"
                )
            steps.append(self._sdo_step(wheel, 0x60C2, 1, round(period_ms), "interpolation"))
            steps.append(self._sdo_step(wheel, 0x60C2, 2, -3, "interpolation index"))
            steps.append(self._read_step(0x6076, "motor rated torque", "rated_torque", 1e-3))
            steps.append(self._read_step(0x6075, "motor rated current", "rated_current", 1e-3))
        if rig.canopen.configure_pdos:
            steps += self._mapping_steps(wheel, self.drive_pdos)
            if self.encoder_od is not None:
                steps += self._mapping_steps(self.pendulum_node, self.encoder_pdos)
        steps.append(self._nmt(NMT_START))
        return steps

    def startup_steps(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[StartupStep]:
        """Fault reset, mode, current limit, then the CiA 402 state machine to enabled.

        ``current_limit`` [A]; ``speed_limit`` [rad/s] is the supervisor's to enforce
        here (neither CST nor Current Mode limits speed in the drive).
        """
        mode = MODE_CYCLIC_SYNCHRONOUS_TORQUE if self.csp else MODE_EPOS2_CURRENT
        steps = [
            self._sdo_step(node, 0x1016, 1, self._consumer_setting(), "consumer heartbeat"),
            self._sdo_step(node, 0x6040, 0, int(Control.DISABLE_VOLTAGE), "fault reset (low)"),
            self._sdo_step(node, 0x6040, 0, int(Control.FAULT_RESET), "fault reset (edge)"),
            StartupStep(
                "leave FAULT", (), _state_check(node, DriveState.SWITCH_ON_DISABLED), "leave FAULT"
            ),
            self._sdo_step(node, 0x6060, 0, mode, "mode of operation"),
        ]
        if self.csp:
            rated = self._feedback[node].rated_current or current_limit
            per_mille = max(1, min(65535, round(current_limit / rated * 1000.0)))
            steps.append(self._sdo_step(node, 0x6073, 0, per_mille, "max current (‰)"))
        else:
            milliamps = max(1, min(65535, round(current_limit * 1000.0)))
            steps.append(self._sdo_step(node, 0x6410, 1, milliamps, "current limit (mA)"))
        for command, state in (
            (Control.SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
            (Control.SWITCH_ON, DriveState.SWITCHED_ON),
            (Control.ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        ):
            frame = self._write(node, 0x6040, 0, int(command))
            steps.append(
                StartupStep(
                    command.name.lower().replace("_", " "),
                    (frame,),
                    _transition_check(node, state),
                    f"reach {state.name}",
                )
            )
        return steps


def _entry(index: int, subindex: int) -> Entry:
    return Entry(index, subindex, 0)


def _acknowledged(node: int, index: int, subindex: int) -> StepCheck:
    def check(event: FeedbackEvent) -> bool | str | None:
        if not isinstance(event, SdoAnswer) or event.node != node:
            return None
        if (event.index, event.subindex) != (index, subindex):
            return None
        return True if event.abort_code == 0 else sdo.abort_text(event.abort_code)

    return check


def _state_check(node: int, wanted: DriveState) -> StepCheck:
    def check(event: FeedbackEvent) -> bool | str | None:
        if isinstance(event, DriveStatus) and event.node == node:
            return True if drive_state(event.state) == wanted else None
        return None

    return check


def _transition_check(node: int, wanted: DriveState) -> StepCheck:
    """Acknowledged, then the statusword reports ``wanted``; FAULT on the way is a refusal."""
    acknowledged = False

    def check(event: FeedbackEvent) -> bool | str | None:
        nonlocal acknowledged
        if isinstance(event, SdoAnswer) and event.node == node and event.index == 0x6040:
            if event.abort_code:
                return sdo.abort_text(event.abort_code)
            acknowledged = True
            return None
        if not (acknowledged and isinstance(event, DriveStatus) and event.node == node):
            return None
        state = drive_state(event.state)
        if state == wanted:
            return True
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            return f"the drive answered {event.state_name} (statusword 0x{event.state:04X})"
        return None

    return check


def protocol_for_rig(rig: Rig, nodes: Iterable[int] | None = None) -> CanopenProtocol:
    """The CANopen master for ``rig`` (the registry's entry for ``cia402``/``epos2-current``)."""
    return CanopenProtocol(rig, nodes)
