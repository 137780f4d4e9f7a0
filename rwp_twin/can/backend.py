"""The CAN rig behind the loop's Backend interface (:mod:`rwp_twin.runtime.backend`).

Per tick the loop calls :meth:`CanBackend.poll` (drain the bus, watch the
drives), :meth:`CanBackend.latest` (the newest reading) and, through the
supervisor, :meth:`CanBackend.apply_current` (one torque frame). The drive
protocol is pluggable (:class:`~rwp_twin.can.protocol.DriveProtocol`); signs
and offsets of both encoders come from the rig file.

Before any feedback can flow, the protocol's connect steps run (CANopen:
PDO mapping and NMT start; ODrive: none) from :meth:`poll`. Arming is not
blocking: after :meth:`arm` the next :meth:`apply_current` begins the
protocol's start-up steps (:mod:`rwp_twin.can.startup`), each sent once its
predecessor is answered, and every tick a zero-torque frame (feeding the
drive's watchdog) until the drive reports it is enabled; only then does the
commanded current flow. After the command, every tick, go the protocol's
cycle frames (CANopen: SYNC and the host's heartbeat). A start-up step
refused or unanswered within ``startup_timeout``, a drive that leaves its
enabled state or reports an error or an emergency while armed, a node whose
heartbeat stops, or a failing bus is a fault: the backend sends zero torque
and its controlled disable (IDLE or Estop; shutdown or quick stop) at once,
latches the reason in :attr:`CanBackend.fault` and raises
:class:`DriveFaultError` (a one-line :class:`~rwp_twin.can.errors.CanBusError`)
from that one call; the loop records it and stops. Staleness of the encoder
feedback is the supervisor's check, on ``Measurement.timestamp`` = the older
of the two encoders' frame times.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from rwp_twin.can.errors import CanBusError
from rwp_twin.can.protocol import (
    CurrentEstimate,
    DriveEmergency,
    DriveErrors,
    DriveProtocol,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    NodeHeartbeat,
)
from rwp_twin.can.registry import protocol_for
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.startup import StartupFailure, StartupSequence
from rwp_twin.can.transport import ReceivePump, close_bus, open_bus, send_frame
from rwp_twin.params import Params
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.stats import LogHistogram

DISARMED, ARMING, ENABLED = "disarmed", "arming", "enabled"
"""Backend states: drive idle, waiting for closed loop, current flowing."""

ROUND_TRIP_MATCH = 1e-5
"""Relative tolerance matching a reported torque target to a command sent (float32 rounding)."""


RESYNC_AFTER = 0.01
"""After a pause of the loop this long [s] (no cycle frames sent), the next poll first
waits for a reading newer than the pause (see :meth:`CanBackend._resync`)."""
RESYNC_WAIT = 0.003
"""Longest wait for the reading a re-synchronisation brings [s]."""


class DriveFaultError(CanBusError):
    """The rig is unsafe to drive: the drive was already told zero torque and IDLE."""


class CanBackend:
    """A rig on a CAN bus as a loop Backend; see the module docstring."""

    name = "can"

    def __init__(
        self,
        rig: Rig,
        *,
        bus: can.BusABC | None = None,
        protocol: DriveProtocol | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        wait: bool = True,
    ) -> None:
        self.rig = rig
        self.protocol = protocol or protocol_for(rig)
        self._owns_bus = bus is None
        self.bus = bus if bus is not None else open_bus(rig.bus)
        self.clock = clock
        self.pump = ReceivePump(
            self.bus,
            self.protocol.decode,
            timestamps=rig.bus.timestamps,
            clock=clock,
            wall_clock=wall_clock,
        )
        self.state = DISARMED
        self.fault: str | None = None
        """The reason of the last fault, one line; None if none happened."""
        self.events: list[tuple[float, str]] = []
        """(time [s], what happened) for arming, enabling, faults and exits."""
        # The wheel's role wins where the pendulum is on the drive's auxiliary input.
        self._roles = {rig.wheel.node: "wheel"}
        self._roles.setdefault(rig.pendulum.node, "pendulum")
        self._status: dict[int, DriveStatus] = {}
        self._heard: dict[int, float] = {}
        self._nmt: dict[int, str] = {}
        self.emergencies: list[DriveEmergency] = []
        """Every EMCY heard, oldest first."""
        self._connect = StartupSequence(self.protocol.connect_steps(), rig.safety.startup_timeout)
        self._sequence: StartupSequence | None = None
        self._last_cycle = math.inf
        self._heard_any: set[int] = set()
        self._drive_errors: dict[int, DriveErrors] = {}
        self._wheel: EncoderEstimate | None = None
        self._pendulum: EncoderEstimate | None = None
        self._latest: Measurement | None = None
        self._applied = 0.0
        self._arm_time = math.inf
        self._startup_pending = False
        self._bus_failed = False
        self._sent: deque[tuple[float, float]] = deque(maxlen=64)
        self.round_trip = LogHistogram()
        """Command-to-feedback time [s]: torque sent → the drive reporting it as its target."""
        self.feedback_age = LogHistogram()
        """Age of the newest reading at each poll [s] (now − its frame time)."""
        self.late_polls = 0
        """Polls whose reading is older than one encoder period plus the time since the last poll:
        at least one encoder frame that should have arrived had not."""
        self._last_poll: float | None = None
        if wait:
            self.wait_for_feedback(rig.safety.startup_timeout)

    def wait_for_feedback(self, timeout: float) -> Measurement:
        """Block until both encoders have reported (before the loop starts); CanBusError if not.

        Sends nothing. On failure the bus is released and the message says which
        node stayed silent.
        """
        deadline = self.clock() + timeout
        try:
            while self.clock() < deadline:
                self.poll(self.clock())
                if self._latest is not None:
                    return self._latest
                if self._connect.done:
                    self._send_cycle()
                time.sleep(0.002)
        except CanBusError:
            if self._owns_bus:
                close_bus(self.bus)
            raise
        silent = [
            f"{role} node {node}"
            for node, role in self._roles.items()
            if (self._wheel if role == "wheel" else self._pendulum) is None
        ]
        if self._owns_bus:
            close_bus(self.bus)
        raise CanBusError(
            f"no encoder estimates from the {' or the '.join(silent)} within {timeout:g} s "
            f"on {self.rig.bus.describe()} (is the drive, or `rwp-twin emulate`, running?)"
        )

    def warm_up(self, dt: float) -> None:
        """Just before the loop's first tick: bring the reading up to date (see _resync)."""
        self._resync(10 * dt)

    def _resync(self, wait: float) -> None:
        """Send the cycle frames and wait at most ``wait`` [s] for a reading newer than now.

        A SYNC-driven drive sends no feedback while the loop does not tick (between
        :meth:`wait_for_feedback` and the first tick, or after a stall): the tick after
        such a pause would act on (and refuse to arm with) a reading as old as the pause.
        A streaming drive keeps sending while the host stalls, so its fresh frames are
        already waiting and this returns at once; but where host and drive stall together
        (the emulated rigs: two processes in one VM whose CPUs the hypervisor takes away)
        its next frame comes just after the pause. A drive that sends nothing within
        ``wait`` leaves the reading old, and the supervisor's stale check trips on it.
        """
        start = self.clock()
        self._send_cycle()
        for _ in range(20):  # counted, not timed: a test's clock may stand still
            time.sleep(wait / 20)
            for event in self.pump.drain():
                self._take(event)
            if self._wheel is not None and self._pendulum is not None:
                self._latest = self._measurement(self._wheel, self._pendulum)
                if self._latest.timestamp >= start:
                    return

    def safety_overrides(self) -> dict[str, float]:
        """Supervisor limits this rig implies: stale limit, current clamp, wheel speed."""
        return {
            "stale_limit": self.rig.safety.stale_limit,
            "max_current": min(self.rig.wheel.current_limit, self.rig.params.motor.max_current),
            "wheel_speed_limit": self.rig.wheel.speed_limit,
        }

    # --- the Backend interface ------------------------------------------------------

    def poll(self, now: float) -> None:
        """Drain the bus, update the reading, watch the drives; may raise DriveFaultError once."""
        if now - self._last_cycle > RESYNC_AFTER:
            self._resync(RESYNC_WAIT)
        events = self.pump.drain()
        for event in events:
            self._take(event)
        if self.pump.bus_error and not self._bus_failed:
            self._bus_failed = True
            self._fail(self.pump.bus_error)
        self._step_connect(now)
        wheel, pendulum = self._wheel, self._pendulum
        if events and wheel is not None and pendulum is not None:
            self._latest = self._measurement(wheel, pendulum)
        self._record_age(now)
        if self.state == ARMING:
            self._watch_arming(now)
        elif self.state == ENABLED:
            self._watch_enabled(now)

    def latest(self) -> Measurement | None:
        """The newest reading (None until both encoders have reported)."""
        return self._latest

    def apply_current(self, current: float) -> None:
        """Send one torque frame: ``current`` [A] once enabled, zero while arming, none idle."""
        if self._bus_failed:
            self._applied = 0.0
            return
        if self.state == DISARMED:
            self._applied = 0.0
            self._send_cycle()
            return
        if self.state == ARMING:
            if self._startup_pending:
                self._send_startup()
                self._send_cycle()
                return
            assert self._sequence is not None
            for frame in self._sequence.frames(self.clock()):
                self._send(frame)
            current = 0.0
        limit = self.rig.wheel.current_limit
        current = max(-limit, min(limit, current))
        frame = self.protocol.current_frame(self.rig.wheel.node, self.rig.wheel.sign * current)
        self._send(frame)
        self._applied = current
        if current != 0.0:
            sent = self.rig.wheel.sign * self.protocol.as_sent(self.rig.wheel.sign * current)
            self._sent.append((self.clock(), sent))
        self._send_cycle()

    def arm(self) -> None:
        """Start arming: the start-up frames go out with the next :meth:`apply_current`.

        Deferring them to the end of the tick means no slow first tick (a
        compile, a collection) can starve the drive's watchdog between the
        closed-loop request and the first torque frame.
        """
        if self._bus_failed:
            raise CanBusError(f"cannot arm: {self.fault}")
        if not self._connect.done:
            raise CanBusError(
                f"cannot arm: the drives are still being set up "
                f"({self._connect.current.name if self._connect.current else 'connecting'})"
            )
        self.state = ARMING
        self.fault = None
        self._startup_pending = True
        self._arm_time = math.inf
        self._log("arming requested")
        if self.rig.drive_watchdog_off:  # the CLI said so before the loop; the record says so too
            self._log("armed with no drive-side watchdog: a killed loop leaves the last current")

    def _send_startup(self) -> None:
        wheel = self.rig.wheel
        self._startup_pending = False
        self._arm_time = self.clock()
        self._sequence = StartupSequence(
            self.protocol.startup_steps(wheel.node, wheel.current_limit, wheel.speed_limit),
            self.rig.safety.startup_timeout,
        )
        for frame in self._sequence.frames(self._arm_time):
            self._send(frame)
        self._applied = 0.0
        self._log("arming: start-up frames sent")

    def disarm(self) -> None:
        """Zero torque, then IDLE (or Estop, per the rig file); safe to call in any state."""
        was = self.state
        self.state = DISARMED
        self._applied = 0.0
        self._shutdown_frames()
        if was != DISARMED:
            self._log(f"disarmed from {was}")

    def close(self) -> None:
        """Leave the drive safe and release the bus."""
        try:
            self.disarm()
        finally:
            self._log("closed")
            if self._owns_bus:
                close_bus(self.bus)

    def describe(self) -> dict[str, Any]:
        """Rig, bus, state, frame counters, round-trip figures and faults as plain data."""
        return {
            "backend": self.name,
            "rig": self.rig.name,
            "rig_file": str(self.rig.path),
            "protocol": self.protocol.name,
            "bus": self.rig.bus.describe(),
            "nodes": {str(n): role for n, role in self._roles.items()},
            "state": self.state,
            "fault": self.fault,
            "frames": self.pump.counters.as_dict(),
            "round_trip_us": {"samples": self.round_trip.count, **self.round_trip.summary_us()},
            "feedback_age_us": {"polls": self.feedback_age.count, **self.feedback_age.summary_us()},
            "late_polls": self.late_polls,
            "drives": {str(n): self._drive_dict(n) for n in self._roles},
            "emergencies": [
                {"node": e.node, "time": e.timestamp, "code": e.code, "name": e.name}
                for e in self.emergencies
            ],
            "events": [{"time": t, "what": what} for t, what in self.events],
        }

    # --- internals ------------------------------------------------------------------

    def _take(self, event: FeedbackEvent) -> None:
        node = event.node
        self._heard_any.add(node)
        if not self._connect.done:
            self._connect.take(event)
        elif self._sequence is not None and self.state == ARMING:
            self._sequence.take(event)
        if isinstance(event, DriveStatus | NodeHeartbeat):
            self._heard[node] = max(self._heard.get(node, -math.inf), event.timestamp)
        if isinstance(event, NodeHeartbeat):
            self._nmt[node] = event.state
        elif isinstance(event, DriveEmergency):
            self.emergencies.append(event)
            self._log(f"EMCY from node {node}: {event.name}")
        if isinstance(event, EncoderEstimate):
            pendulum = self.rig.pendulum
            on_auxiliary = pendulum.source == "auxiliary"
            if node == pendulum.node and event.auxiliary == on_auxiliary:
                self._pendulum = event
            elif node == self.rig.wheel.node and not event.auxiliary:
                self._wheel = event
        elif isinstance(event, DriveStatus):
            self._status[node] = event
        elif isinstance(event, DriveErrors):
            self._drive_errors[node] = event
        elif isinstance(event, CurrentEstimate) and node == self.rig.wheel.node:
            self._match_round_trip(event)

    def _record_age(self, now: float) -> None:
        last, self._last_poll = self._last_poll, now
        if self._latest is None or last is None:
            return
        age = now - self._latest.timestamp
        self.feedback_age.add(max(age, 0.0))
        if age > self.rig.messages.encoder + (now - last):
            self.late_polls += 1

    def _measurement(self, wheel: EncoderEstimate, pendulum: EncoderEstimate) -> Measurement:
        w, p = self.rig.wheel, self.rig.pendulum
        return Measurement(
            timestamp=min(wheel.timestamp, pendulum.timestamp),
            theta=p.sign * (pendulum.position - p.offset),
            wheel_angle=w.sign * (wheel.position - w.offset),
            current=self._applied,
            wheel_speed=w.sign * wheel.velocity,
        )

    def _match_round_trip(self, event: CurrentEstimate) -> None:
        target = self.rig.wheel.sign * event.target
        for index, (sent_at, current) in enumerate(self._sent):
            if abs(target - current) <= ROUND_TRIP_MATCH * abs(current):
                self.round_trip.add(max(event.timestamp - sent_at, 0.0))
                for _ in range(index + 1):
                    self._sent.popleft()
                return

    def _heard_since_arming(self, node: int) -> DriveStatus | None:
        status = self._status.get(node)
        return status if status is not None and status.timestamp >= self._arm_time else None

    def _step_connect(self, now: float) -> None:
        if self._connect.done:
            return
        if self._bus_failed:
            return
        for frame in self._connect.frames(now):
            self._send(frame)
        failure = self._connect.expire(now)
        if failure is not None and failure.timed_out and self._connect_may_retry():
            self._connect.retry(counted=self.rig.wheel.node in self._heard_any)
            for frame in self._connect.frames(now):
                self._send(frame)
        elif failure is not None:
            self._fail(self._failure_text("setting up", failure))
        elif self._connect.done:
            steps = self._connect.completed
            self._log(f"connected: {len(steps)} set-up steps answered" if steps else "connected")

    def _connect_may_retry(self) -> bool:
        """Before a drive has said anything it may still be booting (or ``rwp-twin emulate``
        starting): the set-up waits for it, bounded by :meth:`wait_for_feedback`'s timeout.
        After that, one lost answer per step is tolerated (SDO writes repeat harmlessly)."""
        if self.rig.wheel.node not in self._heard_any:
            return True
        return self._connect.retries < len(self._connect.completed) + 1

    def _failure_text(self, phase: str, failure: StartupFailure) -> str:
        node = self.rig.wheel.node
        if failure.timed_out:
            return (
                f"wheel drive (node {node}) did not {failure.step.waiting_for} within "
                f"{self.rig.safety.startup_timeout:g} s ({self._status_text(node)})"
            )
        step = failure.step.name
        return f"{phase} the wheel drive (node {node}): step '{step}': {failure.answer}"

    def _watch_arming(self, now: float) -> None:
        node = self.rig.wheel.node
        sequence = self._sequence
        if self._startup_pending or sequence is None:
            return
        self._fail_on_emergency(self._arm_time)
        status = self._heard_since_arming(node)
        # Errors in a heartbeat sent before the start-up cleared them are old news: wait on.
        if sequence.done and status is not None and status.enabled and not status.errors:
            self.state = ENABLED
            self._log(f"enabled: node {node} reports {status.state_name}")
            return
        failure = sequence.expire(now)
        if failure is not None:
            self._fail(self._failure_text("arming", failure))

    def _fail_on_emergency(self, since: float) -> None:
        for emcy in reversed(self.emergencies):
            if emcy.timestamp < since:
                break
            if emcy.code != 0 and emcy.node in self._roles:
                role = self._roles[emcy.node]
                self._fail(f"{role} node {emcy.node} sent an emergency: {emcy.name}")

    def _watch_enabled(self, now: float) -> None:
        self._fail_on_emergency(self._arm_time)
        for node, role in self._roles.items():
            heard = self._heard.get(node)
            status = self._status.get(node)
            if self.rig.messages.heartbeat <= 0:
                pass  # a rig without heartbeats: the supervisor's stale check watches it
            elif heard is None:
                self._fail(f"no heartbeat from the {role} node {node} at all")
            elif now - heard > self.rig.safety.heartbeat_timeout:
                age = 1e3 * (now - heard)
                self._fail(f"no heartbeat from the {role} node {node} for {age:.0f} ms")
            if status is not None and status.errors:
                self._fail(f"{role} node {node} reports {self._status_text(node)}")
        wheel = self._status.get(self.rig.wheel.node)
        if wheel is not None and not wheel.enabled:
            self._fail(f"wheel drive (node {wheel.node}) left closed loop: now {wheel.state_name}")

    def _status_text(self, node: int) -> str:
        status = self._status.get(node)
        if status is None:
            nmt = self._nmt.get(node)
            return f"NMT {nmt}, no status heard" if nmt else "no heartbeat heard"
        errors = self.protocol.describe_errors(status.errors) or "no errors"
        return f"state {status.state_name}, {errors}"

    def _fail(self, reason: str) -> None:
        self.fault = reason
        self.state = DISARMED
        self._applied = 0.0
        self._log(f"fault: {reason}")
        self._shutdown_frames()
        raise DriveFaultError(reason)

    def _send_cycle(self) -> None:
        if self._bus_failed or not self._connect.done:
            return
        self._last_cycle = self.clock()
        for frame in self.protocol.cycle_frames(self.clock()):
            self._send(frame)

    def _shutdown_frames(self) -> None:
        estop = self.rig.safety.shutdown in ("estop", "quick_stop")
        for frame in self.protocol.shutdown_frames(self.rig.wheel.node, estop=estop):
            try:
                send_frame(self.bus, frame)
            except CanBusError:  # already failing: the drive's watchdog is the last line
                break

    def _send(self, frame: can.Message) -> None:
        try:
            send_frame(self.bus, frame)
        except CanBusError as exc:
            self._bus_failed = True
            self.fault = str(exc)
            self.state = DISARMED
            self._applied = 0.0
            self._log(f"fault: {exc}")
            raise

    def _log(self, what: str) -> None:
        self.events.append((self.clock(), what))

    def _drive_dict(self, node: int) -> dict[str, Any]:
        status = self._status.get(node)
        errors = self._drive_errors.get(node)
        return {
            "nmt": self._nmt.get(node),
            "state": status.state_name if status else None,
            "errors": self.protocol.describe_errors(status.errors) if status else None,
            "active_errors": errors.active_errors if errors else None,
            "disarm_reason": errors.disarm_reason if errors else None,
        }


def can_backend(
    params: Params, *, fixed_step: float | None = None, rig: str | Path, wait: bool = True
) -> CanBackend:
    """Backend factory for the loop's registry: ``--backend can --rig FILE``.

    ``params`` are the loop's (its LQR and estimators are designed for them);
    they must be the rig file's, or the controller would be tuned for another
    plant. A CAN rig runs in real time only (``fixed_step`` must be None).
    """
    if fixed_step is not None:
        raise ValueError("the CAN backend runs in real time only (no headless stepping)")
    loaded = load_rig(rig)
    if loaded.params != params:
        source = f"preset {loaded.preset}" if loaded.preset else f"params {loaded.params_file}"
        raise ValueError(
            f"{loaded.path}: the rig's parameters ({source}) are not the loop's; "
            "give the loop the same parameters"
        )
    return CanBackend(loaded, wait=wait)
