"""The CAN edge of the twin: motor-driver protocols, bus transport, emulator, rig files.

Inside the twin everything is SI; revolutions, N·m-per-ampere conversions and
byte layouts exist only in this package. Each drive family is a package:
ODrive CAN Simple in :mod:`rwp_twin.can.odrive` and CANopen (CiA 402, the EPOS2's
Current Mode) in :mod:`rwp_twin.can.canopen`; another family is one new package
whose protocol implements :class:`~rwp_twin.can.protocol.DriveProtocol` and is named
in :mod:`rwp_twin.can.registry`. Docs: docs/can.md.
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
