"""Protocol name (as in a rig file's ``[rig] protocol``) → the module that implements it.

A protocol module provides ``protocol_for_rig(rig, nodes=None) -> DriveProtocol``;
adding a protocol is adding that module and one line here.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import TYPE_CHECKING

from rwp_twin.can.protocol import DriveProtocol

if TYPE_CHECKING:
    from rwp_twin.can.rig import Rig

PROTOCOL_MODULES = {
    "odrive": "rwp_twin.can.odrive",
}


def protocol_for(rig: Rig, nodes: Iterable[int] | None = None) -> DriveProtocol:
    """The host-side protocol of ``rig``, decoding ``nodes`` (default: wheel and pendulum)."""
    module = importlib.import_module(PROTOCOL_MODULES[rig.protocol])
    return module.protocol_for_rig(rig, nodes)
