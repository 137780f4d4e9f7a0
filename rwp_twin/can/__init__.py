"""The CAN edge of the twin: motor-driver protocols, bus transport, emulator, rig files.

Inside the twin everything is SI; revolutions, N·m-per-ampere conversions and
byte layouts exist only in this package. ODrive CAN Simple is the first
protocol (:mod:`rwp_twin.can.odrive.protocol`); a second one is one new module that
implements :class:`~rwp_twin.can.protocol.DriveProtocol`.
"""

from rwp_twin.can.errors import CanBusError, CanConfigError, MalformedFrame
from rwp_twin.can.odrive.protocol import OdriveCodec, OdriveProtocol
from rwp_twin.can.protocol import (
    CurrentEstimate,
    DriveErrors,
    DriveProtocol,
    DriveStatus,
    EncoderEstimate,
    FrameCounters,
    Ignored,
)

__all__ = [
    "CanBusError",
    "CanConfigError",
    "CurrentEstimate",
    "DriveErrors",
    "DriveProtocol",
    "DriveStatus",
    "EncoderEstimate",
    "FrameCounters",
    "Ignored",
    "MalformedFrame",
    "OdriveCodec",
    "OdriveProtocol",
]
