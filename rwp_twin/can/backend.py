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

The backend is the bus and the Backend interface; the two jobs behind it are
modules of their own: :mod:`rwp_twin.can.feedback` (:class:`FeedbackIntake`,
what the drives reported) and :mod:`rwp_twin.can.arming` (:class:`ArmingWatch`,
the set-up and start-up steps and the watch over the armed drive, which reads
the intake through the narrow ``DriveReports`` and acts through ``Link``: this
backend's send, fail and log).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import can

from rwp_twin.can.accelerometers import AccelerometerCodec
from rwp_twin.can.arming import ARMING, DISARMED, ENABLED, ArmingWatch
from rwp_twin.can.errors import CanBusError
from rwp_twin.can.feedback import ROUND_TRIP_MATCH, FeedbackIntake
from rwp_twin.can.protocol import DriveEmergency, DriveProtocol, FeedbackEvent
from rwp_twin.can.registry import protocol_for
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import ReceivePump, close_bus, open_bus, send_frame
from rwp_twin.params import Params
from rwp_twin.runtime.backend import Measurement
from rwp_twin.runtime.stats import LogHistogram

__all__ = [
    "ARMING", "DISARMED", "ENABLED", "RESYNC_AFTER", "RESYNC_WAIT", "ROUND_TRIP_MATCH",
    "CanBackend", "DriveFaultError", "can_backend",
]  # fmt: skip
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
        self.accelerometers = rig.accelerometers is not None
        """Whether the rig's pendulum boards report (its ``[accelerometers]``): every
        measurement then carries their newest sample."""
        decode = self.protocol.decode
        if rig.accelerometers is not None:
            boards = AccelerometerCodec(rig.accelerometers.frame_id, rig.accelerometers.extended)
            decode = boards.decoder(decode)
        self.pump = ReceivePump(
            self.bus,
            decode,
            timestamps=rig.bus.timestamps,
            clock=clock,
            wall_clock=wall_clock,
        )
        self.fault: str | None = None
        """The reason of the last fault, one line; None if none happened."""
        self.events: list[tuple[float, str]] = []
        """(time [s], what happened) for arming, enabling, faults and exits."""
        self.intake = FeedbackIntake(rig, self.protocol.describe_errors)
        """What the drives reported (:mod:`rwp_twin.can.feedback`)."""
        self.watch = ArmingWatch(rig, self.protocol, self.intake, self)
        """Set-up, arming and the armed drive (:mod:`rwp_twin.can.arming`)."""
        self._last_cycle = math.inf
        self._latest: Measurement | None = None
        self._applied = 0.0
        self._bus_failed = False
        self.feedback_age = LogHistogram()
        """Age of the newest reading at each poll [s] (now − its frame time)."""
        self.late_polls = 0
        """Polls whose reading is older than one encoder period plus the time since the last poll:
        at least one encoder frame that should have arrived had not."""
        self._last_poll: float | None = None
        if wait:
            self.wait_for_feedback(rig.safety.startup_timeout)

    @property
    def state(self) -> str:
        """``disarmed``, ``arming`` or ``enabled`` (the arming watch's)."""
        return self.watch.state

    @state.setter
    def state(self, value: str) -> None:
        self.watch.state = value

    @property
    def emergencies(self) -> list[DriveEmergency]:
        """Every EMCY heard, oldest first."""
        return self.intake.emergencies

    @property
    def round_trip(self) -> LogHistogram:
        """Command-to-feedback time [s]: torque sent → the drive reporting it as its target."""
        return self.intake.round_trip

    def wait_for_feedback(self, timeout: float) -> Measurement:
        """Block until both encoders have reported (before the loop starts); CanBusError if not.

        Sends nothing. On failure the bus is released and the message says which
        node stayed silent.
        """
        deadline = self.clock() + timeout
        try:
            while self.clock() < deadline:
                self.poll(self.clock())
                if self._latest is not None and not self.intake.silent():
                    return self._latest
                if self.watch.connect.done:
                    self._send_cycle()
                time.sleep(0.002)
        except CanBusError:
            if self._owns_bus:
                close_bus(self.bus)
            raise
        silent = self.intake.silent()
        if self._owns_bus:
            close_bus(self.bus)
        heard = "encoder estimates" if "node" in silent[0] else "samples"
        raise CanBusError(
            f"no {heard} from the {' or the '.join(silent)} within {timeout:g} s "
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
            reading = self.intake.measurement(self._applied)
            if reading is not None:
                self._latest = reading
                if reading.timestamp >= start:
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
        if not self._bus_failed:
            self.watch.step_connect(now)
        reading = self.intake.measurement(self._applied) if events else None
        if reading is not None:
            self._latest = reading
        self._record_age(now)
        self.watch.watch(now)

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
            if self.watch.startup_pending:
                self._send_startup()
                self._send_cycle()
                return
            for frame in self.watch.startup_frames(self.clock()):
                self._send(frame)
            current = 0.0
        limit = self.rig.wheel.current_limit
        current = max(-limit, min(limit, current))
        frame = self.protocol.current_frame(self.rig.wheel.node, self.rig.wheel.sign * current)
        self._send(frame)
        self._applied = current
        if current != 0.0:
            sent = self.rig.wheel.sign * self.protocol.as_sent(self.rig.wheel.sign * current)
            self.intake.sent(self.clock(), sent)
        self._send_cycle()

    def arm(self) -> None:
        """Start arming: the start-up frames go out with the next :meth:`apply_current`.

        Deferring them to the end of the tick means no slow first tick (a
        compile, a collection) can starve the drive's watchdog between the
        closed-loop request and the first torque frame.
        """
        if self._bus_failed:
            raise CanBusError(f"cannot arm: {self.fault}")
        connect = self.watch.connect
        if not connect.done:
            raise CanBusError(
                f"cannot arm: the drives are still being set up "
                f"({connect.current.name if connect.current else 'connecting'})"
            )
        self.watch.arm()
        self.fault = None
        self._log("arming requested")
        if self.rig.drive_watchdog_off:  # the CLI said so before the loop; the record says so too
            self._log("armed with no drive-side watchdog: a killed loop leaves the last current")

    def _send_startup(self) -> None:
        for frame in self.watch.start_up(self.clock()):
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
            "nodes": {str(n): role for n, role in self.intake.roles.items()},
            "accelerometers": self.accelerometers,
            "state": self.state,
            "fault": self.fault,
            "frames": self.pump.counters.as_dict(),
            "round_trip_us": {"samples": self.round_trip.count, **self.round_trip.summary_us()},
            "feedback_age_us": {"polls": self.feedback_age.count, **self.feedback_age.summary_us()},
            "late_polls": self.late_polls,
            "drives": {str(n): self.intake.drive_dict(n) for n in self.intake.roles},
            "emergencies": [
                {"node": e.node, "time": e.timestamp, "code": e.code, "name": e.name}
                for e in self.emergencies
            ],
            "events": [{"time": t, "what": what} for t, what in self.events],
        }

    # --- internals ------------------------------------------------------------------

    def _take(self, event: FeedbackEvent) -> None:
        self.watch.take(event)
        self.intake.take(event)
        if isinstance(event, DriveEmergency):
            self._log(f"EMCY from node {event.node}: {event.name}")

    def _record_age(self, now: float) -> None:
        last, self._last_poll = self._last_poll, now
        if self._latest is None or last is None:
            return
        age = now - self._latest.timestamp
        self.feedback_age.add(max(age, 0.0))
        if age > self.rig.messages.encoder + (now - last):
            self.late_polls += 1

    # --- the arming watch's Link --------------------------------------------------

    def send(self, frame: can.Message) -> None:
        """Send ``frame``; a failing bus is a fault (see :meth:`_send`)."""
        self._send(frame)

    def fail(self, reason: str) -> NoReturn:
        """Zero torque and the controlled disable at once, then DriveFaultError."""
        self._fail(reason)

    def log(self, what: str) -> None:
        """Add to :attr:`events`."""
        self._log(what)

    def _fail(self, reason: str) -> NoReturn:
        self.fault = reason
        self.state = DISARMED
        self._applied = 0.0
        self._log(f"fault: {reason}")
        self._shutdown_frames()
        raise DriveFaultError(reason)

    def _send_cycle(self) -> None:
        if self._bus_failed or not self.watch.connect.done:
            return
        self._last_cycle = self.clock()
        for frame in self.protocol.cycle_frames(self.clock()):
            self._send(frame)

    def _shutdown_frames(self) -> None:
        estop = self.rig.safety.shutdown in ("estop", "quick_stop", "brake")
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
