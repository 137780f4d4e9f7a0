"""Feedback intake of the CAN backend: what the drives said, kept per node.

:class:`FeedbackIntake` takes the decoded events (:mod:`rwp_twin.can.protocol`) and
keeps the newest of each kind: both encoders' estimates (the wheel's role wins
where the pendulum is on the drive's auxiliary input), each node's status,
heartbeat time and NMT state, the ODrive error frames, every EMCY, and the
command-to-feedback round trip. It sends nothing and judges nothing: the arming
watch (:mod:`rwp_twin.can.arming`) reads it through :class:`DriveReports`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from rwp_twin.can.protocol import (
    AccelerometerReading,
    CurrentEstimate,
    DriveEmergency,
    DriveErrors,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    NodeHeartbeat,
)
from rwp_twin.can.rig import Rig
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.stats import LogHistogram

ROUND_TRIP_MATCH = 1e-5
"""Relative tolerance matching a reported torque target to a command sent (float32 rounding)."""


class DriveReports(Protocol):
    """What the arming watch reads of the feedback: the narrow face of :class:`FeedbackIntake`."""

    roles: dict[int, str]
    emergencies: list[DriveEmergency]

    def status(self, node: int) -> DriveStatus | None: ...
    def heard(self, node: int) -> float | None: ...
    def heard_from(self, node: int) -> bool: ...
    def status_text(self, node: int) -> str: ...


class FeedbackIntake:
    """The newest of everything the drives reported; see the module docstring."""

    def __init__(self, rig: Rig, describe_errors: Callable[[int], str]) -> None:
        self.rig = rig
        self._describe_errors = describe_errors
        # The wheel's role wins where the pendulum is on the drive's auxiliary input.
        self.roles = {rig.wheel.node: "wheel"}
        self.roles.setdefault(rig.pendulum.node, "pendulum")
        self._status: dict[int, DriveStatus] = {}
        self._heard: dict[int, float] = {}
        self._nmt: dict[int, str] = {}
        self._heard_any: set[int] = set()
        self._drive_errors: dict[int, DriveErrors] = {}
        self.wheel: EncoderEstimate | None = None
        self.pendulum: EncoderEstimate | None = None
        self.emergencies: list[DriveEmergency] = []
        """Every EMCY heard, oldest first."""
        self.accelerometers: AccelerometerReading | None = None
        """The boards' newest sample (a rig with ``[accelerometers]``)."""
        self._sent: deque[tuple[float, float]] = deque(maxlen=64)
        self.round_trip = LogHistogram()
        """Command-to-feedback time [s]: torque sent → the drive reporting it as its target."""

    def take(self, event: FeedbackEvent) -> None:
        """Keep what ``event`` says."""
        if isinstance(event, AccelerometerReading):  # the boards are no drive node
            self.accelerometers = event
            return
        node = event.node
        self._heard_any.add(node)
        if isinstance(event, DriveStatus | NodeHeartbeat):
            self._heard[node] = max(self._heard.get(node, -math.inf), event.timestamp)
        if isinstance(event, NodeHeartbeat):
            self._nmt[node] = event.state
        elif isinstance(event, DriveEmergency):
            self.emergencies.append(event)
        if isinstance(event, EncoderEstimate):
            pendulum = self.rig.pendulum
            on_auxiliary = pendulum.source == "auxiliary"
            if node == pendulum.node and event.auxiliary == on_auxiliary:
                self.pendulum = event
            elif node == self.rig.wheel.node and not event.auxiliary:
                self.wheel = event
        elif isinstance(event, DriveStatus):
            self._status[node] = event
        elif isinstance(event, DriveErrors):
            self._drive_errors[node] = event
        elif isinstance(event, CurrentEstimate) and node == self.rig.wheel.node:
            self._match_round_trip(event)

    def measurement(self, applied: float) -> Measurement | None:
        """Both encoders as the twin's reading (None until both reported); ``applied`` [A]."""
        wheel, pendulum = self.wheel, self.pendulum
        if wheel is None or pendulum is None:
            return None
        w, p = self.rig.wheel, self.rig.pendulum
        boards = self.accelerometers
        return Measurement(
            timestamp=min(wheel.timestamp, pendulum.timestamp),
            theta=p.sign * (pendulum.position - p.offset),
            wheel_angle=w.sign * (wheel.position - w.offset),
            current=applied,
            wheel_speed=w.sign * wheel.velocity,
            accelerometers=None if boards is None else np.array(boards.readings),
            accelerometers_at=math.nan if boards is None else boards.timestamp,
        )

    def silent(self) -> list[str]:
        """``role node N`` of each encoder (and ``accelerometers frame 0x…`` of the boards)
        that has not reported yet."""
        silent = [
            f"{role} node {node}"
            for node, role in self.roles.items()
            if (self.wheel if role == "wheel" else self.pendulum) is None
        ]
        boards = self.rig.accelerometers
        if boards is not None and self.accelerometers is None:
            silent.append(f"accelerometers frame 0x{boards.frame_id:X}")
        return silent

    def sent(self, at: float, current: float) -> None:
        """A non-zero current [A, twin direction, as the drive receives it] sent at ``at`` [s]."""
        self._sent.append((at, current))

    def _match_round_trip(self, event: CurrentEstimate) -> None:
        target = self.rig.wheel.sign * event.target
        for index, (sent_at, current) in enumerate(self._sent):
            if abs(target - current) <= ROUND_TRIP_MATCH * abs(current):
                self.round_trip.add(max(event.timestamp - sent_at, 0.0))
                for _ in range(index + 1):
                    self._sent.popleft()
                return

    # --- DriveReports -----------------------------------------------------------------

    def status(self, node: int) -> DriveStatus | None:
        """The newest status of ``node``."""
        return self._status.get(node)

    def heard(self, node: int) -> float | None:
        """Frame time [s] of the newest heartbeat or status of ``node``."""
        return self._heard.get(node)

    def heard_from(self, node: int) -> bool:
        """Whether ``node`` has said anything at all."""
        return node in self._heard_any

    def status_text(self, node: int) -> str:
        """``state X, errors`` or what little is known of ``node``."""
        status = self._status.get(node)
        if status is None:
            nmt = self._nmt.get(node)
            return f"NMT {nmt}, no status heard" if nmt else "no heartbeat heard"
        errors = self._describe_errors(status.errors) or "no errors"
        return f"state {status.state_name}, {errors}"

    def drive_dict(self, node: int) -> dict[str, Any]:
        """NMT state, state, errors of ``node`` as plain data."""
        status = self._status.get(node)
        errors = self._drive_errors.get(node)
        return {
            "nmt": self._nmt.get(node),
            "state": status.state_name if status else None,
            "errors": self._describe_errors(status.errors) if status else None,
            "active_errors": errors.active_errors if errors else None,
            "disarm_reason": errors.disarm_reason if errors else None,
        }
