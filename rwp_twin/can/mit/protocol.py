"""MIT-mode actuators (CubeMars AK): the host side, torque only, in SI units.

The twin sends each tick one command with kp = kd = 0 and the feed-forward torque
k·I (k the rig's torque constant: N·m at the output shaft per ampere of the twin's
current); the actuator answers every frame with its position, velocity, torque,
temperature and error code. The pendulum's actuator gets a zero command every tick
(with kp = kd = 0 it makes no torque in either mode) and answers likewise.

MIT mode has no status word: whether an actuator is in motor mode is what the twin
last told it (enter on arming, exit on the way out), acknowledged by its next reply;
the drive-side watchdog (the actuator's CAN timeout, ``[wheel] watchdog_timeout``)
cannot be read back either, so when the twin has sent nothing for longer than that
time it takes the actuator to have left motor mode (``TIMED_OUT``), and the next reply
says so. The 16-bit position spans only ±12.5 rad: the twin unwraps it (a jump of
more than half the span between replies is a wrap), so the wheel's angle runs on over
many turns.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TYPE_CHECKING

import can

from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.mit.codec import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    HOST_ID,
    MODELS,
    NODE_IDS,
    REPLY_LENGTHS,
    MitCommand,
    MitModel,
    describe_mit_error,
    frame,
    pack_command,
    quantise_torque,
    unpack_reply,
)
from rwp_twin.can.protocol import (
    CurrentEstimate,
    Decoded,
    DriveStatus,
    EncoderEstimate,
    FeedbackEvent,
    Ignored,
)
from rwp_twin.can.startup import StartupStep

if TYPE_CHECKING:
    from rwp_twin.can.rig import Rig

REST, MOTOR_MODE, TIMED_OUT = 0, 1, 2
"""What the twin takes an actuator's state to be."""
STATE_NAMES = {REST: "REST", MOTOR_MODE: "MOTOR_MODE", TIMED_OUT: "TIMED_OUT"}
_ZERO = MitCommand(0.0, 0.0, 0.0, 0.0, 0.0)


class MitProtocol:
    """Host side of MIT-mode actuators: ``models`` maps each node to its model."""

    name = "mit"
    synchronous = True

    def __init__(
        self,
        models: dict[int, MitModel],
        torque_constant: float,
        watchdog_timeout: float,
        *,
        wheel: int | None = None,
        pendulum: int | None = None,
    ) -> None:
        for node in models:
            if node not in NODE_IDS:
                raise CanConfigError(f"MIT-mode id {node} is outside 1..127")
        if not (math.isfinite(torque_constant) and torque_constant > 0):
            raise CanConfigError(f"torque constant must be positive, got {torque_constant!r}")
        self.models = dict(models)
        self.torque_constant = torque_constant
        self.watchdog_timeout = watchdog_timeout
        self.wheel, self.pendulum = wheel, pendulum
        self.state = dict.fromkeys(self.models, REST)
        """What the twin takes each actuator's state to be."""
        self._turns: dict[int, tuple[float, int]] = {}
        self._commanded = False
        self._last_cycle: float | None = None

    # --- frames in ------------------------------------------------------------------

    def decode(self, message: can.Message) -> Decoded:
        """Status, encoder and torque of a reply; raises MalformedFrame if bad."""
        if message.is_error_frame:
            raise MalformedFrame("error_frame")
        if message.is_extended_id:
            raise MalformedFrame("extended_id", f"0x{message.arbitration_id:x}")
        if message.is_fd:
            raise MalformedFrame("fd_frame", f"0x{message.arbitration_id:x}")
        if message.is_remote_frame:
            raise MalformedFrame("remote_frame", f"0x{message.arbitration_id:x}")
        if message.arbitration_id != HOST_ID:
            return _HOST_COMMAND  # a command to an actuator (ours echoed, or another host's)
        data = bytes(message.data)
        if len(data) not in REPLY_LENGTHS:
            raise MalformedFrame("wrong_dlc", f"reply with {len(data)} bytes")
        node = data[0]
        model = self.models.get(node)
        if model is None:
            raise MalformedFrame("unknown_node", f"node {node}")
        reply = unpack_reply(model, data)
        t, state = message.timestamp, self.state[node]
        position = self._unwrapped(node, model, reply.position)
        k = self.torque_constant
        return (
            DriveStatus(node, t, state, STATE_NAMES[state], state == MOTOR_MODE, reply.error),
            EncoderEstimate(node, t, position, reply.velocity),
            CurrentEstimate(node, t, reply.torque / k, reply.torque / k),
        )

    def _unwrapped(self, node: int, model: MitModel, position: float) -> float:
        span = 2.0 * model.position
        last = self._turns.get(node)
        turns = 0
        if last is not None:
            turns = last[1]
            jump = position - last[0]
            if jump > span / 2:
                turns -= 1
            elif jump < -span / 2:
                turns += 1
        self._turns[node] = (position, turns)
        return position + turns * span

    # --- frames out -----------------------------------------------------------------

    def connect_steps(self) -> list[StartupStep]:
        """None: an actuator answers from power-on."""
        return []

    def startup_steps(
        self, node: int, current_limit: float, speed_limit: float
    ) -> list[StartupStep]:
        """Enter motor mode, acknowledged by the next reply free of errors.

        The limits are the twin's own: MIT mode has no current or speed limit to set
        (the rig file checks them against the model's ranges)."""

        def answered(event: FeedbackEvent) -> bool | str | None:
            if not (isinstance(event, DriveStatus) and event.node == node):
                return None
            if event.errors:
                return f"error {event.errors} {describe_mit_error(event.errors)}"
            return event.enabled or None

        self.state[node] = MOTOR_MODE
        return [StartupStep("enter motor mode", (frame(node, ENTER_MOTOR_MODE),), answered,
                            "answer in motor mode")]  # fmt: skip

    def cycle_frames(self, now: float) -> list[can.Message]:
        """A zero command to each actuator that no command reached this tick; and the
        watchdog's verdict: silent longer than the CAN timeout, the wheel left motor mode."""
        last, self._last_cycle = self._last_cycle, now
        wheel = self.wheel
        if (last is not None and self.watchdog_timeout > 0 and wheel is not None
                and now - last > self.watchdog_timeout and self.state[wheel] == MOTOR_MODE):
            self.state[wheel] = TIMED_OUT
        commanded, self._commanded = self._commanded, False
        frames = []
        for node in (wheel, self.pendulum):
            if node is None or (node == wheel and commanded):
                continue
            frames.append(frame(node, pack_command(self.models[node], _ZERO)))
        return frames

    def current_frame(self, node: int, current: float) -> can.Message:
        """kp = kd = 0, feed-forward torque k·``current`` [A → N·m]."""
        torque = self.torque_constant * current
        if node == self.wheel:
            self._commanded = True
        return frame(node, pack_command(self.models[node], MitCommand(0.0, 0.0, 0.0, 0.0,
                                                                      torque)))

    def as_sent(self, current: float) -> float:
        """``current`` [A] as the 12-bit torque field carries it (the wheel's model)."""
        if self.wheel is None:
            return current
        k = self.torque_constant
        return quantise_torque(self.models[self.wheel], k * current) / k

    def shutdown_frames(self, node: int, estop: bool = False) -> list[can.Message]:
        """Zero torque, then exit motor mode (MIT mode has no other stop)."""
        self.state[node] = REST
        return [self.current_frame(node, 0.0), frame(node, EXIT_MOTOR_MODE)]

    def identity_requests(self, node: int) -> list[tuple[str, can.Message, int, int]]:
        """None: can-check listens only, and an actuator sends nothing unasked."""
        return []

    def describe_errors(self, errors: int) -> str:
        """The name of a CubeMars error code."""
        return describe_mit_error(errors)


_HOST_COMMAND = Ignored("host_command")


def protocol_for_rig(rig: Rig, nodes: Iterable[int] | None = None) -> MitProtocol:
    """The MIT-mode protocol of ``rig``: each node's model, the torque constant, the
    actuator's CAN timeout; ``nodes`` (can-check: every id) take the wheel's model."""
    wheel = MODELS[rig.wheel.model or ""]
    models = {rig.wheel.node: wheel, rig.pendulum.node: MODELS[rig.pendulum.model or ""]}
    for node in nodes or ():
        models.setdefault(node, wheel)
    return MitProtocol(
        models,
        rig.wheel.torque_constant,
        rig.wheel.watchdog_timeout,
        wheel=rig.wheel.node,
        pendulum=rig.pendulum.node,
    )
