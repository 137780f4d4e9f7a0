"""Malformed CANopen frames for fault injection, each labelled with the host's counter for it.

Only ids a CANopen node would never act on are used (no NMT, SYNC, SDO
request or RPDO ids), so an emulator that hears its own garbage back (as on
udp_multicast) ignores it. The labels are the reasons
:class:`~rwp_twin.can.canopen.protocol.CanopenProtocol` gives; the tests check
them against it.
"""

from __future__ import annotations

import random
from typing import Protocol

import can

from rwp_twin.can.canopen.dictionary import EMCY_BASE, HEARTBEAT_BASE

CANOPEN_GARBAGE_KINDS = ("wrong_dlc", "unknown_node", "extended_id", "bad_nmt_state",
                         "unknown_cob_id")  # fmt: skip
"""What :meth:`CanopenGarbage.frame` draws from, uniformly."""
_INVALID_NMT_STATES = tuple(sorted(set(range(0x80)) - {0, 4, 5, 80, 96, 127}))


class _Nodes(Protocol):
    protocol: str
    wheel_node: int
    pendulum_node: int
    host_node: int


class CanopenGarbage:
    """Draws malformed frames for a host that listens to the wheel and pendulum nodes."""

    def __init__(self, config: _Nodes, seed: int | None = None) -> None:
        self.rng = random.Random(seed)
        self.wheel = config.wheel_node
        used = {config.wheel_node, config.pendulum_node, config.host_node}
        self.others = tuple(n for n in range(1, 128) if n not in used)
        self.tpdo1_size = 8 if config.protocol == "cia402" else 6

    def frame(self) -> tuple[str, can.Message]:
        """(expected malformed-counter name, frame)."""
        kind = self.rng.choice(CANOPEN_GARBAGE_KINDS)
        return kind, getattr(self, f"_{kind}")()

    def _bytes(self, size: int) -> bytes:
        return bytes(self.rng.getrandbits(8) for _ in range(size))

    def _classic(self, cob: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=cob, data=data, is_extended_id=False)

    def _wrong_dlc(self) -> can.Message:
        if self.rng.random() < 0.5:
            size = self.rng.choice([n for n in range(9) if n != self.tpdo1_size])
            return self._classic(0x180 + self.wheel, self._bytes(size))
        return self._classic(EMCY_BASE + self.wheel, self._bytes(self.rng.randint(0, 7)))

    def _unknown_node(self) -> can.Message:
        return self._classic(HEARTBEAT_BASE + self.rng.choice(self.others), b"\x05")

    def _extended_id(self) -> can.Message:
        return can.Message(
            arbitration_id=self.rng.getrandbits(29), data=self._bytes(8), is_extended_id=True
        )

    def _bad_nmt_state(self) -> can.Message:
        state = self.rng.choice(_INVALID_NMT_STATES)
        return self._classic(HEARTBEAT_BASE + self.wheel, bytes([state]))

    def _unknown_cob_id(self) -> can.Message:
        return self._classic(0x480 + self.wheel, self._bytes(self.rng.randint(0, 8)))
