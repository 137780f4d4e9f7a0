"""Expedited SDO requests and the answers to them, host side, without blocking.

The ``canopen`` package's SDO client blocks its caller until the answer
comes; the control loop must not block, so the host sends the same
expedited requests (the package's command constants and ``SDO_STRUCT``)
and the start-up sequencer waits for the answer among the decoded frames.
Every value the twin writes fits in 4 bytes; answers are parsed here and
abort codes named with the package's table (``SdoAbortedError.CODES``).
"""

from __future__ import annotations

import struct

import can
from canopen.objectdictionary import ODVariable
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)
from canopen.sdo.exceptions import SdoAbortedError

from rwp_twin.can.canopen.dictionary import SDO_RX_BASE
from rwp_twin.can.errors import MalformedFrame
from rwp_twin.can.protocol import SdoAnswer

_ABORT = struct.Struct("<L")


def _frame(node: int, command: int, index: int, subindex: int, payload: bytes) -> can.Message:
    data = bytearray(8)
    SDO_STRUCT.pack_into(data, 0, command, index, subindex)
    data[4 : 4 + len(payload)] = payload
    return can.Message(arbitration_id=SDO_RX_BASE + node, data=data, is_extended_id=False)


def download(node: int, var: ODVariable, value: int) -> can.Message:
    """Write ``value`` to object ``var`` of ``node`` (expedited, size given)."""
    payload = var.encode_raw(value)
    if len(payload) > 4:
        raise ValueError(f"0x{var.index:04X}:{var.subindex:02X} does not fit an expedited SDO")
    command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | (4 - len(payload)) << 2
    return _frame(node, command, var.index, var.subindex, payload)


def upload(node: int, index: int, subindex: int) -> can.Message:
    """Read object ``index``:``subindex`` of ``node``."""
    return _frame(node, REQUEST_UPLOAD, index, subindex, b"")


def parse_answer(node: int, data: bytes, timestamp: float) -> SdoAnswer:
    """An SDO server's answer (download ack, expedited upload, abort); MalformedFrame if not."""
    if len(data) != 8:
        raise MalformedFrame("wrong_dlc", f"SDO answer with {len(data)} bytes, expected 8")
    command, index, subindex = SDO_STRUCT.unpack_from(data)
    specifier = command & 0xE0
    if specifier == RESPONSE_DOWNLOAD:
        return SdoAnswer(node, timestamp, index, subindex, 0)
    if specifier == RESPONSE_ABORTED:
        (code,) = _ABORT.unpack_from(data, 4)
        return SdoAnswer(node, timestamp, index, subindex, code)
    if specifier == RESPONSE_UPLOAD and command & EXPEDITED:
        size = 4 - (command >> 2 & 0x3) if command & SIZE_SPECIFIED else 4
        return SdoAnswer(node, timestamp, index, subindex, 0, bytes(data[4 : 4 + size]), True)
    raise MalformedFrame("sdo_unsupported", f"SDO answer command 0x{command:02x}")


def abort_text(code: int) -> str:
    """``abort 0x06090030 (Value range of parameter exceeded)``."""
    name = SdoAbortedError.CODES.get(code, "unknown abort code")
    return f"abort 0x{code:08X} ({name})"
