"""What a motor-driver protocol provides to the CAN backend, in SI units.

A protocol module (ODrive CAN Simple, CANopen CiA 402 and the EPOS2's
vendor Current Mode; T-motor MIT mode or moteus later) implements
:class:`DriveProtocol`: it turns a current command into frames, describes
bringing a drive up as start-up steps (:mod:`rwp_twin.can.startup`), knows
the frames that disable a drive and the frames the host sends every tick
(SYNC, its own heartbeat), and decodes received frames into the typed
feedback events below. Everything it returns
is in SI units (rad, rad/s, A); the backend never sees revolutions, counts or
N·m-per-A conversions. Timestamps are the frames' own receive times
(``can.Message.timestamp``, seconds of the wall clock).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import can


@dataclass(frozen=True, slots=True)
class DriveStatus:
    """A drive's periodic status (ODrive: Heartbeat)."""

    node: int
    """Node id of the drive or axis."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    state: int
    """Protocol-specific state number (ODrive: axis state)."""
    state_name: str
    """Readable state, e.g. ``CLOSED_LOOP_CONTROL``."""
    enabled: bool
    """True when the drive applies the commanded current."""
    errors: int
    """Error bitmask as the drive reports it; 0 means no error."""


@dataclass(frozen=True, slots=True)
class EncoderEstimate:
    """Position and speed of an encoder as the drive estimates them."""

    node: int
    """Node id of the drive or axis."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    position: float
    """Angle [rad], unwrapped, in the drive's own direction and zero."""
    velocity: float
    """Angular speed [rad/s], in the drive's own direction."""
    auxiliary: bool = False
    """True when it comes from the drive's auxiliary encoder input (the pendulum on the
    wheel drive's node), False for the node's own (motor) encoder."""


@dataclass(frozen=True, slots=True)
class DriveErrors:
    """A drive's detailed error report (ODrive: Get_Error)."""

    node: int
    """Node id of the drive or axis."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    active_errors: int
    """Errors present now (bitmask)."""
    disarm_reason: int
    """Errors that caused the last disarm (bitmask)."""


@dataclass(frozen=True, slots=True)
class CurrentEstimate:
    """The drive's current set-point and measured current, as motor current."""

    node: int
    """Node id of the drive or axis."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    target: float
    """Current the drive is aiming for [A], in the drive's direction."""
    measured: float
    """Current the drive measures [A], in the drive's direction."""


@dataclass(frozen=True, slots=True)
class Ignored:
    """A well-formed frame that carries no feedback for us (e.g. our own command, echoed)."""

    reason: str
    """The counter it is filed under, e.g. ``host_command`` or ``remote_frame``."""


@dataclass(frozen=True, slots=True)
class NodeHeartbeat:
    """A node's liveness message (CANopen: the NMT heartbeat, 0x700 + node)."""

    node: int
    """Node id."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    state: str
    """The node's network state, e.g. ``OPERATIONAL`` or ``PRE-OPERATIONAL``."""


@dataclass(frozen=True, slots=True)
class DriveEmergency:
    """An emergency (CANopen EMCY) a node sent: an error it has just detected or cleared."""

    node: int
    """Node id."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    code: int
    """Error code (CiA 301/402; 0 = error reset)."""
    register: int
    """Error register 0x1001 at the time."""
    name: str
    """Readable name of the code, e.g. ``0x8130 heartbeat consumer timeout (Monitoring)``."""


@dataclass(frozen=True, slots=True)
class SdoAnswer:
    """A node's answer to an SDO request: acknowledged (with data) or aborted (with a code)."""

    node: int
    """Node id."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    index: int
    """Object index."""
    subindex: int
    """Object sub-index."""
    abort_code: int
    """0 when acknowledged, else the SDO abort code."""
    data: bytes = b""
    """Uploaded bytes (expedited upload), empty for a download acknowledgement."""
    upload: bool = False
    """True for the answer to an upload (read), False for a download (write)."""


@dataclass(frozen=True, slots=True)
class AccelerometerReading:
    """One sample of the pendulum's two accelerometer boards on the CAN bus
    (:mod:`rwp_twin.can.accelerometers`)."""

    node: int
    """The frame id the boards send on (they are no drive node)."""
    timestamp: float
    """Receive time of the frame [s, wall clock]."""
    readings: tuple[float, float, float, float]
    """A x, A y, B x, B y [g], each in its board's own frame."""


FeedbackEvent = (
    DriveStatus
    | EncoderEstimate
    | DriveErrors
    | CurrentEstimate
    | NodeHeartbeat
    | DriveEmergency
    | SdoAnswer
    | AccelerometerReading
)
"""Any decoded drive-to-host frame."""

Decoded = FeedbackEvent | tuple[FeedbackEvent, ...] | Ignored
"""What a decoder returns: one event, several (one PDO can carry status and feedback), or why
none."""


@dataclass
class FrameCounters:
    """Tallies of a receive path: every frame lands in exactly one of these."""

    decoded: int = 0
    """Frames decoded into a feedback event."""
    ignored: Counter[str] = field(default_factory=Counter)
    """Well-formed frames that are not feedback for us, by reason (e.g. our own commands)."""
    malformed: Counter[str] = field(default_factory=Counter)
    """Dropped frames by reason (wrong_dlc, unknown_command, non_finite, unknown_node, ...)."""

    @property
    def total(self) -> int:
        """Every frame counted."""
        return self.decoded + sum(self.ignored.values()) + sum(self.malformed.values())

    def as_dict(self) -> dict[str, object]:
        """Plain data for JSON summaries."""
        return {
            "decoded": self.decoded,
            "ignored": dict(self.ignored),
            "malformed": dict(self.malformed),
            "malformed_total": sum(self.malformed.values()),
        }


StepCheck = Callable[[FeedbackEvent], bool | str | None]
"""True: the step is done; a string: the drive refused (its answer, in words); None: not yet."""


@dataclass(frozen=True)
class StartupStep:
    """One request to a drive and how to recognise its answer."""

    name: str
    """What the step does, for messages (``enable operation``)."""
    frames: tuple[can.Message, ...]
    """Frames sent, in order, when the step begins."""
    check: StepCheck | None = None
    """Recognises the answer; None: nothing to wait for, done once sent."""
    waiting_for: str = "answer"
    """What a timeout failed to see, as in "did not <waiting_for>" (``reach closed loop``)."""


class DriveProtocol(Protocol):
    """One motor-driver protocol on a CAN bus, host side.

    ``decode`` returns :class:`Ignored` for a well-formed frame that is not
    feedback and raises
    :class:`~rwp_twin.can.errors.MalformedFrame` for a bad one; the receive pump
    counts both and never lets either reach the control loop.
    """

    name: str
    """Short protocol name as written in rig files (``odrive``, ``cia402``)."""
    synchronous: bool
    """True when the drive's feedback comes only in answer to the host's cycle frames
    (SYNC); False when the drive sends it on its own timers."""

    def decode(self, message: can.Message) -> Decoded:
        """The feedback event(s) a received frame carries, or why it carries none."""
        ...

    def connect_steps(self) -> list[StartupStep]:
        """Steps before any feedback can flow (CANopen: PDO mapping, NMT start); may be empty.

        Nothing in them may move the motor.
        """
        ...

    def startup_steps(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[StartupStep]:
        """Steps that put the drive in current (torque) mode with these limits and enable it.

        ``current_limit`` [A], ``speed_limit`` [rad/s]. The backend then waits for a
        :class:`DriveStatus` with ``enabled`` before it commands anything but zero.
        """
        ...

    def cycle_frames(self, now: float) -> list[can.Message]:
        """Frames the host sends every tick after the command (SYNC, its heartbeat when due).

        ``now`` [s] on the backend's clock.
        """
        ...

    def current_frame(self, node: int, current: float) -> can.Message:
        """The frame that commands motor current ``current`` [A] (drive direction)."""
        ...

    def as_sent(self, current: float) -> float:
        """``current`` [A] as the drive receives it (the set-point's own resolution)."""
        ...

    def shutdown_frames(self, node: int, estop: bool = False) -> list[can.Message]:
        """Frames that command zero current and disable the drive (or e-stop it)."""
        ...

    def identity_requests(self, node: int) -> list[tuple[str, can.Message, int, int]]:
        """Read-only requests ``can-check`` may send a node after listening:
        (name, frame, object index, sub-index) each; empty when the protocol has none."""
        ...

    def describe_errors(self, errors: int) -> str:
        """A readable name for an error bitmask (``WATCHDOG_TIMER_EXPIRED``), '' for 0."""
        ...
