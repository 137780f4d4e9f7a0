"""Protocol name (as in a rig file's ``[rig] protocol``) → the module that implements it.

A protocol module provides ``protocol_for_rig(rig, nodes=None) -> DriveProtocol``
and ``emulator_for_rig(rig, faults=None, rng_seed=None, **overrides)``, the
emulated drives that serve such a rig; adding a protocol is adding that module
and one line in each table here.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any, Protocol

from rwp_twin.can.protocol import DriveProtocol


class NamedRig(Protocol):
    """What the registry reads of a rig (:class:`rwp_twin.can.rig.Rig`): its protocol's
    name. Narrow on purpose: the rig module imports this one for its tables, and a
    type-only import back would be a cycle."""

    @property
    def protocol(self) -> str: ...

PROTOCOL_MODULES = {
    "odrive": "rwp_twin.can.odrive.protocol",
    "cia402": "rwp_twin.can.canopen.protocol",
    "epos2-current": "rwp_twin.can.canopen.protocol",
    "moteus": "rwp_twin.can.moteus.protocol",
    "mit": "rwp_twin.can.mit.protocol",
}
EMULATOR_MODULES = {
    "odrive": "rwp_twin.can.odrive.emulator",
    "cia402": "rwp_twin.can.canopen.emulator",
    "epos2-current": "rwp_twin.can.canopen.emulator",
    "moteus": "rwp_twin.can.moteus.emulator",
    "mit": "rwp_twin.can.mit.emulator",
}
NODE_IDS = {
    "odrive": range(0, 64),
    "cia402": range(1, 128),
    "epos2-current": range(1, 128),
    "moteus": range(1, 127),
    "mit": range(1, 128),
}
"""Node ids each protocol can address (CAN Simple: 6 bits; CANopen: 1..127; moteus: 1..126,
0 being the host's and 127 the broadcast id; MIT mode: 1..127, 0 being the host's)."""
FD_PROTOCOLS = frozenset({"moteus"})
"""Protocols whose frames are CAN-FD (a classic-CAN interface cannot carry them)."""


def protocol_for(rig: NamedRig, nodes: Iterable[int] | None = None) -> DriveProtocol:
    """The host-side protocol of ``rig``, decoding ``nodes`` (default: wheel and pendulum)."""
    module = importlib.import_module(PROTOCOL_MODULES[rig.protocol])
    return module.protocol_for_rig(rig, nodes)


def emulator_for(
    rig: NamedRig, faults: Any = None, rng_seed: int | None = None, **overrides: Any
) -> Any:
    """The emulated drives of ``rig`` (an object :func:`~rwp_twin.can.odrive.emulator.run_emulator`
    serves), with fault plan ``faults`` and the emulator's configuration ``overrides``."""
    module = importlib.import_module(EMULATOR_MODULES[rig.protocol])
    return module.emulator_for_rig(rig, faults, rng_seed, **overrides)
