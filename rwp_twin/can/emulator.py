"""An emulated ODrive rig on a CAN bus: two axes with the simulated plant behind them.

Node ``wheel_node`` is the motor's axis (torque mode, current limit, watchdog,
Estop, Clear_Errors, cyclic heartbeat and encoder estimates); node
``pendulum_node`` is an encoder-only axis that reports the pendulum angle.
Both report in the protocol's units with the rig's signs and offsets, so the
host has to undo them exactly as on a real rig.

The emulated operator holds the pendulum still at ``theta0`` whenever the
wheel's axis is not in closed loop, as one holds a real pendulum before
arming (the wheel keeps coasting meanwhile); ``hold_when_idle=False`` lets it
fall instead once it has been released.

:class:`OdriveEmulator` is pure logic on explicit times (tests step it with
no bus); :func:`run_emulator` drives it on a python-can bus in real time.
Fault injection (:class:`FaultPlan`) counts its times from the moment the
wheel's axis first enters CLOSED_LOOP_CONTROL.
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
from dataclasses import dataclass, field
from typing import Any

import can

from rwp_twin.can.errors import CanBusError, MalformedFrame
from rwp_twin.can.garbage import GarbageGenerator
from rwp_twin.can.odrive import DRIVE, TAU, OdriveCodec, OdriveFrame
from rwp_twin.can.odrive_axis import OdriveAxis
from rwp_twin.can.protocol import FrameCounters
from rwp_twin.can.rig import Rig
from rwp_twin.can.transport import BusConfig, send_frame
from rwp_twin.params import Params
from rwp_twin.plant import SimulatedPlant

DEFAULT_BUS = BusConfig("udp_multicast", "239.74.163.2", options={"port": 43113})
"""The bus ``rwp-twin emulate`` serves by default (hardware/emulated-odrive.toml's)."""


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated drives are set up; the defaults are hardware/emulated-odrive.toml."""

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
    """Drive's configured torque constant [N·m/A]."""
    watchdog_timeout: float = 0.05
    """[s]; 0 disables it."""
    encoder_period: float = 0.001
    heartbeat_period: float = 0.1
    torques_period: float = 0.001
    errors_period: float = 0.0
    """Cyclic message periods [s]; 0 = not sent (torques on: the host's round-trip figure)."""
    theta0: float = 0.02
    """Where the operator holds the pendulum before arming [rad]."""
    hold_when_idle: bool = True
    """Hold the pendulum at theta0 whenever the wheel's axis is not in closed loop."""

    @classmethod
    def from_rig(cls, rig: Rig, **overrides: Any) -> EmulatorConfig:
        """The configuration that serves ``rig`` as its file describes it."""
        values: dict[str, Any] = {
            "wheel_node": rig.wheel.node,
            "pendulum_node": rig.pendulum.node,
            "wheel_sign": rig.wheel.sign,
            "wheel_offset": rig.wheel.offset,
            "pendulum_sign": rig.pendulum.sign,
            "pendulum_offset": rig.pendulum.offset,
            "torque_constant": rig.wheel.torque_constant,
            "watchdog_timeout": rig.wheel.watchdog_timeout,
            "encoder_period": rig.messages.encoder,
            "heartbeat_period": rig.messages.heartbeat,
            "torques_period": rig.messages.torques,
            "errors_period": rig.messages.errors,
        }
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject; times [s] count from the wheel axis's first closed loop."""

    drop: float = 0.0
    """Fraction of outgoing feedback frames silently dropped (0..1)."""
    latency: float = 0.0
    """Extra delay of every outgoing frame [s]."""
    freeze_after: float | None = None
    """From then on encoder estimates repeat their last values (frames keep flowing)."""
    silent_after: float | None = None
    """From then on nothing at all is sent (the drive still acts on commands)."""
    error_after: float | None = None
    """Then raise ``error_bits`` on the wheel's axis (it disarms)."""
    error_bits: int = 0x00000020
    """Error to raise; default DRV_FAULT."""
    garbage_rate: float = 0.0
    """Malformed frames sent per second [1/s]."""
    garbage_count: int = 0
    """Stop after this many malformed frames (0 = no limit)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop <= 1.0:
            raise ValueError(f"drop must be in 0..1, got {self.drop!r}")
        for name in ("latency", "garbage_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("freeze_after", "silent_after", "error_after"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.garbage_count < 0:
            raise ValueError(f"garbage_count must be >= 0, got {self.garbage_count!r}")


@dataclass
class _Cyclic:
    """A periodic message on an absolute schedule; late ticks are skipped, not queued."""

    period: float
    due: float = 0.0
    skipped: int = 0

    def fire(self, now: float) -> bool:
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


class OdriveEmulator:
    """Two emulated ODrive axes and the plant they sit on, on explicit times [s]."""

    def __init__(
        self,
        params: Params,
        config: EmulatorConfig | None = None,
        faults: FaultPlan | None = None,
        *,
        rng_seed: int | None = None,
        plant_options: dict[str, Any] | None = None,
    ) -> None:
        self.params = params
        self.config = config or EmulatorConfig()
        self.faults = faults or FaultPlan()
        cfg = self.config
        if cfg.wheel_node == cfg.pendulum_node:
            raise ValueError("the wheel and the pendulum encoder need different node ids")
        self.codec = OdriveCodec()
        self.wheel = OdriveAxis(
            cfg.wheel_node, cfg.torque_constant, watchdog_timeout=cfg.watchdog_timeout
        )
        self.pendulum = OdriveAxis(cfg.pendulum_node, cfg.torque_constant, has_motor=False)
        self.axes = {cfg.wheel_node: self.wheel, cfg.pendulum_node: self.pendulum}
        self.plant = SimulatedPlant(params, rng_seed=rng_seed, **(plant_options or {}))
        # Compile the plant's kernels now: compiling at the first step after the
        # pendulum's release would stall the emulated drives for up to seconds.
        self.plant.advance(0.0, 1e-4)
        self.plant.reset(theta0=cfg.theta0)
        self.stats = EmulatorStats()
        self._rng = random.Random(rng_seed)
        self._garbage = GarbageGenerator(self.axes, seed=rng_seed)
        self._encoder = _Cyclic(cfg.encoder_period)
        self._heartbeat = _Cyclic(cfg.heartbeat_period)
        self._torques = _Cyclic(cfg.torques_period)
        self._errors = _Cyclic(cfg.errors_period)
        self._garbage_due = math.inf
        self._outbox: list[tuple[float, int, can.Message]] = []
        self._sequence = itertools.count()
        self._plant_time: float | None = None
        self._released = False
        self.armed_at: float | None = None
        """When the wheel's axis first entered closed loop [s]."""
        self._frozen: dict[int, dict[str, float]] | None = None
        self._error_raised = False
        self.last_current = 0.0
        """Current flowing in the motor [A], twin direction, as of the last plant step."""

    # --- time ---------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin at ``now`` [s]: the first cyclic frames are due at once."""
        self._plant_time = now
        for timer in (self._encoder, self._heartbeat, self._torques, self._errors):
            timer.due = now

    def next_wakeup(self) -> float:
        """The earliest time anything is due [s]."""
        times = [
            t.due
            for t in (self._encoder, self._heartbeat, self._torques, self._errors)
            if t.period > 0
        ]
        times.append(self._garbage_due)
        if self._outbox:
            times.append(self._outbox[0][0])
        if self.wheel.closed_loop and self.wheel.watchdog_timeout > 0:
            times.append(self.wheel.last_fed + self.wheel.watchdog_timeout)
        return min(times)

    def _fault_time(self, now: float) -> float | None:
        return None if self.armed_at is None else now - self.armed_at

    # --- physics ------------------------------------------------------------------

    def _advance_plant(self, now: float) -> None:
        if self._plant_time is None:
            self.start(now)
        dt = now - self._plant_time
        if dt <= 0:
            return
        self._plant_time = now
        cfg = self.config
        x = self.plant.state
        drive_velocity = cfg.wheel_sign * x[2] / TAU
        current = cfg.wheel_sign * self.wheel.motor_current(drive_velocity)
        held = not self.wheel.closed_loop and (cfg.hold_when_idle or not self._released)
        if held:
            self._coast_held(dt)
            self.last_current = 0.0
        else:
            self.plant.advance(current, dt)
            self.last_current = float(self.plant.applied_current)

    def _coast_held(self, dt: float) -> None:
        # Pendulum held still: the rotor spins on its bearing alone, J_r·ω̇ = −C_r·ω.
        x = self.plant.state
        decay = math.exp(-self.params.flywheel.friction / self.params.rotor_inertia * dt)
        speed = x[2] * decay
        self.plant.reset(
            theta0=self.config.theta0, wheel_speed0=speed, wheel_angle0=x[0] + speed * dt
        )

    # --- frames in ----------------------------------------------------------------

    def handle(self, message: can.Message, now: float) -> None:
        """A frame seen on the bus at ``now`` [s]: act on host commands, answer requests."""
        self._advance_plant(now)
        counters = self.stats.received
        try:
            frame = self.codec.decode(message)
            axis = self.axes.get(frame.node)
            if axis is None:
                raise MalformedFrame("unknown_node", f"node {frame.node}")
        except MalformedFrame as exc:
            counters.malformed[exc.reason] += 1
            return
        if frame.remote:
            counters.decoded += 1
            axis.last_fed = now
            self._reply(frame, axis, now)
            return
        if frame.sender == DRIVE:
            counters.ignored["drive_frame"] += 1
            return
        counters.decoded += 1
        was_closed = self.wheel.closed_loop
        axis.receive(frame, now)
        if self.wheel.closed_loop and not was_closed:
            self._released = True
            if self.armed_at is None:
                self.armed_at = now
                self._schedule_garbage(now)

    def _reply(self, frame: OdriveFrame, axis: OdriveAxis, now: float) -> None:
        builders: dict[str, Callable[[OdriveAxis], can.Message]] = {
            "Heartbeat": self._heartbeat_frame,
            "Get_Encoder_Estimates": self._encoder_frame,
            "Get_Error": self._error_frame,
            "Get_Torques": self._torques_frame,
        }
        if frame.name in builders:
            self._emit(frame.name, builders[frame.name](axis), now)

    # --- frames out ---------------------------------------------------------------

    def update(self, now: float) -> None:
        """Advance to ``now`` [s]: physics, watchdog, faults, cyclic frames due."""
        self._advance_plant(now)
        fed = self.wheel.last_fed
        if self.wheel.check_watchdog(now):
            self.stats.watchdog_trips += 1
            self.stats.watchdog_overshoot.append(now - fed - self.wheel.watchdog_timeout)
        self._apply_faults(now)
        if self._encoder.fire(now):
            for axis in self.axes.values():
                self._emit("Get_Encoder_Estimates", self._encoder_frame(axis), now)
        if self._heartbeat.fire(now):
            for axis in self.axes.values():
                self._emit("Heartbeat", self._heartbeat_frame(axis), now)
        if self._torques.fire(now):
            self._emit("Get_Torques", self._torques_frame(self.wheel), now)
        if self._errors.fire(now):
            for axis in self.axes.values():
                self._emit("Get_Error", self._error_frame(axis), now)
        self._send_garbage(now)

    def _apply_faults(self, now: float) -> None:
        elapsed = self._fault_time(now)
        if elapsed is None:
            return
        plan = self.faults
        if plan.error_after is not None and elapsed >= plan.error_after and not self._error_raised:
            self._error_raised = True
            self.wheel.raise_error(plan.error_bits)
        if plan.freeze_after is not None and elapsed >= plan.freeze_after and self._frozen is None:
            self._frozen = {n: self._encoder_values(a) for n, a in self.axes.items()}

    def _silent(self, now: float) -> bool:
        elapsed = self._fault_time(now)
        after = self.faults.silent_after
        return after is not None and elapsed is not None and elapsed >= after

    def _emit(self, kind: str, message: can.Message, now: float) -> None:
        if self._silent(now):
            return
        if self.faults.drop > 0 and self._rng.random() < self.faults.drop:
            self.stats.dropped += 1
            return
        self.stats.sent[kind] += 1
        release = now + self.faults.latency
        heapq.heappush(self._outbox, (release, next(self._sequence), message))

    def pop_due(self, now: float) -> list[can.Message]:
        """Frames whose (possibly delayed) send time has come, oldest first."""
        due = []
        while self._outbox and self._outbox[0][0] <= now:
            due.append(heapq.heappop(self._outbox)[2])
        return due

    def _schedule_garbage(self, now: float) -> None:
        if self.faults.garbage_rate > 0:
            self._garbage_due = now

    def _send_garbage(self, now: float) -> None:
        plan = self.faults
        while self._garbage_due <= now:
            total = sum(self.stats.garbage.values())
            if plan.garbage_count and total >= plan.garbage_count:
                self._garbage_due = math.inf
                return
            if self._silent(now):
                return
            reason, message = self._garbage.frame()
            self.stats.garbage[reason] += 1
            heapq.heappush(self._outbox, (now, next(self._sequence), message))
            self._garbage_due += 1.0 / plan.garbage_rate

    # --- payloads -----------------------------------------------------------------

    def _encoder_values(self, axis: OdriveAxis) -> dict[str, float]:
        cfg, x = self.config, self.plant.state
        y_theta, y_wheel = self.plant.measure()
        if axis is self.wheel:
            angle, speed = cfg.wheel_sign * y_wheel + cfg.wheel_offset, cfg.wheel_sign * x[2]
        else:
            angle = cfg.pendulum_sign * y_theta + cfg.pendulum_offset
            speed = cfg.pendulum_sign * x[3]
        return {"pos_estimate": angle / TAU, "vel_estimate": speed / TAU}

    def _encoder_frame(self, axis: OdriveAxis) -> can.Message:
        values = self._frozen[axis.node] if self._frozen else self._encoder_values(axis)
        return self.codec.encode(axis.node, "Get_Encoder_Estimates", values)

    def _heartbeat_frame(self, axis: OdriveAxis) -> can.Message:
        return self.codec.encode(axis.node, "Heartbeat", axis.heartbeat_signals())

    def _error_frame(self, axis: OdriveAxis) -> can.Message:
        return self.codec.encode(axis.node, "Get_Error", axis.error_signals())

    def _torques_frame(self, axis: OdriveAxis) -> can.Message:
        velocity = self.config.wheel_sign * self.plant.state[2] / TAU
        target = axis.torque_setpoint(velocity) if axis is self.wheel else 0.0
        flowing = self.config.wheel_sign * self.last_current if axis is self.wheel else 0.0
        return self.codec.encode(
            axis.node,
            "Get_Torques",
            {"torque_target": target, "torque_estimate": flowing * axis.torque_constant},
        )

    # --- summary ------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Plain data: frames sent and received, faults, final state of axes and plant."""
        x = self.plant.state
        return {
            "sent": dict(self.stats.sent),
            "dropped": self.stats.dropped,
            "send_errors": dict(self.stats.send_errors),
            "received": self.stats.received.as_dict(),
            "garbage_sent": dict(self.stats.garbage),
            "watchdog_trips": self.stats.watchdog_trips,
            "watchdog_overshoot_s": list(self.stats.watchdog_overshoot),
            "encoder_skipped": self._encoder.skipped,
            "axes": {
                str(node): {
                    "state": self.codec.state_name(axis.state),
                    "errors": axis.active_errors | axis.disarm_reason,
                    "commands": dict(axis.handled),
                }
                for node, axis in self.axes.items()
            },
            "plant": {
                "wheel_angle": float(x[0]),
                "theta": float(x[1]),
                "wheel_speed": float(x[2]),
                "theta_dot": float(x[3]),
                "current": float(x[4]),
            },
        }


def run_emulator(
    emulator: OdriveEmulator,
    bus: can.BusABC,
    *,
    duration: float | None = None,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> dict[str, Any]:
    """Serve ``emulator`` on ``bus`` in real time until ``duration`` [s] or ``stop``; summary."""
    stop = stop or threading.Event()
    now = clock()
    emulator.start(now)
    end = math.inf if duration is None else now + duration
    while not stop.is_set() and now < end:
        # Wake for the next due frame, or at once when a frame arrives; 50 ms caps the
        # wait so that a stop request is seen promptly.
        wait = min(emulator.next_wakeup(), end) - clock()
        message = bus.recv(timeout=min(max(wait, 0.0), 0.05))
        now = clock()
        if message is not None:
            emulator.handle(message, now)
        emulator.update(now)
        for frame in emulator.pop_due(now):
            try:
                send_frame(bus, frame)
            except CanBusError as exc:
                emulator.stats.send_errors[str(exc).split(": ", 1)[-1]] += 1
    return emulator.summary()


def emulator_for_rig(
    rig: Rig, faults: FaultPlan | None = None, rng_seed: int | None = None, **overrides: Any
) -> OdriveEmulator:
    """The emulated ODrive axes that serve ``rig`` (the registry's entry for ``odrive``)."""
    return OdriveEmulator(
        rig.params, EmulatorConfig.from_rig(rig, **overrides), faults, rng_seed=rng_seed
    )
