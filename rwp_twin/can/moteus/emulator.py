"""Emulated moteus controllers over CAN-FD with the simulated plant behind them.

Controller ``wheel_node`` drives the wheel; controller ``pendulum_node`` is a second
moteus whose encoder reads the pendulum (its motor is not emulated: it makes no
torque). Each answers what mjbots' own client sends: frames are read with
the package's parser and scaling (bounded: :func:`~.protocol.parse_bounded`), mode
writes act as the firmware's do (STOPPED clears a fault or a timeout; POSITION with
feed-forward torque, ``kp_scale``/``kd_scale`` on the configured gains,
``maximum_torque`` and ``watchdog_timeout``; CURRENT with ``q_A``; BRAKE), and a frame
with the reply bit is answered with every queried register at the resolution it was
asked for, scaled as the package documents. In FAULT or TIMEOUT only STOPPED is
obeyed. The position-mode watchdog (the command's ``watchdog_timeout``, else
``watchdog_timeout`` of the configuration) sends the controller to mode 11 TIMEOUT
with zero torque.

The plant, the operator's hold, the fault injection (silence, drop, latency,
frozen encoders, a raised fault 33 MOTOR_DRIVER_FAULT, garbage) and the serving loop
are the ones every family shares (:mod:`rwp_twin.can.emulator_core`); "powered" here
means the wheel's controller is in POSITION or CURRENT mode.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can
from moteus import multiplex as mp
from moteus.protocol import Mode, Register

from rwp_twin.can.emulator_core import EmulatedRig, EmulatorCore
from rwp_twin.can.moteus.garbage import MoteusGarbage
from rwp_twin.can.moteus.protocol import (
    REPLY_BIT,
    TAU,
    ReplyLayout,
    fd_frame,
    parse_bounded,
    reply_id,
    reply_layout,
)
from rwp_twin.can.rig import Rig

DRIVER_FAULT = 33
"""The fault ``--error-after`` raises (MOTOR_DRIVER_FAULT)."""
_PARSED_KEPT = 64
"""Parsed frames kept (a torque command's bytes change every tick; its queries do not)."""
_POWERED = (Mode.POSITION, Mode.CURRENT)
_LATCHED = (Mode.FAULT, Mode.TIMEOUT)


@dataclass(frozen=True)
class MoteusEmulatorConfig(EmulatedRig):
    """How the emulated controllers are set up; :meth:`from_rig` fills it from a rig file.

    The shared fields are :class:`~rwp_twin.can.emulator_core.EmulatedRig`'s;
    ``watchdog_timeout`` is the controller's ``servo.default_timeout_s`` (used when a
    position command carries none); ``encoder_period`` and ``heartbeat_period`` are not
    used (a moteus sends only replies).
    """

    family: ClassVar[str] = "moteus"

    wheel_node: int = 1
    pendulum_node: int = 2
    current_limit: float = 5.0
    """The controller's own current limit [A] (``servo.max_current_A``)."""
    voltage: float = 24.0
    """Supply voltage it reports [V]."""
    temperature: float = 30.0
    """Board temperature it reports [°C]."""
    position_kp: float = 4.0
    """``servo.pid_position.kp`` [N·m/rev]: what ``kp_scale`` scales."""
    position_kd: float = 0.05
    """``servo.pid_position.kd`` [N·m·s/rev]: what ``kd_scale`` scales."""

    @classmethod
    def own_values(cls, rig: Rig) -> dict[str, Any]:
        """The wheel's current limit and the motor's supply voltage."""
        return {"current_limit": rig.wheel.current_limit, "voltage": rig.params.motor.max_voltage}


@dataclass
class MoteusController:
    """One emulated controller's command state, in moteus's units (rev, N·m, A, s)."""

    node: int
    has_motor: bool
    mode: int = Mode.STOPPED
    fault: int = 0
    feedforward: float = 0.0
    position: float = math.nan
    velocity: float = 0.0
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    maximum_torque: float = math.inf
    watchdog: float = 0.0
    q_current: float = 0.0
    last_command: float = -math.inf
    handled: Counter[str] = field(default_factory=Counter)

    def write(self, mode: int, values: dict[int, Any], default_timeout: float, now: float) -> None:
        """A frame's mode write with its command registers, at ``now`` [s]."""
        self.handled[Mode(mode).name if mode in Mode._value2member_map_ else str(mode)] += 1
        if mode == Mode.STOPPED:
            self.mode, self.fault = Mode.STOPPED, 0
            return
        if self.mode in _LATCHED or not self.has_motor:
            return  # a fault or a timeout holds until STOPPED; an encoder-only board stays off
        if mode == Mode.POSITION:
            self.position = _given(values, Register.COMMAND_POSITION, math.nan)
            self.velocity = _given(values, Register.COMMAND_VELOCITY, 0.0)
            self.feedforward = _given(values, Register.COMMAND_FEEDFORWARD_TORQUE, 0.0)
            self.kp_scale = _given(values, Register.COMMAND_KP_SCALE, 1.0)
            self.kd_scale = _given(values, Register.COMMAND_KD_SCALE, 1.0)
            self.maximum_torque = _given(values, Register.COMMAND_POSITION_MAX_TORQUE, math.inf)
            self.watchdog = _given(values, Register.COMMAND_TIMEOUT, default_timeout)
            self.last_command = now
        elif mode == Mode.CURRENT:
            self.q_current = _given(values, Register.COMMAND_Q_CURRENT, 0.0)
        elif mode != Mode.BRAKE:
            return  # modes the emulator does not have (PWM, VOLTAGE, ...) change nothing
        self.mode = mode

    def watchdog_deadline(self) -> float:
        """When the position-mode watchdog fires [s]; inf when it cannot."""
        if self.mode != Mode.POSITION or not (self.watchdog > 0 and math.isfinite(self.watchdog)):
            return math.inf
        return self.last_command + self.watchdog


def _given(values: dict[int, Any], register: Register, default: float) -> float:
    value = values.get(register)
    return default if value is None else float(value)


class MoteusEmulator(EmulatorCore):
    """Two emulated moteus controllers and the plant they sit on, on explicit times [s]."""

    config_type = MoteusEmulatorConfig
    config: MoteusEmulatorConfig

    def set_up(self, rng_seed: int | None) -> None:
        """The wheel's and the pendulum's controllers and the garbage."""
        cfg = self.config
        if cfg.wheel_node == cfg.pendulum_node:
            raise ValueError("the wheel and the pendulum encoder need different moteus ids")
        self.wheel = MoteusController(cfg.wheel_node, has_motor=True)
        self.pendulum = MoteusController(cfg.pendulum_node, has_motor=False)
        self.controllers = {c.node: c for c in (self.wheel, self.pendulum)}
        self._garbage = MoteusGarbage(self.controllers, seed=rng_seed)
        self._layouts: dict[tuple[tuple[int, int], ...], ReplyLayout] = {}
        self._parsed: dict[bytes, Any] = {}
        """Frames parsed lately, by their bytes: the host's queries repeat byte for byte."""
        self._measured: tuple[float | None, tuple[float, float]] | None = None

    def describe(self) -> str:
        """One line for ``rwp-twin emulate``'s start message."""
        cfg = self.config
        return (f"moteus controller {cfg.wheel_node} (wheel) and {cfg.pendulum_node} "
                "(pendulum encoder), CAN-FD")  # fmt: skip

    # --- time and physics -----------------------------------------------------------

    def next_wakeup(self) -> float:
        """The earliest time anything is due [s]: a delayed reply, garbage, the watchdog, the
        firmware's next step."""
        return min(self.next_frame_due(), self.wheel.watchdog_deadline(), self.firmware_due())

    def powered(self) -> bool:
        """Whether the wheel's controller is in POSITION or CURRENT mode."""
        return self.wheel.mode in _POWERED

    def motor_current(self) -> float:
        """The current the wheel's controller makes now [A], twin direction."""
        return self.config.wheel_sign * self._drive_current()

    def _drive_current(self) -> float:
        cfg, wheel = self.config, self.wheel
        limit = cfg.current_limit
        if wheel.mode == Mode.CURRENT:
            return max(-limit, min(limit, wheel.q_current))
        if wheel.mode != Mode.POSITION:
            return 0.0
        position, velocity = self._raw(wheel)
        torque = wheel.feedforward
        if math.isfinite(wheel.position):
            torque += wheel.kp_scale * cfg.position_kp * (wheel.position - position)
        torque += wheel.kd_scale * cfg.position_kd * (wheel.velocity - velocity)
        if math.isfinite(wheel.maximum_torque):
            torque = max(-wheel.maximum_torque, min(wheel.maximum_torque, torque))
        return max(-limit, min(limit, torque / cfg.torque_constant))

    def _raw(self, controller: MoteusController) -> tuple[float, float]:
        """(position [rev], velocity [rev/s]) the controller's encoder reads now."""
        if self._frozen is not None:
            return self._frozen[controller.node]
        cfg, x = self.config, self.plant.state
        # One encoder reading per plant step (a reply reads it several times).
        if self._measured is None or self._measured[0] != self._plant_time:
            self._measured = (self._plant_time, self.plant.measure())
        y_theta, y_wheel = self._measured[1]
        if controller is self.wheel:
            return ((cfg.wheel_sign * y_wheel + cfg.wheel_offset) / TAU,
                    cfg.wheel_sign * x[2] / TAU)  # fmt: skip
        return ((cfg.pendulum_sign * y_theta + cfg.pendulum_offset) / TAU,
                cfg.pendulum_sign * x[3] / TAU)  # fmt: skip

    # --- frames in ------------------------------------------------------------------

    def handle(self, message: can.Message, now: float) -> None:
        """A frame seen on the bus at ``now`` [s]: act on its writes, answer its query."""
        self.advance_plant(now)
        counters = self.stats.received
        if message.is_error_frame or message.is_remote_frame or not message.is_fd:
            counters.malformed["not_fd"] += 1
            return
        arbitration_id = message.arbitration_id
        destination, source = arbitration_id & 0x7F, (arbitration_id >> 8) & 0x7F
        controller = self.controllers.get(destination)
        if arbitration_id >> 16 or controller is None:
            counters.ignored["not_for_us"] += 1  # our replies echoed, other devices' frames
            return
        data = bytes(message.data)
        parsed = self._parsed.get(data)
        if parsed is None:
            try:
                parsed = parse_bounded(data)
            except Exception:  # struct.error, RuntimeError, ValueError: bad or endless subframes
                counters.malformed["bad_subframe"] += 1
                return
            if len(self._parsed) >= _PARSED_KEPT:
                self._parsed.clear()
            self._parsed[data] = parsed
        counters.decoded += 1
        mode = parsed.command.get(Register.MODE)
        if mode is not None:
            was = self.powered()
            controller.write(int(mode), parsed.command, self.config.watchdog_timeout, now)
            self.advance_plant(now)
            if self.powered() and not was:
                self.mark_enabled(now)
        if arbitration_id & REPLY_BIT:
            self.queue(self._reply(controller, parsed.query, source), "reply", now)

    # --- frames out -----------------------------------------------------------------

    def update(self, now: float) -> None:
        """Advance to ``now`` [s]: physics, the watchdog, faults, garbage."""
        self.advance_plant(now)
        deadline = self.wheel.watchdog_deadline()
        if now > deadline:
            self.wheel.mode = Mode.TIMEOUT
            self.stats.watchdog_trips += 1
            self.stats.watchdog_overshoot.append(now - deadline)
        self.apply_faults(now)
        self.send_accelerometers(now)
        self.send_garbage(now)

    def raise_error(self, now: float) -> None:
        """``--error-after``: the wheel's controller faults (33 MOTOR_DRIVER_FAULT)."""
        self.wheel.mode, self.wheel.fault = Mode.FAULT, DRIVER_FAULT

    def encoder_snapshot(self) -> dict[int, tuple[float, float]]:
        """Each controller's (position [rev], velocity [rev/s]) now."""
        return {node: self._raw(c) for node, c in self.controllers.items()}

    def _registers(self, controller: MoteusController) -> dict[int, float]:
        """What the controller can report, in moteus's units."""
        position, velocity = self._raw(controller)
        wheel = controller is self.wheel
        flowing = self.config.wheel_sign * self.last_current if wheel else 0.0  # drive direction
        commanded = self.drive_target(self._drive_current()) if wheel else 0.0
        k = self.config.torque_constant
        return {
            Register.MODE: controller.mode,
            Register.POSITION: position,
            Register.VELOCITY: velocity,
            Register.TORQUE: flowing * k,
            Register.Q_CURRENT: flowing,
            Register.D_CURRENT: 0.0,
            Register.MOTOR_TEMPERATURE: self.config.temperature,
            Register.TRAJECTORY_COMPLETE: 0,
            Register.HOME_STATE: 0,
            Register.VOLTAGE: self.config.voltage,
            Register.TEMPERATURE: self.config.temperature,
            Register.FAULT: controller.fault,
            Register.CONTROL_TORQUE: commanded * k,
        }

    def _reply(
        self, controller: MoteusController, query: list[tuple[int, int]], host: int
    ) -> can.Message:
        """The reply frame: each queried register at its resolution, scaled as the package
        documents (its layout made once per query by moteus's writer, :func:`reply_layout`)."""
        key = tuple(query)
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = reply_layout(query, set(self._registers(controller)))
        values = self._registers(controller)
        payload = bytearray(layout.template)
        for offset, register, resolution, scale, _ in layout.fields:
            raw = mp.saturate(values[register], resolution, scale)
            struct.pack_into(mp.TYPES[resolution].format, payload, offset, raw)
        return fd_frame(reply_id(controller.node, host), bytes(payload))

    # --- summary --------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Plain data: frames, faults, each controller's mode and fault, the plant."""
        return {
            "protocol": "moteus",
            **self.common_summary(),
            "axes": {
                str(node): {
                    "state": Mode(c.mode).name,
                    "errors": c.fault,
                    "commands": dict(c.handled),
                }
                for node, c in self.controllers.items()
            },
        }


def emulator_for_rig(
    rig: Rig, faults: Any = None, rng_seed: int | None = None, **overrides: Any
) -> MoteusEmulator:
    """The emulated moteus controllers that serve ``rig`` (the registry's entry)."""
    return MoteusEmulator.for_rig(rig, faults, rng_seed, **overrides)
