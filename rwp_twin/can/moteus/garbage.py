"""Malformed moteus replies for fault injection, each labelled with the counter it lands in.

Every frame is one the host's :class:`~rwp_twin.can.moteus.protocol.MoteusProtocol`
must count and drop; the label is the reason its decoder gives, checked when the frame
is made. They are all addressed to the host (id 0), so an emulated controller files
them under ``not_for_us`` and they change nothing in it.
"""

from __future__ import annotations

import io
import math
import random
import struct
from collections.abc import Iterable

import can
from moteus import multiplex as mp
from moteus.protocol import Register, Writer

from rwp_twin.can.emulator_core import LabelledGarbage
from rwp_twin.can.moteus.protocol import NODE_IDS, MoteusProtocol, fd_frame, reply_id

GARBAGE_KINDS = ("not_fd", "bad_subframe", "endless_read", "missing_register", "non_finite",
                 "unknown_node", "random")  # fmt: skip
"""What :meth:`MoteusGarbage.frame` draws from, uniformly (``LabelledGarbage``)."""


class MoteusGarbage(LabelledGarbage):
    """Draws malformed replies for a host that queries ``nodes``."""

    def __init__(self, nodes: Iterable[int], seed: int | None = None) -> None:
        self.nodes = tuple(sorted(set(nodes)))
        self.others = tuple(n for n in NODE_IDS if n not in self.nodes)
        self.oracle = MoteusProtocol(self.nodes, 1.0, 0.1)
        self.rng = random.Random(seed)
        self.kinds = GARBAGE_KINDS

    def _reply(self, position: float, node: int | None = None) -> bytes:
        """A well-formed reply body: mode, then position and velocity as float32."""
        buffer = io.BytesIO()
        writer = Writer(buffer)
        writer.write_int8(mp.REPLY_BASE | mp.INT8 << 2 | 1)
        writer.write_varuint(int(Register.MODE))
        writer.write_int8(0)
        writer.write_int8(mp.REPLY_BASE | mp.F32 << 2 | 2)
        writer.write_varuint(int(Register.POSITION))
        buffer.write(struct.pack("<ff", position, self.rng.uniform(-1, 1)))
        return buffer.getvalue()

    def _node(self) -> int:
        return self.rng.choice(self.nodes)

    def _not_fd(self) -> can.Message:
        data = self._reply(0.1)[:8]
        return can.Message(arbitration_id=reply_id(self._node()), data=data,
                           is_extended_id=False)  # fmt: skip

    def _bad_subframe(self) -> can.Message:
        # A float32 run that promises two registers, cut short within 8 bytes (no padding
        # needed, so nothing fills the gap).
        body = self._reply(0.1)[: self.rng.randint(6, 8)]
        return can.Message(arbitration_id=reply_id(self._node()), data=body, is_fd=True,
                           is_extended_id=False)  # fmt: skip

    def _endless_read(self) -> can.Message:
        # A READ whose length field promises 2³⁵ − 1 registers: the package's parser would
        # yield one subframe per register without consuming a byte (counted: bad_subframe).
        data = bytes([mp.READ_BASE | mp.F32 << 2, 0xFF, 0xFF, 0xFF, 0xFF, 0x7F, 0x00, 0x00])
        return can.Message(arbitration_id=reply_id(self._node()), data=data, is_fd=True,
                           is_extended_id=False)  # fmt: skip

    def _missing_register(self) -> can.Message:
        buffer = io.BytesIO()
        writer = Writer(buffer)
        writer.write_int8(mp.REPLY_BASE | mp.INT8 << 2 | 3)
        writer.write_varuint(int(Register.VOLTAGE))
        buffer.write(bytes(self.rng.getrandbits(7) for _ in range(3)))
        return fd_frame(reply_id(self._node()), buffer.getvalue())

    def _non_finite(self) -> can.Message:
        value = self.rng.choice((math.nan, math.inf, -math.inf))
        return fd_frame(reply_id(self._node()), self._reply(value))

    def _unknown_node(self) -> can.Message:
        return fd_frame(reply_id(self.rng.choice(self.others)), self._reply(0.1))

    def _random(self) -> can.Message:
        size = self.rng.choice((8, 12, 16, 20, 24, 32, 48, 64))
        data = bytes(self.rng.getrandbits(8) for _ in range(size))
        return can.Message(arbitration_id=reply_id(self._node()), data=data, is_fd=True,
                           is_extended_id=False)  # fmt: skip
