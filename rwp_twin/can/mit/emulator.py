"""Emulated MIT-mode actuators (CubeMars AK) with the simulated plant behind them.

Actuator ``wheel_node`` spins the wheel; actuator ``pendulum_node`` sits on the
pendulum's pivot as its encoder (its motor is not emulated: it makes no torque). Each
answers every frame addressed to it with a reply to the host (id 0): enter and exit
motor mode, zero the position, and the packed command, which in motor mode makes
τ = t_ff + kp·(p − p_meas) + kd·(v − v_meas), clamped to the model's torque range and
the drive's current limit. The CAN timeout (``watchdog_timeout``): with no frame for
that long in motor mode the actuator falls back to rest (zero torque), silently, as MIT
mode has no way to say so. Positions are reported wrapped into the model's ±12.5 rad.

The plant, the operator's hold, the fault injection (silence, drop, latency, frozen
encoders, a raised error 2 OVER_CURRENT that stops the motor, garbage) and the serving
loop are the ones every family shares (:mod:`rwp_twin.can.emulator_core`); "powered"
means the wheel's actuator is in motor mode.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can

from rwp_twin.can.emulator_core import EmulatedRig, EmulatorCore
from rwp_twin.can.mit.codec import (
    HOST_ID,
    MODELS,
    SPECIAL_FRAMES,
    MitCommand,
    MitModel,
    MitReply,
    frame,
    pack_reply,
    unpack_command,
    wrap_position,
)
from rwp_twin.can.mit.garbage import MitGarbage
from rwp_twin.can.rig import Rig

OVER_CURRENT = 2
"""The error ``--error-after`` raises."""


@dataclass(frozen=True)
class MitEmulatorConfig(EmulatedRig):
    """How the emulated actuators are set up; :meth:`from_rig` fills it from a rig file.

    The shared fields are :class:`~rwp_twin.can.emulator_core.EmulatedRig`'s;
    ``watchdog_timeout`` is the actuator's CAN timeout (0 = off); ``encoder_period`` and
    ``heartbeat_period`` are not used (an actuator sends only replies).
    """

    family: ClassVar[str] = "MIT-mode"

    wheel_node: int = 1
    pendulum_node: int = 2
    wheel_model: str = "AK80-9"
    pendulum_model: str = "AK80-9"
    current_limit: float = 5.0
    """The drive's current limit [A]."""
    temperature: int = 30
    """Temperature it reports [°C]."""

    @classmethod
    def own_values(cls, rig: Rig) -> dict[str, Any]:
        """Both models and the wheel's current limit."""
        return {"wheel_model": rig.wheel.model, "pendulum_model": rig.pendulum.model,
                "current_limit": rig.wheel.current_limit}  # fmt: skip


@dataclass
class MitActuator:
    """One emulated actuator's state (SI at the output shaft)."""

    node: int
    model: MitModel
    motor_mode: bool = False
    command: MitCommand = field(default_factory=lambda: MitCommand(0.0, 0.0, 0.0, 0.0, 0.0))
    zero: float = 0.0
    """The raw angle [rad] its zero was set at."""
    error: int = 0
    last_frame: float = 0.0
    handled: Counter[str] = field(default_factory=Counter)

    def watchdog_deadline(self, timeout: float) -> float:
        """When the CAN timeout puts it to rest [s]; inf when it cannot."""
        if not self.motor_mode or timeout <= 0:
            return float("inf")
        return self.last_frame + timeout


class MitEmulator(EmulatorCore):
    """Two emulated MIT-mode actuators and the plant they sit on, on explicit times [s]."""

    config_type = MitEmulatorConfig
    config: MitEmulatorConfig

    def set_up(self, rng_seed: int | None) -> None:
        """The wheel's and the pendulum's actuators and the garbage."""
        cfg = self.config
        if cfg.wheel_node == cfg.pendulum_node:
            raise ValueError("the wheel and the pendulum encoder need different CAN ids")
        for name in (cfg.wheel_model, cfg.pendulum_model):
            if name not in MODELS:
                raise ValueError(f"unknown MIT-mode model {name!r} (known: {', '.join(MODELS)})")
        self.wheel = MitActuator(cfg.wheel_node, MODELS[cfg.wheel_model])
        self.pendulum = MitActuator(cfg.pendulum_node, MODELS[cfg.pendulum_model])
        self.actuators = {a.node: a for a in (self.wheel, self.pendulum)}
        self._garbage = MitGarbage({n: a.model for n, a in self.actuators.items()}, rng_seed)

    def describe(self) -> str:
        """One line for ``rwp-twin emulate``'s start message."""
        w, p = self.wheel, self.pendulum
        return (f"MIT-mode {w.model.name} id {w.node} (wheel) and {p.model.name} id {p.node} "
                "(pendulum encoder)")  # fmt: skip

    # --- time and physics -----------------------------------------------------------

    def next_wakeup(self) -> float:
        """The earliest time anything is due [s]: a delayed reply, garbage, the timeout, the
        firmware's next step."""
        return min(self.next_frame_due(),
                   self.wheel.watchdog_deadline(self.config.watchdog_timeout),
                   self.firmware_due())  # fmt: skip

    def powered(self) -> bool:
        """Whether the wheel's actuator is in motor mode."""
        return self.wheel.motor_mode

    def motor_current(self) -> float:
        """The current the wheel's actuator makes now [A], twin direction."""
        return self.config.wheel_sign * self._drive_current()

    def _drive_current(self) -> float:
        wheel, cfg = self.wheel, self.config
        if not wheel.motor_mode:
            return 0.0
        position, velocity = self._raw(wheel)
        c = wheel.command
        torque = c.torque + c.kp * (c.position - position) + c.kd * (c.velocity - velocity)
        limit = wheel.model.torque
        torque = max(-limit, min(limit, torque))
        current = torque / cfg.torque_constant
        return max(-cfg.current_limit, min(cfg.current_limit, current))

    def _raw(self, actuator: MitActuator) -> tuple[float, float]:
        """(position [rad] from its zero, velocity [rad/s]) its encoder reads now."""
        if self._frozen is not None:
            return self._frozen[actuator.node]
        cfg, x = self.config, self.plant.state
        y_theta, y_wheel = self.plant.measure()
        if actuator is self.wheel:
            return (cfg.wheel_sign * y_wheel + cfg.wheel_offset - actuator.zero,
                    cfg.wheel_sign * x[2])  # fmt: skip
        return (cfg.pendulum_sign * y_theta + cfg.pendulum_offset - actuator.zero,
                cfg.pendulum_sign * x[3])  # fmt: skip

    # --- frames in ------------------------------------------------------------------

    def handle(self, message: can.Message, now: float) -> None:
        """A frame seen on the bus at ``now`` [s]: act on it, answer it."""
        self.advance_plant(now)
        counters = self.stats.received
        if message.is_error_frame or message.is_extended_id or message.is_fd:
            counters.malformed["not_classic"] += 1
            return
        actuator = self.actuators.get(message.arbitration_id)
        if actuator is None or message.is_remote_frame:
            counters.ignored["not_for_us"] += 1  # replies echoed (id 0), other actuators
            return
        data = bytes(message.data)
        if len(data) != 8:
            counters.malformed["wrong_dlc"] += 1
            return
        counters.decoded += 1
        was = self.powered()
        actuator.last_frame = now
        special = SPECIAL_FRAMES.get(data)
        if special is not None:
            actuator.handled[special] += 1
            self._special(actuator, special)
        else:
            actuator.handled["command"] += 1
            if actuator.motor_mode:
                actuator.command = unpack_command(actuator.model, data)
        self.advance_plant(now)
        if self.powered() and not was:
            self.mark_enabled(now)
        self.queue(self._reply(actuator), "reply", now)

    def _special(self, actuator: MitActuator, name: str) -> None:
        if name == "enter_motor_mode":
            actuator.motor_mode, actuator.error = True, 0
            actuator.command = MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)
        elif name == "exit_motor_mode":
            actuator.motor_mode = False
        else:  # zero_position: here is 0 from now on
            position, _ = self._raw(actuator)
            actuator.zero += position

    # --- frames out -----------------------------------------------------------------

    def update(self, now: float) -> None:
        """Advance to ``now`` [s]: physics, the CAN timeout, faults, garbage."""
        self.advance_plant(now)
        deadline = self.wheel.watchdog_deadline(self.config.watchdog_timeout)
        if now > deadline:
            self.wheel.motor_mode = False
            self.stats.watchdog_trips += 1
            self.stats.watchdog_overshoot.append(now - deadline)
        self.apply_faults(now)
        self.send_accelerometers(now)
        self.send_garbage(now)

    def raise_error(self, now: float) -> None:
        """``--error-after``: the wheel's actuator reports OVER_CURRENT and stops."""
        self.wheel.error, self.wheel.motor_mode = OVER_CURRENT, False

    def encoder_snapshot(self) -> dict[int, tuple[float, float]]:
        """Each actuator's (position [rad], velocity [rad/s]) now."""
        return {node: self._raw(a) for node, a in self.actuators.items()}

    def _reply(self, actuator: MitActuator) -> can.Message:
        position, velocity = self._raw(actuator)
        wheel = actuator is self.wheel
        # The torque the command makes (its current loop is fast): what the twin just sent.
        flowing = self._drive_current() if wheel else 0.0
        reply = MitReply(
            actuator.node,
            wrap_position(actuator.model, position),
            velocity,
            flowing * self.config.torque_constant,
            self.config.temperature,
            actuator.error,
        )
        return frame(HOST_ID, pack_reply(actuator.model, reply))

    # --- summary --------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Plain data: frames, faults, each actuator's mode and error, the plant."""
        return {
            "protocol": "mit",
            **self.common_summary(),
            "axes": {
                str(node): {
                    "model": a.model.name,
                    "state": "MOTOR_MODE" if a.motor_mode else "REST",
                    "errors": a.error,
                    "commands": dict(a.handled),
                }
                for node, a in self.actuators.items()
            },
        }


def emulator_for_rig(
    rig: Rig, faults: Any = None, rng_seed: int | None = None, **overrides: Any
) -> MitEmulator:
    """The emulated MIT-mode actuators that serve ``rig`` (the registry's entry)."""
    return MitEmulator.for_rig(rig, faults, rng_seed, **overrides)
