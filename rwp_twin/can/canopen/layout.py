"""The PDOs each CANopen protocol uses, and how a PDO's bytes map to objects.

One table serves both ends: the host decodes and encodes with it and writes
it into the drive during set-up (``[canopen] configure_pdos``); the emulator
reads the mapping the host wrote back out of its object dictionary. Values
are packed and unpacked by the object dictionary's own types (the ``canopen``
package's ``ODVariable.encode_raw``/``decode_raw``), so the byte layout is the
EDS's, not hand-written.

- ``cia402`` (cyclic synchronous torque, every PDO on SYNC):
  RPDO1 target torque 0x6071 (int16, ‰ of 0x6076);
  TPDO1 position 0x6064 (int32, counts) + velocity 0x606C (int32, rpm);
  TPDO2 statusword 0x6041 + torque demand 0x6074 + torque actual 0x6077.
- ``epos2-current`` (vendor Current Mode, event-driven, no SYNC):
  RPDO1 current set-point 0x2030 (int16, mA) + 16 bits of padding (4 bytes, as the
  authors' firmware sent); TPDO1 current actual 0x6078 (int16, mA) + position 0x6064;
  TPDO2 velocity 0x606C + statusword 0x6041; TPDO3 the auxiliary encoder (pendulum).
- a CiA 406 encoder: TPDO1 position value 0x6004 (uint32, counts).
"""

from __future__ import annotations

from dataclasses import dataclass

from canopen.objectdictionary import ObjectDictionary, ODVariable

from rwp_twin.can.errors import CanConfigError

SYNCHRONOUS = 1
"""Transmission type: every SYNC (TPDO) / applied at the next SYNC (RPDO)."""
EVENT_DRIVEN = 255
"""Transmission type: manufacturer-specific event (the event timer 0x18xx:05 for TPDOs)."""

DUMMY_UNSIGNED16 = 0x0006
"""Mapping an index of a data type (CiA 301 dummy mapping) pads the PDO with that many bits."""


@dataclass(frozen=True)
class Entry:
    """One mapped object: index, sub-index, length [bit]."""

    index: int
    subindex: int
    bits: int

    @property
    def mapping(self) -> int:
        """The 32-bit mapping parameter value (index << 16 | sub << 8 | bits)."""
        return self.index << 16 | self.subindex << 8 | self.bits

    @classmethod
    def from_mapping(cls, value: int) -> Entry:
        """Inverse of :attr:`mapping`."""
        return cls(value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF)


@dataclass(frozen=True)
class Pdo:
    """One PDO: which one (RPDO1, TPDO2, ...), what it carries and when it goes."""

    kind: str
    """``rx`` (host → node) or ``tx`` (node → host)."""
    number: int
    """1..4."""
    entries: tuple[Entry, ...]
    transmission: int
    event_timer_ms: int = 0
    """TPDO event timer [ms] for event-driven PDOs; 0 = none."""

    @property
    def name(self) -> str:
        return f"{'RPDO' if self.kind == 'rx' else 'TPDO'}{self.number}"

    @property
    def size(self) -> int:
        """Payload length [byte]."""
        return sum(e.bits for e in self.entries) // 8

    def cob_id(self, node: int) -> int:
        """Predefined-connection-set COB-ID for ``node``."""
        base = 0x200 if self.kind == "rx" else 0x180
        return base + 0x100 * (self.number - 1) + node

    @property
    def communication_index(self) -> int:
        """0x1400 + n − 1 (RPDO) or 0x1800 + n − 1 (TPDO)."""
        return (0x1400 if self.kind == "rx" else 0x1800) + self.number - 1

    @property
    def mapping_index(self) -> int:
        """0x1600 + n − 1 (RPDO) or 0x1A00 + n − 1 (TPDO)."""
        return (0x1600 if self.kind == "rx" else 0x1A00) + self.number - 1


def _e(index: int, bits: int, subindex: int = 0) -> Entry:
    return Entry(index, subindex, bits)


def drive_pdos(protocol: str, event_ms: int, auxiliary: int | None) -> tuple[Pdo, ...]:
    """The wheel drive's PDOs for ``protocol``; ``auxiliary``: the pendulum's object, if the
    pendulum encoder is on the drive's auxiliary input; ``event_ms``: event-timer [ms]."""
    if protocol == "cia402":
        pdos = [
            Pdo("rx", 1, (_e(0x6071, 16),), SYNCHRONOUS),
            Pdo("tx", 1, (_e(0x6064, 32), _e(0x606C, 32)), SYNCHRONOUS),
            Pdo("tx", 2, (_e(0x6041, 16), _e(0x6074, 16), _e(0x6077, 16)), SYNCHRONOUS),
        ]
        transmission, timer = SYNCHRONOUS, 0
    elif protocol == "epos2-current":
        pdos = [
            Pdo("rx", 1, (_e(0x2030, 16), _e(DUMMY_UNSIGNED16, 16)), EVENT_DRIVEN),
            Pdo("tx", 1, (_e(0x6078, 16), _e(0x6064, 32)), EVENT_DRIVEN, event_ms),
            Pdo("tx", 2, (_e(0x606C, 32), _e(0x6041, 16)), EVENT_DRIVEN, event_ms),
        ]
        transmission, timer = EVENT_DRIVEN, event_ms
    else:
        raise ValueError(f"no CANopen PDO layout for protocol {protocol!r}")
    if auxiliary is not None:
        pdos.append(Pdo("tx", 3, (_e(auxiliary, 32),), transmission, timer))
    return tuple(pdos)


def encoder_pdos(synchronous: bool, event_ms: int) -> tuple[Pdo, ...]:
    """A CiA 406 encoder's TPDO1: position value, on SYNC or on its event timer."""
    if synchronous:
        return (Pdo("tx", 1, (_e(0x6004, 32),), SYNCHRONOUS),)
    return (Pdo("tx", 1, (_e(0x6004, 32),), EVENT_DRIVEN, event_ms),)


def variable(od: ObjectDictionary, entry: Entry) -> ODVariable:
    """The object dictionary entry a mapping names; CanConfigError if the EDS lacks it."""
    try:
        obj = od[entry.index]
        if isinstance(obj, ODVariable):
            return obj
        return obj[entry.subindex]
    except KeyError:
        raise CanConfigError(
            f"the object dictionary has no object 0x{entry.index:04X}:{entry.subindex:02X}"
        ) from None


class PdoCodec:
    """Packs and unpacks one PDO's payload through an object dictionary's types."""

    def __init__(self, pdo: Pdo, od: ObjectDictionary) -> None:
        self.pdo = pdo
        self.variables: list[ODVariable | None] = []
        for entry in pdo.entries:
            if entry.index == DUMMY_UNSIGNED16:
                self.variables.append(None)
                continue
            var = variable(od, entry)
            if len(var) != entry.bits:
                raise CanConfigError(
                    f"{pdo.name}: object 0x{entry.index:04X} is {len(var)} bits in the EDS, "
                    f"the mapping says {entry.bits}"
                )
            self.variables.append(var)

    def unpack(self, data: bytes) -> list[int]:
        """Values of the mapped objects (padding entries give 0)."""
        values, offset = [], 0
        for entry, var in zip(self.pdo.entries, self.variables, strict=True):
            width = entry.bits // 8
            chunk = bytes(data[offset : offset + width])
            values.append(0 if var is None else int(var.decode_raw(chunk)))
            offset += width
        return values

    def pack(self, values: list[int]) -> bytes:
        """Payload for the mapped objects' ``values`` (padding entries take any value)."""
        out = bytearray()
        for entry, var, value in zip(self.pdo.entries, self.variables, values, strict=True):
            out += bytes(entry.bits // 8) if var is None else var.encode_raw(int(value))
        return bytes(out)
