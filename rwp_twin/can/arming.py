"""The start-up and arming watch of the CAN backend: set-up steps, arming, the armed drive.

:class:`ArmingWatch` owns the backend's state (disarmed → arming → enabled), the
protocol's connect steps (run once, before feedback can flow) and, on each arming,
its start-up steps (:mod:`rwp_twin.can.startup`). It reads the feedback only through
:class:`~rwp_twin.can.feedback.DriveReports` and acts only through :class:`Link`
(send a frame, fail, log), so what counts as a fault is decided here and what a
fault does (zero torque, the controlled disable, DriveFaultError) stays the
backend's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NoReturn, Protocol

import can

from rwp_twin.can.feedback import DriveReports
from rwp_twin.can.protocol import DriveProtocol, FeedbackEvent
from rwp_twin.can.rig import Rig
from rwp_twin.can.startup import StartupFailure, StartupSequence

DISARMED, ARMING, ENABLED = "disarmed", "arming", "enabled"
"""Backend states: drive idle, waiting for closed loop, current flowing."""


class Link(Protocol):
    """What the watch may do to the bus and the backend."""

    def send(self, frame: can.Message) -> None: ...
    def fail(self, reason: str) -> NoReturn: ...
    def log(self, what: str) -> None: ...


class ArmingWatch:
    """The connect steps, the start-up steps and the watch over an armed drive."""

    def __init__(
        self, rig: Rig, protocol: DriveProtocol, reports: DriveReports, link: Link
    ) -> None:
        self.rig, self.protocol, self.reports, self.link = rig, protocol, reports, link
        self.state = DISARMED
        self.connect = StartupSequence(protocol.connect_steps(), rig.safety.startup_timeout)
        self.sequence: StartupSequence | None = None
        self.arm_time = math.inf
        """When the start-up frames went out [s] (inf until then)."""
        self.startup_pending = False
        """Armed, start-up frames not sent yet (they go with the next current frame)."""

    # --- feedback -------------------------------------------------------------------

    def take(self, event: FeedbackEvent) -> None:
        """Hand ``event`` to the sequence waiting on answers."""
        if not self.connect.done:
            self.connect.take(event)
        elif self.sequence is not None and self.state == ARMING:
            self.sequence.take(event)

    # --- connecting -----------------------------------------------------------------

    def step_connect(self, now: float) -> None:
        """Send the connect steps due; retry, fail or log as they are answered."""
        connect = self.connect
        if connect.done:
            return
        for frame in connect.frames(now):
            self.link.send(frame)
        failure = connect.expire(now)
        if failure is not None and failure.timed_out and self._connect_may_retry():
            connect.retry(counted=self.reports.heard_from(self.rig.wheel.node))
            for frame in connect.frames(now):
                self.link.send(frame)
        elif failure is not None:
            self.link.fail(self.failure_text("setting up", failure))
        elif connect.done:
            steps = connect.completed
            self.link.log(
                f"connected: {len(steps)} set-up steps answered" if steps else "connected"
            )

    def _connect_may_retry(self) -> bool:
        """Before a drive has said anything it may still be booting (or ``rwp-twin emulate``
        starting): the set-up waits for it, bounded by the backend's wait for feedback.
        After that, one lost answer per step is tolerated (SDO writes repeat harmlessly)."""
        if not self.reports.heard_from(self.rig.wheel.node):
            return True
        return self.connect.retries < len(self.connect.completed) + 1

    def failure_text(self, phase: str, failure: StartupFailure) -> str:
        """One line: which step was refused or unanswered, and the drive's state."""
        node = self.rig.wheel.node
        if failure.timed_out:
            return (
                f"wheel drive (node {node}) did not {failure.step.waiting_for} within "
                f"{self.rig.safety.startup_timeout:g} s ({self.reports.status_text(node)})"
            )
        step = failure.step.name
        return f"{phase} the wheel drive (node {node}): step '{step}': {failure.answer}"

    # --- arming ---------------------------------------------------------------------

    def arm(self) -> None:
        """Arming requested: the start-up frames go out with the next current frame."""
        self.state = ARMING
        self.startup_pending = True
        self.arm_time = math.inf

    def start_up(self, now: float) -> Sequence[can.Message]:
        """The first start-up frames, at ``now`` [s]."""
        wheel = self.rig.wheel
        self.startup_pending = False
        self.arm_time = now
        self.sequence = StartupSequence(
            self.protocol.startup_steps(wheel.node, wheel.current_limit, wheel.speed_limit),
            self.rig.safety.startup_timeout,
        )
        return self.sequence.frames(now)

    def startup_frames(self, now: float) -> Sequence[can.Message]:
        """Start-up frames due at ``now`` [s] while arming."""
        assert self.sequence is not None
        return self.sequence.frames(now)

    def watch(self, now: float) -> None:
        """Every poll: enable when the start-up is answered, or fail on what is unsafe."""
        if self.state == ARMING:
            self._watch_arming(now)
        elif self.state == ENABLED:
            self._watch_enabled(now)

    def _watch_arming(self, now: float) -> None:
        node = self.rig.wheel.node
        sequence = self.sequence
        if self.startup_pending or sequence is None:
            return
        self._fail_on_emergency(self.arm_time)
        status = self.reports.status(node)
        if status is not None and status.timestamp < self.arm_time:
            status = None  # errors in a status from before the start-up are old news: wait on
        if sequence.done and status is not None and status.enabled and not status.errors:
            self.state = ENABLED
            self.link.log(f"enabled: node {node} reports {status.state_name}")
            return
        failure = sequence.expire(now)
        if failure is not None:
            self.link.fail(self.failure_text("arming", failure))

    def _fail_on_emergency(self, since: float) -> None:
        roles = self.reports.roles
        for emcy in reversed(self.reports.emergencies):
            if emcy.timestamp < since:
                break
            if emcy.code != 0 and emcy.node in roles:
                role = roles[emcy.node]
                self.link.fail(f"{role} node {emcy.node} sent an emergency: {emcy.name}")

    def _watch_enabled(self, now: float) -> None:
        self._fail_on_emergency(self.arm_time)
        reports = self.reports
        for node, role in reports.roles.items():
            heard = reports.heard(node)
            status = reports.status(node)
            if self.rig.messages.heartbeat <= 0:
                pass  # a rig without heartbeats: the supervisor's stale check watches it
            elif heard is None:
                self.link.fail(f"no heartbeat from the {role} node {node} at all")
            elif now - heard > self.rig.safety.heartbeat_timeout:
                age = 1e3 * (now - heard)
                self.link.fail(f"no heartbeat from the {role} node {node} for {age:.0f} ms")
            if status is not None and status.errors:
                self.link.fail(f"{role} node {node} reports {reports.status_text(node)}")
        wheel = reports.status(self.rig.wheel.node)
        if wheel is not None and not wheel.enabled:
            self.link.fail(
                f"wheel drive (node {wheel.node}) left closed loop: now {wheel.state_name}"
            )
