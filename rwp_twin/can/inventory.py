"""Listen to a bus and list what is on it, without moving anything.

Used by ``rwp-twin can-check``: which nodes talk, in which state, with which
errors, at which message rates, and whether that matches the rig file. The
listening sends nothing; afterwards a protocol may ask each node heard who it
is (CANopen: SDO reads of the identity object 0x1018 and the statusword
0x6041, which change nothing in the drive).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from rwp_twin.can.accelerometers import AccelerometerCodec
from rwp_twin.can.errors import CanBusError
from rwp_twin.can.protocol import (
    AccelerometerReading,
    CurrentEstimate,
    DriveEmergency,
    DriveErrors,
    DriveProtocol,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    NodeHeartbeat,
    SdoAnswer,
)
from rwp_twin.can.registry import NODE_IDS, protocol_for
from rwp_twin.can.rig import Rig, family
from rwp_twin.can.transport import ReceivePump, send_frame
from rwp_twin.params import Accelerometers

_KINDS: dict[type, str] = {
    DriveStatus: "heartbeat",
    EncoderEstimate: "encoder",
    DriveErrors: "errors",
    CurrentEstimate: "torques",
    NodeHeartbeat: "heartbeat",
    DriveEmergency: "emcy",
    SdoAnswer: "sdo",
    AccelerometerReading: "samples",
}

RATE_TOLERANCE = 0.9
"""A cyclic message arriving at less than this fraction of its configured rate is a problem."""


@dataclass
class NodeReport:
    """Everything heard from one node."""

    node: int
    counts: Counter[str] = field(default_factory=Counter)
    first: dict[str, float] = field(default_factory=dict)
    last: dict[str, float] = field(default_factory=dict)
    status: DriveStatus | None = None
    encoder: EncoderEstimate | None = None
    errors: DriveErrors | None = None
    nmt: str | None = None
    """The node's last NMT state (CANopen heartbeat)."""
    emergencies: list[DriveEmergency] = field(default_factory=list)
    """Every EMCY heard from the node, oldest first."""
    identity: dict[str, int] | None = None
    """Identity object 0x1018 (vendor_id, product_code, revision, serial), if read."""
    answers: dict[str, int] = field(default_factory=dict)
    """Objects read after listening, by name (e.g. ``statusword``), as the node answered."""
    readings: tuple[float, ...] | None = None
    """The accelerometer boards' last sample (A x, A y, B x, B y) [g] (their report only)."""

    def add(self, event: FeedbackEvent) -> None:
        kind = _KINDS[type(event)]
        self.counts[kind] += 1
        self.first.setdefault(kind, event.timestamp)
        self.last[kind] = event.timestamp
        if isinstance(event, DriveStatus):
            self.status = event
        elif isinstance(event, EncoderEstimate):
            self.encoder = event
        elif isinstance(event, DriveErrors):
            self.errors = event
        elif isinstance(event, NodeHeartbeat):
            self.nmt = event.state
        elif isinstance(event, DriveEmergency):
            self.emergencies.append(event)
        elif isinstance(event, AccelerometerReading):
            self.readings = event.readings

    def rate(self, kind: str, duration: float) -> float:
        """Messages per second [Hz]: from first to last arrival, or count/duration for one."""
        count = self.counts[kind]
        span = self.last.get(kind, 0.0) - self.first.get(kind, 0.0)
        if count >= 3 and span > 0:
            return (count - 1) / span
        return count / duration


@dataclass
class Inventory:
    """The result of listening to a bus."""

    duration: float
    nodes: dict[int, NodeReport]
    counters: dict[str, Any]
    bus_error: str | None
    problems: list[str]
    accelerometers: NodeReport | None = None
    """What the pendulum's accelerometer boards sent (a rig with ``[accelerometers]``)."""

    def as_dict(self, protocol: DriveProtocol) -> dict[str, Any]:
        """Plain data for ``--json``."""
        boards = self.accelerometers
        return {
            "accelerometers": None if boards is None else {
                "frame_id": boards.node,
                "rate_hz": boards.rate("samples", self.duration),
                "readings_g": list(boards.readings) if boards.readings else None,
            },
            "duration": self.duration,
            "bus_error": self.bus_error,
            "frames": self.counters,
            "problems": self.problems,
            "nodes": {
                str(n): _node_dict(r, self.duration, protocol)
                for n, r in sorted(self.nodes.items())
            },
        }


def _node_dict(report: NodeReport, duration: float, protocol: DriveProtocol) -> dict[str, Any]:
    status, encoder = report.status, report.encoder
    return {
        "rates_hz": {k: report.rate(k, duration) for k in report.counts},
        "nmt": report.nmt,
        "emergencies": [{"code": e.code, "name": e.name} for e in report.emergencies],
        "identity": report.identity,
        "answers": dict(report.answers),
        "state": status.state_name if status else None,
        "errors": protocol.describe_errors(status.errors) if status else None,
        "position_rad": encoder.position if encoder else None,
        "velocity_rad_s": encoder.velocity if encoder else None,
    }


def listen(
    bus: can.BusABC,
    protocol: DriveProtocol,
    duration: float,
    *,
    timestamps: str = "frame",
    clock: Callable[[], float] = time.monotonic,
    boards: AccelerometerCodec | None = None,
) -> tuple[dict[int, NodeReport], ReceivePump]:
    """Drain ``bus`` for ``duration`` [s] and group what was heard by node; sends nothing.
    ``boards``: the accelerometer frame is theirs, and its samples go under their frame id
    (``boards.frame_id``), apart from the drives' node ids."""
    decode = protocol.decode if boards is None else boards.decoder(protocol.decode)
    pump = ReceivePump(bus, decode, timestamps=timestamps, clock=clock)
    nodes: dict[int, NodeReport] = {}
    end = clock() + duration
    while clock() < end and pump.bus_error is None:
        for event in pump.drain():
            key = -1 if isinstance(event, AccelerometerReading) else event.node
            nodes.setdefault(key, NodeReport(event.node)).add(event)
        time.sleep(0.001)
    return nodes, pump


def check_rig(rig: Rig, duration: float, bus: can.BusABC) -> Inventory:
    """Listen on ``bus`` as ``rig`` describes it and list what does not match the rig file."""
    protocol = protocol_for(rig, nodes=NODE_IDS[rig.protocol])
    frame = rig.accelerometers
    codec = None if frame is None else AccelerometerCodec(frame.frame_id, frame.extended)
    nodes, pump = listen(bus, protocol, duration, timestamps=rig.bus.timestamps, boards=codec)
    boards = nodes.pop(-1, None)
    foreign = pump.counters.ignored.get("host_command", 0)
    if pump.bus_error is None:
        _ask(bus, protocol, pump, nodes)
    problems = _problems(rig, nodes, duration, protocol)
    problems += _board_problems(rig, boards, duration)
    if foreign:
        problems.append(f"{foreign} host commands seen: another controller is talking on this bus")
    if pump.bus_error:
        problems.append(pump.bus_error)
    return Inventory(duration, nodes, pump.counters.as_dict(), pump.bus_error, problems, boards)


ANSWER_TIMEOUT = 0.2
"""Longest wait for a node's answer to one identity request [s]."""


def _ask(bus: can.BusABC, protocol: DriveProtocol, pump: ReceivePump, nodes: dict) -> None:
    """Send each node heard the protocol's identity requests, one at a time; file the answers."""
    for node, report in sorted(nodes.items()):
        for name, frame, index, subindex in protocol.identity_requests(node):
            try:
                send_frame(bus, frame)
            except CanBusError as exc:
                pump.bus_error = str(exc)
                return
            end = time.monotonic() + ANSWER_TIMEOUT
            answered = False
            while not answered and time.monotonic() < end:
                for event in pump.drain():
                    if not isinstance(event, SdoAnswer):
                        nodes.setdefault(event.node, NodeReport(event.node)).add(event)
                    elif (event.node, event.index, event.subindex) == (node, index, subindex):
                        answered = True
                        if not event.abort_code:
                            value = int.from_bytes(event.data, "little")
                            if index == 0x1018:
                                report.identity = {**(report.identity or {}), name: value}
                            else:
                                report.answers[name] = value
                time.sleep(0.001)


def _problems(
    rig: Rig, nodes: dict[int, NodeReport], duration: float, protocol: DriveProtocol
) -> list[str]:
    problems = []
    expected = {"heartbeat": rig.messages.heartbeat, "encoder": rig.messages.encoder}
    if family(rig.protocol) == "canopen":
        # A CANopen node sends PDOs only in OPERATIONAL (and on SYNC): none without a master.
        expected.pop("encoder")
    for role, node in dict.fromkeys((("wheel", rig.wheel.node), ("pendulum", rig.pendulum.node))):
        report = nodes.get(node)
        if report is None:
            problems.append(f"{role} node {node}: nothing heard")
            continue
        if report.status and report.status.errors:
            names = protocol.describe_errors(report.status.errors)
            problems.append(f"{role} node {node}: reports errors {names}")
        active = [e for e in report.emergencies if e.code != 0]
        if report.emergencies and report.emergencies[-1].code != 0:
            problems.append(f"{role} node {node}: emergency {active[-1].name}")
        for kind, period in expected.items():
            # Too short a listen cannot judge a slow message.
            if period <= 0 or duration < 3 * period:
                continue
            rate, wanted = report.rate(kind, duration), 1.0 / period
            if rate < RATE_TOLERANCE * wanted:
                problems.append(
                    f"{role} node {node}: {kind} at {rate:.1f} Hz, rig file expects {wanted:.1f} Hz"
                )
    return problems


def _board_problems(rig: Rig, boards: NodeReport | None, duration: float) -> list[str]:
    """The accelerometer frame missing or slower than the boards' rate (the parameters')."""
    frame = rig.accelerometers
    if frame is None:
        return []
    where = f"accelerometers frame 0x{frame.frame_id:X}"
    if boards is None:
        return [f"{where}: nothing heard"]
    wanted = (rig.params.accelerometers or Accelerometers()).rate
    if duration < 3.0 / wanted:
        return []
    rate = boards.rate("samples", duration)
    if rate < RATE_TOLERANCE * wanted:
        return [f"{where}: samples at {rate:.1f} Hz, the boards' rate is {wanted:.1f} Hz"]
    return []
