"""Object dictionaries, CiA 402 states and EMCY names: the CANopen facts host and emulator share.

The object dictionaries are the project's own EDS files (package data in
``eds/``), parsed by the ``canopen`` package; a rig file can point at the
drive's own EDS instead (``[canopen] eds``). Vendors' EDS files are not
shipped. Statusword states are the CiA 402 (mask, value) pairs; EMCY codes
are named from CiA 301/402, with the canopen package's class names
(``EmcyError.DESCRIPTIONS``) for any code not listed here.
"""

from __future__ import annotations

import functools
from enum import IntEnum
from importlib import resources
from pathlib import Path

import canopen
from canopen.emcy import EmcyError
from canopen.nmt import NMT_STATES
from canopen.objectdictionary import ObjectDictionary

from rwp_twin.can.errors import CanConfigError

EDS_FILES = {
    "cia402": "rwp-cia402-drive.eds",
    "epos2-current": "rwp-epos2-drive.eds",
    "cia406": "rwp-cia406-encoder.eds",
}
"""The project's EDS for each kind of emulated node."""

SYNC_ID = 0x080
"""COB-ID of SYNC (CiA 301 default, 0x1005)."""
NMT_ID = 0x000
"""COB-ID of NMT node control."""
EMCY_BASE, TPDO_BASES, RPDO_BASES = 0x080, (0x180, 0x280, 0x380, 0x480), (0x200, 0x300)
SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x580, 0x600, 0x700
"""COB-ID bases of the predefined connection set (+ node id)."""

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = (
    0x01,
    0x02,
    0x80,
    0x81,
    0x82,
)
"""NMT command specifiers."""

MODE_PROFILE_TORQUE = 4
MODE_CYCLIC_SYNCHRONOUS_TORQUE = 10
MODE_EPOS2_CURRENT = -3
"""Modes of operation (0x6060): CiA 402's torque modes and the EPOS2's vendor Current Mode."""


class Control(IntEnum):
    """Controlword (0x6040) commands, CiA 402."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class DriveState(IntEnum):
    """CiA 402 power states; the value is the statusword's low bits in that state."""

    NOT_READY_TO_SWITCH_ON = 0x00
    SWITCH_ON_DISABLED = 0x40
    READY_TO_SWITCH_ON = 0x21
    SWITCHED_ON = 0x23
    OPERATION_ENABLED = 0x27
    QUICK_STOP_ACTIVE = 0x07
    FAULT_REACTION_ACTIVE = 0x0F
    FAULT = 0x08


_STATE_MASKS = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

STATUS_VOLTAGE_ENABLED = 0x0010
STATUS_REMOTE = 0x0200
"""Statusword bits the emulated drive sets besides the state bits."""


def drive_state(statusword: int) -> DriveState | None:
    """The CiA 402 state a statusword says, None if its bits match none."""
    for mask, value, state in _STATE_MASKS:
        if statusword & mask == value:
            return state
    return None


def state_name(statusword: int) -> str:
    """``OPERATION_ENABLED`` etc., or ``UNKNOWN_0x....`` for bits that match no state."""
    state = drive_state(statusword)
    return state.name if state is not None else f"UNKNOWN_0x{statusword:04X}"


def nmt_state_name(code: int) -> str:
    """NMT state name of a heartbeat's state byte (``OPERATIONAL``); raises KeyError if none."""
    return NMT_STATES[code & 0x7F]


EMCY_CODES = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x5530: "EEPROM fault",
    0x6100: "internal software error",
    0x7300: "sensor error",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat consumer timeout (life guard or heartbeat error)",
    0x8140: "recovered from bus off",
    0x8210: "PDO not processed due to length error",
    0x8250: "RPDO timeout",
    0x8611: "following error",
    0xFF01: "device specific: emulated fault injection",
}
"""EMCY error codes named by CiA 301 and CiA 402 (and the emulator's injected fault)."""


def emcy_name(code: int) -> str:
    """``0x8130 heartbeat consumer timeout (...)``; unknown codes get their CiA 301 class."""
    name = EMCY_CODES.get(code)
    if name is None:
        name = EmcyError(code, 0, b"", 0.0).get_desc() or "unknown"
    return f"0x{code:04X} {name}"


@functools.cache
def _packaged(name: str) -> ObjectDictionary:
    with resources.as_file(resources.files(__package__) / "eds" / name) as path:
        return canopen.import_od(str(path))


def object_dictionary(
    kind: str, eds: Path | None = None, node: int | None = None
) -> ObjectDictionary:
    """The object dictionary of a node of ``kind`` (``cia402``, ``epos2-current``, ``cia406``).

    ``eds``: the drive's own EDS (a rig file's ``[canopen] eds``) instead of the
    project's. ``node`` resolves ``$NODEID`` in default values. A file that cannot
    be read or parsed is a one-line :class:`CanConfigError`.
    """
    if eds is None and node is None:
        return _packaged(EDS_FILES[kind])
    if eds is None:
        with resources.as_file(resources.files(__package__) / "eds" / EDS_FILES[kind]) as path:
            return canopen.import_od(str(path), node)
    try:
        return canopen.import_od(str(eds), node)
    except FileNotFoundError:
        raise CanConfigError(f"{eds}: no such EDS file") from None
    except Exception as exc:  # configparser and the canopen parser raise many kinds
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CanConfigError(f"{eds}: not a usable EDS: {first}") from None
