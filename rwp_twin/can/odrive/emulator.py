"""An emulated ODrive rig on a CAN bus: two axes with the simulated plant behind them.

Node ``wheel_node`` is the motor's axis (torque mode, current limit, watchdog,
Estop, Clear_Errors, cyclic heartbeat and encoder estimates); node
``pendulum_node`` is an encoder-only axis that reports the pendulum angle.
Both report in the protocol's units with the rig's signs and offsets, so the
host has to undo them exactly as on a real rig.

The plant, the operator's hold of the pendulum, the fault injection and the
serving loop are the ones every emulated family shares
(:mod:`rwp_twin.can.emulator_core`); "powered" here means the wheel's axis is
in CLOSED_LOOP_CONTROL, and fault times count from its first entry there.
:class:`OdriveEmulator` is pure logic on explicit times (tests step it with
no bus); :func:`rwp_twin.can.emulator_core.run_emulator` serves it on a bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from rwp_twin.can.emulator_core import Cyclic, EmulatedRig, EmulatorCore, FaultPlan
from rwp_twin.can.errors import MalformedFrame
from rwp_twin.can.odrive.axis import OdriveAxis
from rwp_twin.can.odrive.garbage import GarbageGenerator
from rwp_twin.can.odrive.protocol import DRIVE, TAU, OdriveCodec, OdriveFrame
from rwp_twin.can.rig import Rig
from rwp_twin.can.transport import BusConfig

DEFAULT_BUS = BusConfig("udp_multicast", "239.74.163.2", options={"port": 43113})
"""The bus ``rwp-twin emulate`` serves by default (hardware/emulated-odrive.toml's)."""


@dataclass(frozen=True)
class EmulatorConfig(EmulatedRig):
    """How the emulated ODrive axes are set up; the defaults are hardware/emulated-odrive.toml.

    The shared fields are :class:`~rwp_twin.can.emulator_core.EmulatedRig`'s (for the
    wheel's axis "powered" = CLOSED_LOOP_CONTROL); ODrive's own are the cyclic
    ``Get_Torques`` and ``Get_Error``.
    """

    torques_period: float = 0.001
    errors_period: float = 0.0
    """Cyclic message periods [s]; 0 = not sent (torques on: the host's round-trip figure)."""

    @classmethod
    def own_values(cls, rig: Rig) -> dict[str, Any]:
        """The torques and errors periods of ``rig``'s ``[messages]``."""
        return {"torques_period": rig.messages.torques, "errors_period": rig.messages.errors}


class OdriveEmulator(EmulatorCore):
    """Two emulated ODrive axes and the plant they sit on, on explicit times [s].

    Made as every family's emulator is: ``OdriveEmulator(params, config, faults,
    rng_seed=..., plant_options=...)`` (:class:`~rwp_twin.can.emulator_core.EmulatorCore`).
    """

    config_type = EmulatorConfig
    config: EmulatorConfig

    def set_up(self, rng_seed: int | None) -> None:
        """The axes, their codec and their timers (the core's ``__init__`` calls it)."""
        cfg = self.config
        if cfg.wheel_node == cfg.pendulum_node:
            raise ValueError("the wheel and the pendulum encoder need different node ids")
        self.codec = OdriveCodec()
        self.wheel = OdriveAxis(
            cfg.wheel_node, cfg.torque_constant, watchdog_timeout=cfg.watchdog_timeout
        )
        self.pendulum = OdriveAxis(cfg.pendulum_node, cfg.torque_constant, has_motor=False)
        self.axes = {cfg.wheel_node: self.wheel, cfg.pendulum_node: self.pendulum}
        self._garbage = GarbageGenerator(self.axes, seed=rng_seed)
        self._encoder = Cyclic(cfg.encoder_period)
        self._heartbeat = Cyclic(cfg.heartbeat_period)
        self._torques = Cyclic(cfg.torques_period)
        self._errors = Cyclic(cfg.errors_period)

    # --- time ---------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin at ``now`` [s]: the first cyclic frames are due at once."""
        super().start(now)
        for timer in (self._encoder, self._heartbeat, self._torques, self._errors):
            timer.due = now

    def next_wakeup(self) -> float:
        """The earliest time anything is due [s]."""
        times = [
            t.due
            for t in (self._encoder, self._heartbeat, self._torques, self._errors)
            if t.period > 0
        ]
        times.append(self.next_frame_due())
        times.append(self.firmware_due())
        if self.wheel.closed_loop and self.wheel.watchdog_timeout > 0:
            times.append(self.wheel.last_fed + self.wheel.watchdog_timeout)
        return min(times)

    # --- physics ------------------------------------------------------------------

    def powered(self) -> bool:
        """Whether the wheel's axis is in closed loop."""
        return bool(self.wheel.closed_loop)

    def motor_current(self) -> float:
        """The current the wheel's axis makes now [A], twin direction."""
        sign = self.config.wheel_sign
        return sign * self.wheel.motor_current(sign * self.plant.state[2] / TAU)

    # --- frames in ----------------------------------------------------------------

    def handle(self, message: can.Message, now: float) -> None:
        """A frame seen on the bus at ``now`` [s]: act on host commands, answer requests."""
        self.advance_plant(now)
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
            self.mark_enabled(now)

    def _reply(self, frame: OdriveFrame, axis: OdriveAxis, now: float) -> None:
        builders: dict[str, Callable[[OdriveAxis], can.Message]] = {
            "Heartbeat": self._heartbeat_frame,
            "Get_Encoder_Estimates": self._encoder_frame,
            "Get_Error": self._error_frame,
            "Get_Torques": self._torques_frame,
        }
        if frame.name in builders:
            self.queue(builders[frame.name](axis), frame.name, now)

    # --- frames out ---------------------------------------------------------------

    def update(self, now: float) -> None:
        """Advance to ``now`` [s]: physics, watchdog, faults, cyclic frames due."""
        self.advance_plant(now)
        fed = self.wheel.last_fed
        if self.wheel.check_watchdog(now):
            self.stats.watchdog_trips += 1
            self.stats.watchdog_overshoot.append(now - fed - self.wheel.watchdog_timeout)
        self.apply_faults(now)
        if self._encoder.fire(now):
            for axis in self.axes.values():
                self.queue(self._encoder_frame(axis), "Get_Encoder_Estimates", now)
        if self._heartbeat.fire(now):
            for axis in self.axes.values():
                self.queue(self._heartbeat_frame(axis), "Heartbeat", now)
        if self._torques.fire(now):
            self.queue(self._torques_frame(self.wheel), "Get_Torques", now)
        if self._errors.fire(now):
            for axis in self.axes.values():
                self.queue(self._error_frame(axis), "Get_Error", now)
        self.send_accelerometers(now)
        self.send_garbage(now)

    def raise_error(self, now: float) -> None:
        """``--error-after``: the wheel's axis raises ``error_bits`` and disarms."""
        self.wheel.raise_error(self.faults.error_bits)

    def encoder_snapshot(self) -> dict[int, dict[str, float]]:
        """Each axis's encoder estimates now."""
        return {n: self._encoder_values(a) for n, a in self.axes.items()}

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
        target = 0.0
        if axis is self.wheel:
            k = axis.torque_constant
            target = self.drive_target(axis.torque_setpoint(velocity) / k) * k if k else 0.0
        flowing = self.config.wheel_sign * self.last_current if axis is self.wheel else 0.0
        return self.codec.encode(
            axis.node,
            "Get_Torques",
            {"torque_target": target, "torque_estimate": flowing * axis.torque_constant},
        )

    # --- summary ------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Plain data: frames sent and received, faults, final state of axes and plant."""
        return {
            **self.common_summary(),
            "encoder_skipped": self._encoder.skipped,
            "axes": {
                str(node): {
                    "state": self.codec.state_name(axis.state),
                    "errors": axis.active_errors | axis.disarm_reason,
                    "commands": dict(axis.handled),
                }
                for node, axis in self.axes.items()
            },
        }


def emulator_for_rig(
    rig: Rig, faults: FaultPlan | None = None, rng_seed: int | None = None, **overrides: Any
) -> OdriveEmulator:
    """The emulated ODrive axes that serve ``rig`` (the registry's entry for ``odrive``)."""
    return OdriveEmulator.for_rig(rig, faults, rng_seed, **overrides)
