"""Malformed CAN frames for fault injection, each labelled with the counter it must land in.

Every frame made here is one the host (and the emulator) must count and drop:
the label is the reason the host's decoder gives, checked against
:class:`~rwp_twin.can.odrive.protocol.OdriveProtocol` when the frame is made. Frames
are only ever injected into emulated buses: some carry command ids a real
ODrive would act on (0x0C Set_Input_Pos, 0x16 Reboot, …).
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Iterable

import can

from rwp_twin.can.emulator_core import LabelledGarbage
from rwp_twin.can.odrive.protocol import (
    COMMAND_IDS,
    MAX_NODE,
    NODE_SHIFT,
    OdriveCodec,
    OdriveProtocol,
)

GARBAGE_KINDS = (
    "wrong_dlc",
    "unknown_command",
    "non_finite",
    "unknown_node",
    "extended_id",
    "random",
)
"""What :meth:`GarbageGenerator.frame` draws from, uniformly."""

_UNUSED_COMMANDS = tuple(sorted(set(range(0x20)) - set(COMMAND_IDS.values())))
_FLOAT_FEEDBACK = ("Get_Encoder_Estimates", "Get_Torques")
_NON_FINITE = (math.nan, math.inf, -math.inf)


class GarbageGenerator(LabelledGarbage):
    """Draws malformed frames for a host that listens to ``nodes``."""

    def __init__(self, nodes: Iterable[int], seed: int | None = None) -> None:
        self.nodes = tuple(sorted(set(nodes)))
        self.others = tuple(n for n in range(MAX_NODE + 1) if n not in self.nodes)
        self.codec = OdriveCodec()
        self.oracle = OdriveProtocol(self.nodes, 1.0, self.codec)
        self.rng = random.Random(seed)
        self.kinds = GARBAGE_KINDS

    def _bytes(self, size: int) -> bytes:
        return bytes(self.rng.getrandbits(8) for _ in range(size))

    def _classic(self, arbitration_id: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)

    def _wrong_dlc(self) -> can.Message:
        name = self.rng.choice(("Heartbeat", "Get_Encoder_Estimates", "Get_Error", "Get_Torques"))
        size = self.rng.choice([n for n in range(9) if n != 8])
        return self._classic(
            self.codec.frame_id(self.rng.choice(self.nodes), name), self._bytes(size)
        )

    def _unknown_command(self) -> can.Message:
        node = self.rng.choice(self.nodes)
        command = self.rng.choice(_UNUSED_COMMANDS)
        return self._classic(node << NODE_SHIFT | command, self._bytes(self.rng.randint(0, 8)))

    def _non_finite(self) -> can.Message:
        name = self.rng.choice(_FLOAT_FEEDBACK)
        values = [self.rng.uniform(-10, 10), self.rng.uniform(-10, 10)]
        values[self.rng.randrange(2)] = self.rng.choice(_NON_FINITE)
        # Packed by hand: the codec refuses to encode a non-finite float.
        data = struct.pack("<ff", *values)
        return self._classic(self.codec.frame_id(self.rng.choice(self.nodes), name), data)

    def _unknown_node(self) -> can.Message:
        node = self.rng.choice(self.others)
        return self.codec.encode(
            node, "Get_Encoder_Estimates", {"pos_estimate": 0.25, "vel_estimate": 0.0}
        )

    def _extended_id(self) -> can.Message:
        return can.Message(
            arbitration_id=self.rng.getrandbits(29), data=self._bytes(8), is_extended_id=True
        )

    def _random(self) -> can.Message:
        return self._classic(self.rng.getrandbits(11), self._bytes(self.rng.randint(0, 8)))
