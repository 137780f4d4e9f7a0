"""Malformed MIT-mode replies for fault injection, each labelled with the counter it lands in.

Every frame is one the host's :class:`~rwp_twin.can.mit.protocol.MitProtocol` must
count and drop; the label is the reason its decoder gives, checked when the frame is
made. Replies go to the host's id 0, so an emulated actuator ignores them.
"""

from __future__ import annotations

import random
from collections.abc import Mapping

import can

from rwp_twin.can.emulator_core import LabelledGarbage
from rwp_twin.can.mit.codec import HOST_ID, NODE_IDS, MitModel, MitReply, frame, pack_reply
from rwp_twin.can.mit.protocol import MitProtocol

GARBAGE_KINDS = ("wrong_dlc", "unknown_node", "extended_id", "fd_frame", "random")
"""What :meth:`MitGarbage.frame` draws from, uniformly (``LabelledGarbage``)."""


class MitGarbage(LabelledGarbage):
    """Draws malformed replies for a host that listens to the actuators of ``models``."""

    def __init__(self, models: Mapping[int, MitModel], seed: int | None = None) -> None:
        self.models = dict(models)
        self.nodes = tuple(sorted(self.models))
        self.others = tuple(n for n in NODE_IDS if n not in self.models)
        self.oracle = MitProtocol(self.models, 1.0, 0.0)
        self.rng = random.Random(seed)
        self.kinds = GARBAGE_KINDS

    def _bytes(self, size: int) -> bytes:
        return bytes(self.rng.getrandbits(8) for _ in range(size))

    def _reply(self, node: int) -> bytes:
        model = self.models.get(node) or next(iter(self.models.values()))
        return pack_reply(model, MitReply(node, self.rng.uniform(-1, 1), 0.0, 0.0))

    def _wrong_dlc(self) -> can.Message:
        size = self.rng.choice((0, 1, 2, 3, 4, 5, 7))
        return frame(HOST_ID, self._reply(self.rng.choice(self.nodes))[:size])

    def _unknown_node(self) -> can.Message:
        return frame(HOST_ID, self._reply(self.rng.choice(self.others)))

    def _extended_id(self) -> can.Message:
        return can.Message(arbitration_id=self.rng.getrandbits(29), data=self._bytes(8),
                           is_extended_id=True)  # fmt: skip

    def _fd_frame(self) -> can.Message:
        return can.Message(arbitration_id=HOST_ID, data=self._bytes(12), is_fd=True,
                           is_extended_id=False)  # fmt: skip

    def _random(self) -> can.Message:
        # A reply-sized frame with any first byte: mostly an id no actuator of ours has.
        return frame(HOST_ID, self._bytes(self.rng.choice((6, 8))))
