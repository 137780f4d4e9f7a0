"""MIT-mode frames: the packed command and reply, the special frames, the per-model ranges.

The frame layout of the MIT Mini Cheetah motor controller, which the CubeMars AK series
(and its clones) speak in their "MIT mode", on classic CAN at 1 Mbit/s:

- command, id = the actuator's CAN id, 8 bytes: position 16 bits, velocity 12, kp 12,
  kd 12, feed-forward torque 12, big-endian bit-packed, each an unsigned fraction of
  its model's range [low, high];
- reply, id = the host's (0), 8 bytes: the actuator's id, position 16 bits, velocity
  12, torque 12, temperature (°C, signed byte), error code (CubeMars; the original
  controller's 6-byte reply has neither);
- enter motor mode ``FF FF FF FF FF FF FF FC``, exit ``… FD``, zero the position
  ``… FE``.

Fractions are rounded to the nearest step both ways (a firmware that truncates differs
by one step). All values in SI at the output shaft: rad, rad/s, N·m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import can

HOST_ID = 0
"""The CAN id replies are sent to (the actuators' "master id")."""
NODE_IDS = range(1, 128)
"""Actuator ids the twin may address (0 is the host's)."""
SPECIAL_PREFIX = b"\xff" * 7
ENTER_MOTOR_MODE = SPECIAL_PREFIX + b"\xfc"
EXIT_MOTOR_MODE = SPECIAL_PREFIX + b"\xfd"
ZERO_POSITION = SPECIAL_PREFIX + b"\xfe"
SPECIAL_FRAMES: Mapping[bytes, str] = {
    ENTER_MOTOR_MODE: "enter_motor_mode",
    EXIT_MOTOR_MODE: "exit_motor_mode",
    ZERO_POSITION: "zero_position",
}
"""The three special payloads by name."""
REPLY_LENGTHS = (6, 8)
"""Reply payload lengths: the original controller's 6, CubeMars's 8 bytes."""

ERROR_NAMES: Mapping[int, str] = {
    1: "OVER_TEMPERATURE",
    2: "OVER_CURRENT",
    3: "OVER_VOLTAGE",
    4: "UNDER_VOLTAGE",
    5: "ENCODER_FAULT",
    6: "MOSFET_OVER_TEMPERATURE",
    7: "MOTOR_STALL",
}
"""CubeMars's error codes of the reply's last byte (0 = none)."""


@dataclass(frozen=True)
class MitModel:
    """One actuator model's ranges in MIT mode (symmetric: −x..x), at the output shaft."""

    name: str
    velocity: float
    """Velocity range [rad/s]."""
    torque: float
    """Torque range [N·m]."""
    position: float = 12.5
    """Position range [rad]."""
    kp: float = 500.0
    """kp range 0..kp [N·m/rad]."""
    kd: float = 5.0
    """kd range 0..kd [N·m·s/rad]."""


MODELS: Mapping[str, MitModel] = {
    m.name: m
    for m in (
        MitModel("AK10-9", velocity=50.0, torque=65.0),
        MitModel("AK60-6", velocity=45.0, torque=15.0),
        MitModel("AK70-10", velocity=50.0, torque=25.0),
        MitModel("AK80-6", velocity=76.0, torque=12.0),
        MitModel("AK80-9", velocity=50.0, torque=18.0),
        MitModel("AK80-64", velocity=8.0, torque=144.0),
    )
}
"""The models a rig file may name (CubeMars's MIT-mode ranges)."""


def to_uint(value: float, low: float, high: float, bits: int) -> int:
    """``value`` clamped to [low, high] as the nearest of 2^bits steps."""
    steps = (1 << bits) - 1
    clamped = max(low, min(high, value))
    return round((clamped - low) * steps / (high - low))


def from_uint(raw: int, low: float, high: float, bits: int) -> float:
    """The value a ``bits``-bit fraction of [low, high] stands for."""
    return low + raw * (high - low) / ((1 << bits) - 1)


def quantise_torque(model: MitModel, torque: float) -> float:
    """``torque`` [N·m] as the 12-bit field carries it."""
    return from_uint(to_uint(torque, -model.torque, model.torque, 12), -model.torque,
                     model.torque, 12)  # fmt: skip


@dataclass(frozen=True)
class MitCommand:
    """A decoded command: targets, gains and feed-forward torque (SI)."""

    position: float
    velocity: float
    kp: float
    kd: float
    torque: float


@dataclass(frozen=True)
class MitReply:
    """A decoded reply (SI); ``temperature`` and ``error`` are 0 in a 6-byte reply."""

    node: int
    position: float
    velocity: float
    torque: float
    temperature: int = 0
    error: int = 0


def pack_command(model: MitModel, command: MitCommand) -> bytes:
    """The 8 payload bytes of ``command``; non-finite values are a ValueError."""
    values = (command.position, command.velocity, command.kp, command.kd, command.torque)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"MIT command values must be finite, got {values!r}")
    p = to_uint(command.position, -model.position, model.position, 16)
    v = to_uint(command.velocity, -model.velocity, model.velocity, 12)
    kp = to_uint(command.kp, 0.0, model.kp, 12)
    kd = to_uint(command.kd, 0.0, model.kd, 12)
    t = to_uint(command.torque, -model.torque, model.torque, 12)
    return bytes([p >> 8, p & 0xFF, v >> 4, (v & 0xF) << 4 | kp >> 8, kp & 0xFF, kd >> 4,
                  (kd & 0xF) << 4 | t >> 8, t & 0xFF])  # fmt: skip


def unpack_command(model: MitModel, data: bytes) -> MitCommand:
    """The command 8 payload bytes carry."""
    p = data[0] << 8 | data[1]
    v = data[2] << 4 | data[3] >> 4
    kp = (data[3] & 0xF) << 8 | data[4]
    kd = data[5] << 4 | data[6] >> 4
    t = (data[6] & 0xF) << 8 | data[7]
    return MitCommand(
        from_uint(p, -model.position, model.position, 16),
        from_uint(v, -model.velocity, model.velocity, 12),
        from_uint(kp, 0.0, model.kp, 12),
        from_uint(kd, 0.0, model.kd, 12),
        from_uint(t, -model.torque, model.torque, 12),
    )


def pack_reply(model: MitModel, reply: MitReply) -> bytes:
    """The 8 payload bytes of a CubeMars reply."""
    p = to_uint(reply.position, -model.position, model.position, 16)
    v = to_uint(reply.velocity, -model.velocity, model.velocity, 12)
    t = to_uint(reply.torque, -model.torque, model.torque, 12)
    temperature = max(-128, min(127, reply.temperature)) & 0xFF
    return bytes([reply.node, p >> 8, p & 0xFF, v >> 4, (v & 0xF) << 4 | t >> 8, t & 0xFF,
                  temperature, reply.error & 0xFF])  # fmt: skip


def unpack_reply(model: MitModel, data: bytes) -> MitReply:
    """The reply 6 or 8 payload bytes carry."""
    p = data[1] << 8 | data[2]
    v = data[3] << 4 | data[4] >> 4
    t = (data[4] & 0xF) << 8 | data[5]
    temperature = (data[6] ^ 0x80) - 0x80 if len(data) > 6 else 0
    error = data[7] if len(data) > 7 else 0
    return MitReply(
        data[0],
        from_uint(p, -model.position, model.position, 16),
        from_uint(v, -model.velocity, model.velocity, 12),
        from_uint(t, -model.torque, model.torque, 12),
        temperature,
        error,
    )


def frame(arbitration_id: int, data: bytes) -> can.Message:
    """A classic 11-bit frame."""
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def describe_mit_error(code: int) -> str:
    """``OVER_CURRENT`` for 2, ``ERROR_<n>`` for a code without a name, '' for 0."""
    if not code:
        return ""
    return ERROR_NAMES.get(code, f"ERROR_{code}")


def wrap_position(model: MitModel, position: float) -> float:
    """``position`` [rad] wrapped into the 16-bit field's span [−P, P)."""
    span = 2.0 * model.position
    return (position + model.position) % span - model.position
