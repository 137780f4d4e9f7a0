"""What every emulated drive family shares: the plant behind it, the held pendulum, the
outbox with fault injection, the garbage pacing and the real-time serving loop.

A family (ODrive CAN Simple in :mod:`rwp_twin.can.odrive.emulator`, CANopen in
:mod:`rwp_twin.can.canopen.emulator`, moteus in :mod:`rwp_twin.can.moteus.emulator`,
MIT mode in :mod:`rwp_twin.can.mit.emulator`) subclasses :class:`EmulatorCore`, names
its configuration class (:attr:`EmulatorCore.config_type`) and says only what is its
own: its drives (:meth:`EmulatorCore.set_up`), how frames are decoded and answered,
when the drive makes torque (:meth:`EmulatorCore.powered`) and which current it makes
(:meth:`EmulatorCore.motor_current`). Every family is made the same way,
``Family(params, config, faults, rng_seed=..., plant_options=...)``, and from a rig
file by :meth:`EmulatorCore.for_rig`. Everything on explicit times [s], so tests
step an emulator with no bus; :func:`run_emulator` serves one on a python-can bus.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self

import can

from rwp_twin.can.accelerometers import MESSAGE as ACCELEROMETER_MESSAGE
from rwp_twin.can.accelerometers import AccelerometerCodec
from rwp_twin.can.errors import CanBusError, MalformedFrame
from rwp_twin.can.protocol import FrameCounters
from rwp_twin.can.transport import send_frame
from rwp_twin.control.pendulum_sensor import SensorBlock, sample_from_python, sensor_block
from rwp_twin.params import Params
from rwp_twin.plant.accelerometers import AP_PERIOD, H_TIME, READINGS
from rwp_twin.plant.friction import spin_down
from rwp_twin.plant.kernels import P_FRICTION_WHEEL, P_SUBSTEP
from rwp_twin.plant.simulated import SimulatedPlant

if TYPE_CHECKING:  # a rig file only fills a configuration; the emulator never reads one
    from rwp_twin.can.rig import Rig


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject; times [s] count from the drive's first enable."""

    drop: float = 0.0
    """Fraction of outgoing feedback frames silently dropped (0..1)."""
    latency: float = 0.0
    """Extra delay of every outgoing frame [s]."""
    freeze_after: float | None = None
    """From then on encoder readings repeat their last values (frames keep flowing)."""
    silent_after: float | None = None
    """From then on nothing at all is sent (the drive still acts on commands)."""
    error_after: float | None = None
    """Then raise a drive error (it disarms)."""
    error_bits: int = 0x00000020
    """ODrive error to raise; default DRV_FAULT (a CANopen drive sends its own EMCY)."""
    garbage_rate: float = 0.0
    """Malformed frames sent per second [1/s]."""
    garbage_count: int = 0
    """Stop after this many malformed frames (0 = no limit)."""
    kick_after: float | None = None
    """Then tap the pendulum once with ``kick_impulse`` (a disturbance, not a fault)."""
    kick_impulse: float = 0.0
    """Angular impulse of the tap [N·m·s] on the pendulum, in the twin's θ direction."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop <= 1.0:
            raise ValueError(f"drop must be in 0..1, got {self.drop!r}")
        for name in ("latency", "garbage_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not math.isfinite(self.kick_impulse):
            raise ValueError(f"kick_impulse must be finite, got {self.kick_impulse!r}")
        for name in ("freeze_after", "silent_after", "error_after", "kick_after"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.garbage_count < 0:
            raise ValueError(f"garbage_count must be >= 0, got {self.garbage_count!r}")


@dataclass(frozen=True)
class EmulatedRig:
    """What every emulated family is set up with; a family's configuration adds its own.

    The defaults are hardware/emulated-odrive.toml's (a family may give its own).
    """

    family: ClassVar[str] = "ODrive"
    """How the family is named in messages."""

    wheel_node: int = 0
    pendulum_node: int = 1
    wheel_sign: int = -1
    """Drive direction relative to the twin's θ_r (raw = sign·θ_r + offset)."""
    wheel_offset: float = 0.0
    """[rad]"""
    pendulum_sign: int = -1
    """Encoder direction relative to the twin's θ (raw = sign·θ + offset)."""
    pendulum_offset: float = 0.5
    """Raw pendulum reading when upright [rad]."""
    torque_constant: float = 0.0369
    """The drive's configured torque constant [N·m/A]."""
    watchdog_timeout: float = 0.05
    """Drive watchdog [s]; 0 disables it."""
    encoder_period: float = 0.001
    """Period of the encoder feedback [s] (0 = not sent)."""
    heartbeat_period: float = 0.1
    """Period of the drives' heartbeats [s] (0 = none)."""
    theta0: float = 0.02
    """Where the operator holds the pendulum before arming [rad]."""
    hold_when_idle: bool = True
    """Hold the pendulum at theta0 whenever the drive makes no torque."""
    accelerometer_frame_id: int | None = None
    """The pendulum's accelerometer boards send each sample on this frame (the boards of
    the parameters' ``[accelerometers]``, at their rate); None: the rig has none."""
    accelerometer_extended: bool = False
    """The boards' frame id is a 29-bit one."""

    @classmethod
    def from_rig(cls, rig: Rig, **overrides: Any) -> Self:
        """The configuration that serves ``rig`` as its file describes it, with ``overrides``
        (a field name the family does not have is a ValueError naming it)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"{unknown[0]}: not an option of the {cls.family} emulator")
        w, p = rig.wheel, rig.pendulum
        values: dict[str, Any] = {
            "wheel_node": w.node,
            "pendulum_node": p.node,
            "wheel_sign": w.sign,
            "wheel_offset": w.offset,
            "pendulum_sign": p.sign,
            "pendulum_offset": p.offset,
            "torque_constant": w.torque_constant,
            "watchdog_timeout": w.watchdog_timeout,
            "encoder_period": rig.messages.encoder,
            "heartbeat_period": rig.messages.heartbeat,
        }
        if rig.accelerometers is not None:
            values["accelerometer_frame_id"] = rig.accelerometers.frame_id
            values["accelerometer_extended"] = rig.accelerometers.extended
        values.update(cls.own_values(rig))
        values.update(overrides)
        return cls(**values)

    @classmethod
    def own_values(cls, rig: Rig) -> dict[str, Any]:
        """The family's own fields from ``rig`` (and any shared one it reads otherwise)."""
        return {}


@dataclass
class Cyclic:
    """A periodic message on an absolute schedule; late ticks are skipped, not queued."""

    period: float
    due: float = 0.0
    skipped: int = 0

    def fire(self, now: float) -> bool:
        """Whether it is due at ``now`` [s]; moves the schedule on past ``now``."""
        if self.period <= 0 or now < self.due:
            return False
        self.due += self.period
        if self.due <= now:
            missed = math.floor((now - self.due) / self.period) + 1
            self.skipped += missed
            self.due += missed * self.period
        return True


@dataclass
class EmulatorStats:
    """What the emulator did, for its summary."""

    sent: Counter[str] = field(default_factory=Counter)
    dropped: int = 0
    watchdog_trips: int = 0
    watchdog_overshoot: list[float] = field(default_factory=list)
    """For each trip: how long after the timeout it was detected [s]."""
    garbage: Counter[str] = field(default_factory=Counter)
    received: FrameCounters = field(default_factory=FrameCounters)
    send_errors: Counter[str] = field(default_factory=Counter)


class GarbageSource(Protocol):
    """A family's malformed-frame generator."""

    def frame(self) -> tuple[str, can.Message]:
        """(why it is malformed, the frame)."""
        ...


class Firmware(Protocol):
    """A loop step that runs inside the emulated rig on its own clock (``emulate --firmware``):
    the exported C, say. The rig then drives its motor with what the step returns and the
    host only watches."""

    period: float
    """The step's sample period [s]."""

    def arm(self) -> None:
        """Arm at the next step if its reading is safe."""

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """One step on the reading (θ, θ_r) [rad] taken at ``t`` [s]; the current [A]."""
        ...


class LabelledGarbage:
    """A family's garbage drawn by kind and labelled by the host's own decoder.

    A family names its ``kinds`` (``_<kind>()`` makes one frame; ``random`` may make a
    valid one) and sets ``oracle`` (its host protocol) and ``rng``; the label of a frame is
    the counter the oracle files it under, so a test can check the host counts each.
    """

    kinds: tuple[str, ...]
    oracle: Any
    rng: random.Random

    def frame(self) -> tuple[str, can.Message]:
        """(expected malformed-counter name, frame)."""
        kind = self.rng.choice(self.kinds)
        while True:
            message = getattr(self, f"_{kind}")()
            try:
                self.oracle.decode(message)
            except MalformedFrame as exc:
                return exc.reason, message
            kind = "random"  # only "random" can draw a valid frame; draw again


class EmulatorCore:
    """The plant, the operator's hold, the outbox with fault injection, the garbage pacing.

    The emulated operator holds the pendulum still at ``theta0`` while the drive
    makes no torque, as one holds a real pendulum before arming (the wheel coasts
    on its bearing meanwhile); with ``hold_when_idle`` False it is let go for good
    once the drive has been enabled once, so a disarmed pendulum falls (and turns
    through the full circle if it has the energy).
    """

    config_type: ClassVar[type[EmulatedRig]] = EmulatedRig
    """The family's configuration class (its defaults serve when no configuration is given)."""

    def __init__(
        self,
        params: Params,
        config: EmulatedRig | None = None,
        faults: FaultPlan | None = None,
        *,
        rng_seed: int | None = None,
        plant_options: dict[str, Any] | None = None,
    ) -> None:
        self.config: Any = config if config is not None else self.config_type()
        if not isinstance(self.config, self.config_type):
            raise TypeError(
                f"{type(self).__name__} takes a {self.config_type.__name__}, "
                f"got {type(self.config).__name__}"
            )
        self.params = params
        self.faults = faults or FaultPlan()
        theta0 = self.theta0 = self.config.theta0
        self.hold_when_idle = self.config.hold_when_idle
        self.stats = EmulatorStats()
        self.plant = SimulatedPlant(params, rng_seed=rng_seed, **(plant_options or {}))
        # Compile the plant's kernels now, the held rotor's spin-down too: compiling at the
        # first step (0.9 s on a cold cache) would stall the emulated drives' first frames
        # past a host's listening window (CI: can-check heard nothing in 0.5 s).
        self.plant.advance(0.0, 1e-4)
        self.plant.measure()
        self._coast_held(1e-4)
        self.plant.reset(theta0=theta0)
        self.armed_at: float | None = None
        """When the drive first made torque [s]."""
        self.last_current = 0.0
        """Current flowing in the motor [A], twin direction, as of the last plant step."""
        self._rng = random.Random(rng_seed)
        self._outbox: list[tuple[float, int, can.Message]] = []
        self._sequence = itertools.count()
        self._plant_time: float | None = None
        self._released = False
        self._garbage: GarbageSource | None = None
        self._garbage_due = math.inf
        self.kicked_at: float | None = None
        """When the planned tap was given [s]."""
        self._frozen: Any = None
        """The family's encoder values as of ``freeze_after`` (None: not frozen)."""
        self._error_raised = False
        self.firmware: Firmware | None = None
        """A loop step run on the rig's own clock (set before :meth:`start`); None: the
        motor makes what the host commands."""
        self._firmware_due = math.inf
        self._firmware_current = 0.0
        self._set_up_accelerometers()
        self.set_up(rng_seed)

    def _set_up_accelerometers(self) -> None:
        """The boards the rig's frame reports, sampled on their own schedule, their compiled
        code loaded now (as the plant's above: a first frame must not wait on it)."""
        self._boards: SensorBlock | None = None
        frame_id = self.config.accelerometer_frame_id
        if frame_id is None:
            return
        self._boards = sensor_block(self.params, "accelerometers")
        self._accel_codec = AccelerometerCodec(frame_id, self.config.accelerometer_extended)
        self._accel_timer = Cyclic(float(self._boards.accel[AP_PERIOD]))
        sample_from_python(*self._boards, *self.plant.block())

    def send_accelerometers(self, now: float) -> None:
        """Queue the boards' frame when their next sample is due at ``now`` [s]: a reading
        of the plant as it is now (every family's ``update`` calls this)."""
        if self._boards is None or not self._accel_timer.fire(now):
            return
        hold = self._boards.hold
        hold[H_TIME] = -math.inf  # the schedule is the timer's: the plant's clock restarts
        sample_from_python(*self._boards, *self.plant.block())
        self.queue(self._accel_codec.encode(hold[:READINGS]), ACCELEROMETER_MESSAGE, now)

    def set_up(self, rng_seed: int | None) -> None:
        """The family's own drives, codec, timers and garbage source, once the core is set
        up (``rng_seed`` seeds its garbage); the one place a family's set-up goes, so that
        every family is made with the same arguments."""
        raise NotImplementedError

    @classmethod
    def for_rig(
        cls, rig: Rig, faults: FaultPlan | None = None, rng_seed: int | None = None,
        **overrides: Any,
    ) -> Self:
        """The emulated drives that serve ``rig`` as its file describes them, with the
        configuration's ``overrides`` (every family's ``emulator_for_rig``)."""
        return cls(rig.params, cls.config_type.from_rig(rig, **overrides), faults,
                   rng_seed=rng_seed)

    def firmware_due(self) -> float:
        """When the firmware's next step is due [s] (inf without firmware)."""
        return self._firmware_due

    # --- what a family says ---------------------------------------------------------

    def raise_error(self, now: float) -> None:
        """The drive's own reaction to ``error_after`` at ``now`` [s]: it disarms."""
        raise NotImplementedError

    def encoder_snapshot(self) -> Any:
        """The encoder values the frames carry now, to repeat from ``freeze_after`` on."""
        raise NotImplementedError

    def apply_faults(self, now: float) -> None:
        """Raise the planned drive error and freeze the encoders when their time has come."""
        elapsed = self.fault_time(now)
        if elapsed is None:
            return
        plan = self.faults
        if plan.error_after is not None and elapsed >= plan.error_after and not self._error_raised:
            self._error_raised = True
            self.raise_error(now)
        if plan.freeze_after is not None and elapsed >= plan.freeze_after and self._frozen is None:
            self._frozen = self.encoder_snapshot()

    def start(self, now: float) -> None:
        """Begin at ``now`` [s] (a family also puts its first frames due)."""
        self._plant_time = now
        if self.firmware is not None:
            self._firmware_due = now
            self.firmware.arm()

    def drive_target(self, host_target: float) -> float:
        """The current the wheel's drive is asked for [A], drive direction, as its frames
        report it: the firmware's own command while a firmware runs the loop on the rig (the
        host only watches, and its setpoints are not what the motor makes), else
        ``host_target``, what the host's frames set."""
        if self.firmware is None:
            return host_target
        return self.config.wheel_sign * self._firmware_current

    def powered(self) -> bool:
        """Whether the drive makes torque now (else the operator may hold the pendulum)."""
        raise NotImplementedError

    def motor_current(self) -> float:
        """The current the drive makes now [A], twin direction."""
        raise NotImplementedError

    # --- physics --------------------------------------------------------------------

    def advance_plant(self, now: float) -> None:
        """Integrate the plant to ``now`` [s] with the current the drive makes."""
        if self._plant_time is None:
            self.start(now)
        assert self._plant_time is not None
        dt = now - self._plant_time
        if dt <= 0:
            return
        if self.firmware is not None:
            self._advance_with_firmware(now)
            return
        self._plant_time = now
        current = self.motor_current()
        if not self.powered() and (self.hold_when_idle or not self._released):
            self._coast_held(dt)
            self.last_current = 0.0
        else:
            self.plant.advance(current, dt)
            self.last_current = float(self.plant.applied_current)
            self._maybe_kick(now)

    def _advance_with_firmware(self, now: float) -> None:
        """Integrate to ``now`` [s] stepping the firmware at each of its due times on the way:
        it samples on the plant's own clock, so a late wake of this process delays no
        reading the firmware sees (it holds its current between its steps, as a drive does)."""
        firmware = self.firmware
        assert firmware is not None and self._plant_time is not None
        while True:
            until = min(now, self._firmware_due)
            if until > self._plant_time:
                self.plant.advance(self._firmware_current, until - self._plant_time)
                self._plant_time = until
                self.last_current = float(self.plant.applied_current)
                self._maybe_kick(until)
            if self._firmware_due > now:
                return
            y_theta, y_wheel, _ = self.plant.reading()
            due = self._firmware_due
            self._firmware_current = firmware.step_at(due, due, y_theta, y_wheel)
            self._firmware_due = due + firmware.period

    def _maybe_kick(self, now: float) -> None:
        elapsed, after = self.fault_time(now), self.faults.kick_after
        if after is None or elapsed is None or elapsed < after or self.kicked_at is not None:
            return
        self.kicked_at = now
        self.plant.kick(self.faults.kick_impulse)

    def _coast_held(self, dt: float) -> None:
        # Pendulum held still: the rotor spins on its bearing alone, J_r·ω̇ = −f_r(ω), with the
        # plant's own bearing law and sub-step.
        x = self.plant.state
        p = self.plant.plant_params
        speed, turned = spin_down(p, P_FRICTION_WHEEL, self.params.rotor_inertia, float(x[2]),
                                  dt, float(p[P_SUBSTEP]))
        self.plant.reset(theta0=self.theta0, wheel_speed0=speed, wheel_angle0=x[0] + turned)

    def mark_enabled(self, now: float) -> None:
        """The drive has just started making torque: the pendulum is released, fault
        times count from the first time, garbage starts."""
        self._released = True
        if self.armed_at is None:
            self.armed_at = now
            if self.faults.garbage_rate > 0:
                self._garbage_due = now

    def fault_time(self, now: float) -> float | None:
        """Time since the first enable [s]; None before it."""
        return None if self.armed_at is None else now - self.armed_at

    # --- frames out -----------------------------------------------------------------

    def silent(self, now: float) -> bool:
        """Whether the injected silence has begun."""
        elapsed, after = self.fault_time(now), self.faults.silent_after
        return after is not None and elapsed is not None and elapsed >= after

    def queue(self, message: can.Message, kind: str, now: float) -> None:
        """Send ``message`` through the fault injection (silence, drop, latency)."""
        if self.silent(now):
            return
        if self.faults.drop > 0 and self._rng.random() < self.faults.drop:
            self.stats.dropped += 1
            return
        self.stats.sent[kind] += 1
        heapq.heappush(self._outbox, (now + self.faults.latency, next(self._sequence), message))

    def pop_due(self, now: float) -> list[can.Message]:
        """Frames whose (possibly delayed) send time has come, oldest first."""
        due = []
        while self._outbox and self._outbox[0][0] <= now:
            due.append(heapq.heappop(self._outbox)[2])
        return due

    def next_frame_due(self) -> float:
        """When the next queued or garbage frame or the boards' next sample goes out [s]
        (inf: none)."""
        boards = self._accel_timer.due if self._boards is not None else math.inf
        return min(self._garbage_due, self._outbox[0][0] if self._outbox else math.inf, boards)

    def send_garbage(self, now: float) -> None:
        """Queue the malformed frames due by ``now`` (they bypass drop and latency)."""
        plan = self.faults
        while self._garbage_due <= now:
            total = sum(self.stats.garbage.values())
            if (plan.garbage_count and total >= plan.garbage_count) or self._garbage is None:
                self._garbage_due = math.inf
                return
            if self.silent(now):
                return
            reason, message = self._garbage.frame()
            self.stats.garbage[reason] += 1
            heapq.heappush(self._outbox, (now, next(self._sequence), message))
            self._garbage_due += 1.0 / plan.garbage_rate

    # --- summary --------------------------------------------------------------------

    def common_summary(self) -> dict[str, Any]:
        """Frames sent and received, faults, and the plant's state, as plain data."""
        x = self.plant.state
        return {
            "sent": dict(self.stats.sent),
            "dropped": self.stats.dropped,
            "send_errors": dict(self.stats.send_errors),
            "received": self.stats.received.as_dict(),
            "garbage_sent": dict(self.stats.garbage),
            "watchdog_trips": self.stats.watchdog_trips,
            "watchdog_overshoot_s": list(self.stats.watchdog_overshoot),
            "kicked_after_s": None if self.kicked_at is None or self.armed_at is None
            else self.kicked_at - self.armed_at,
            "plant": {
                "wheel_angle": float(x[0]),
                "theta": float(x[1]),
                "wheel_speed": float(x[2]),
                "theta_dot": float(x[3]),
                "current": float(x[4]),
            },
        }


class Served(Protocol):
    """What :func:`run_emulator` needs of an emulator."""

    stats: EmulatorStats

    def start(self, now: float) -> None: ...
    def next_wakeup(self) -> float: ...
    def handle(self, message: can.Message, now: float) -> None: ...
    def update(self, now: float) -> None: ...
    def pop_due(self, now: float) -> list[can.Message]: ...
    def summary(self) -> dict[str, Any]: ...


MAX_RECEIVE_SKEW = 1.0
"""A frame stamped further than this from the wall clock [s] is taken at the time read."""


def run_emulator(
    emulator: Served,
    bus: can.BusABC,
    *,
    duration: float | None = None,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    wall_clock: Callable[[], float] = time.time,
) -> dict[str, Any]:
    """Serve ``emulator`` on ``bus`` in real time until ``duration`` [s] or ``stop``; summary.

    Every frame waiting is handled before time moves on, each at the time the bus
    stamped it on arrival: a drive acts on a frame when it arrives, so an emulator
    that woke late (a busy or virtual machine) must not find the host's heartbeat
    "late" only because it read it late.
    """
    stop = stop or threading.Event()
    now = clock()
    emulator.start(now)
    end = math.inf if duration is None else now + duration
    while not stop.is_set() and now < end:
        # Wake for the next due frame, or at once when a frame arrives; 50 ms caps the
        # wait so that a stop request is seen promptly.
        wait = min(emulator.next_wakeup(), end) - clock()
        message = bus.recv(timeout=min(max(wait, 0.0), 0.05))
        handled = now
        while message is not None:
            now = clock()
            offset = now - wall_clock()
            stamped = message.timestamp + offset
            if not abs(stamped - now) <= MAX_RECEIVE_SKEW:
                stamped = now
            handled = min(max(stamped, handled), now)
            emulator.handle(message, handled)
            message = bus.recv(timeout=0.0)
        now = clock()
        emulator.update(now)
        for frame in emulator.pop_due(now):
            try:
                send_frame(bus, frame)
            except CanBusError as exc:
                emulator.stats.send_errors[str(exc).split(": ", 1)[-1]] += 1
    return emulator.summary()
