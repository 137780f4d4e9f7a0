"""The pendulum's two accelerometer boards on the CAN bus: one frame per sample.

A rig whose pendulum carries the two boards of docs/accelerometers.md (an ADXL345 pair
read by a small microcontroller, say) sends each sample as one classic 8-byte frame:
the four axes A x, A y, B x, B y as little-endian int16 in milli-g, the layout of
``hardware/pendulum-accelerometers.dbc`` (package data, read with cantools like the
ODrive DBC). The rig file's ``[accelerometers]`` section says the frame's id on that bus;
the parameter file's ``[accelerometers]`` says what the boards are (distances, offsets,
rate, noise). The boards are no drive: their frame is matched by id before the drive
protocol's decoder sees it, and a rig file whose frame id the drives' protocol uses is
refused (:mod:`rwp_twin.can.rig`).

milli-g in int16 spans ±32.767 g in steps of 0.001 g: finer than the ADXL345's own step
(0.0039–0.0078 g) and wider than its largest range (±16 g), so the frame adds no error a
board has not already made beyond half a milli-g of rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache

import can
from cantools.database.can import Message

from rwp_twin.can.errors import MalformedFrame
from rwp_twin.can.odrive.dbc import load_dbc
from rwp_twin.can.protocol import AccelerometerReading, Decoded
from rwp_twin.shipped import data_file

ACCELEROMETER_DBC_NAME = "pendulum-accelerometers.dbc"
"""File name of the shipped DBC of the accelerometer frame."""
MESSAGE = "Pendulum_Accelerometers"
"""The DBC's message."""
SIGNALS = ("a_x", "a_y", "b_x", "b_y")
"""The frame's signals in the order of a reading (A x, A y, B x, B y)."""
FULL_SCALE = 32.767
"""Largest reading a frame carries [g]; a larger one is sent clipped."""


@lru_cache(maxsize=1)
def _message() -> Message:
    return load_dbc(data_file(ACCELEROMETER_DBC_NAME)).get_message_by_name(MESSAGE)


class AccelerometerCodec:
    """Encode and decode the accelerometer frame with id ``frame_id`` (``extended``: a
    29-bit id)."""

    def __init__(self, frame_id: int, extended: bool = False) -> None:
        self.frame_id = frame_id
        self.extended = extended
        self._layout = _message()

    def encode(self, readings: Sequence[float], timestamp: float = 0.0) -> can.Message:
        """The frame of one sample ``readings`` (A x, A y, B x, B y) [g], each clipped to
        ±:data:`FULL_SCALE` (a NaN is sent as 0: no board reads NaN)."""
        values = {}
        for name, value in zip(SIGNALS, readings, strict=True):
            number = float(value)
            values[name] = 0.0 if number != number else max(-FULL_SCALE, min(FULL_SCALE, number))
        data = bytes(self._layout.encode(values, scaling=True, strict=False))
        return can.Message(arbitration_id=self.frame_id, is_extended_id=self.extended,
                           data=data, dlc=len(data), timestamp=timestamp)

    def matches(self, message: can.Message) -> bool:
        """Whether ``message`` is on the boards' frame id."""
        return (message.arbitration_id == self.frame_id
                and bool(message.is_extended_id) == self.extended)

    def decode(self, message: can.Message) -> AccelerometerReading:
        """The sample in ``message``; :class:`MalformedFrame` for a remote frame or one that
        is not 8 bytes long."""
        if message.is_remote_frame:
            raise MalformedFrame("accelerometer_remote_frame")
        if len(message.data) != 8:
            raise MalformedFrame("accelerometer_bad_length", f"{len(message.data)} bytes")
        decoded = self._layout.decode(bytes(message.data), scaling=True)
        assert isinstance(decoded, dict)  # a message without multiplexing decodes to a dict
        a_x, a_y, b_x, b_y = (float(decoded[name]) for name in SIGNALS)  # type: ignore[arg-type]
        return AccelerometerReading(self.frame_id, message.timestamp, (a_x, a_y, b_x, b_y))

    def decoder(
        self, drives: Callable[[can.Message], Decoded]
    ) -> Callable[[can.Message], Decoded]:
        """A decoder that takes the boards' frames and hands every other to ``drives``."""
        def decode(message: can.Message) -> Decoded:
            if self.matches(message):
                return self.decode(message)
            return drives(message)
        return decode
