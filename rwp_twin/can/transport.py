"""Open a python-can bus from a rig's ``[bus]`` table, send frames, drain received ones.

Every failure of the bus (missing adapter or driver, unknown interface name,
``CanOperationError`` on send, a dead socket) becomes a :class:`CanBusError`
with a one-line message, or, on the receive path, a recorded ``bus_error``
string: :class:`ReceivePump` never raises into the control loop.
"""

from __future__ import annotations

import gc
import logging
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from rwp_twin.can.errors import CanBusError, MalformedFrame
from rwp_twin.can.protocol import Decoded, FeedbackEvent, FrameCounters, Ignored

TESTED_INTERFACES = ("socketcan", "slcan", "pcan", "gs_usb", "virtual", "udp_multicast")
"""Interfaces the rig files and docs describe; any other python-can interface also opens."""

SIMULATED_INTERFACES = frozenset({"virtual", "udp_multicast"})
"""Interfaces without a physical bus: a bitrate means nothing to them."""

TIMESTAMP_SOURCES = ("frame", "receive")
"""``frame``: the adapter's receive time (msg.timestamp); ``receive``: when the pump drained it."""

MAX_TIMESTAMP_SKEW = 1.0
"""A frame stamped further than this from the wall clock [s] has a foreign clock: dropped."""

# Driver modules python-can imports lazily, and what to install for them.
_DRIVER_HINTS = {
    "serial": "pip install pyserial",
    "usb": "pip install pyusb (and libusb)",
    "pcanbasic": "install PEAK's PCAN-Basic library",
    "Address family not supported": "this OS has no SocketCAN (AF_CAN); use Linux",
}


@dataclass(frozen=True)
class BusConfig:
    """Which CAN adapter to open and how."""

    interface: str
    """python-can interface name (``socketcan``, ``slcan``, ``pcan``, ``gs_usb``, ...)."""
    channel: str | None = None
    """Adapter channel: ``can0``, ``/dev/ttyACM0``, ``PCAN_USBBUS1``, a multicast group, ..."""
    bitrate: int | None = None
    """Bit rate [bit/s] for physical buses (ignored by virtual and udp_multicast)."""
    timestamps: str = "frame"
    """Whose clock stamps a frame: ``frame`` or ``receive`` (see :data:`TIMESTAMP_SOURCES`)."""
    options: Mapping[str, Any] = field(default_factory=dict)
    """Further keyword arguments for ``can.Bus`` (e.g. ``port`` for udp_multicast)."""

    def describe(self) -> str:
        """``udp_multicast 239.74.163.2 port=43113`` for messages."""
        parts = [self.interface, str(self.channel) if self.channel is not None else "(default)"]
        if self.bitrate is not None and self.interface not in SIMULATED_INTERFACES:
            parts.append(f"{self.bitrate} bit/s")
        parts += [f"{k}={v}" for k, v in self.options.items()]
        return " ".join(parts)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _hint(message: str) -> str:
    for needle, hint in _DRIVER_HINTS.items():
        if needle in message:
            return f" ({hint})"
    return ""


def open_bus(config: BusConfig) -> can.BusABC:
    """Open the adapter; raise :class:`CanBusError` with a one-line reason if it cannot."""
    if config.interface not in can.VALID_INTERFACES:
        raise CanBusError(
            f"unknown CAN interface {config.interface!r} "
            f"(expected one of {', '.join(TESTED_INTERFACES)} or another python-can interface)"
        )
    kwargs: dict[str, Any] = dict(config.options)
    if config.channel is not None:
        kwargs["channel"] = config.channel
    if config.bitrate is not None and config.interface not in SIMULATED_INTERFACES:
        kwargs["bitrate"] = config.bitrate
    try:
        return can.Bus(interface=config.interface, **kwargs)
    except Exception as exc:  # drivers raise anything from OSError to NameError
        reason = _one_line(exc)
        _discard_half_open(exc)
    raise CanBusError(f"cannot open CAN bus {config.describe()}: {reason}{_hint(reason)}")


def _discard_half_open(exc: BaseException) -> None:
    """Free the bus object a failed constructor left in ``exc``'s frames, quietly.

    A bus class that fails inside its ``__init__`` is never shut down, and python-can's
    ``__del__`` then logs "... was not properly shut down" whenever the object dies (at
    exit, after our one-line error). Clearing the frames lets it die here, with that
    logger held quiet for the moment.
    """
    logger = logging.getLogger("can.bus")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        traceback.clear_frames(exc.__traceback__)
        exc.__traceback__ = None
        gc.collect()
    finally:
        logger.setLevel(level)


def send_frame(bus: can.BusABC, message: can.Message) -> None:
    """Send without waiting for room; a full queue, bus-off or dead adapter is a CanBusError."""
    try:
        bus.send(message, timeout=0.0)
    except Exception as exc:  # CanOperationError, OSError (ENOBUFS, ENETDOWN), driver errors
        raise CanBusError(
            f"CAN send of 0x{message.arbitration_id:03x} failed: {_one_line(exc)}"
        ) from None


def close_bus(bus: can.BusABC) -> None:
    """Shut the adapter down, swallowing driver errors on the way out."""
    try:
        bus.shutdown()
    except Exception:  # nothing useful to do with a failing close on the way out
        pass


Decoder = Callable[[can.Message], Decoded]


class ReceivePump:
    """Drain a bus without blocking; decode and count every frame; never raise.

    Event timestamps are moved to ``clock`` (default :func:`time.monotonic`) from
    ``wall_clock`` (default :func:`time.time`, the clock python-can stamps
    ``msg.timestamp`` with), so staleness is judged by when the
    adapter received a frame, not by when the loop drained it. Frames whose
    stamp is more than :data:`MAX_TIMESTAMP_SKEW` from the wall clock are
    counted as ``bad_timestamp`` (an adapter with its own clock needs
    ``timestamps = "receive"``).
    """

    def __init__(
        self,
        bus: can.BusABC,
        decode: Decoder,
        *,
        max_frames: int = 16384,
        timestamps: str = "frame",
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if timestamps not in TIMESTAMP_SOURCES:
            raise ValueError(f"timestamps must be one of {TIMESTAMP_SOURCES}, got {timestamps!r}")
        self.bus = bus
        self.decode = decode
        self.max_frames = max_frames
        self.use_receive_time = timestamps == "receive"
        self.clock = clock
        self.wall_clock = wall_clock
        self.counters = FrameCounters()
        self.bus_error: str | None = None
        """First receive failure, one line; once set the pump stops reading."""

    def drain(self) -> list[FeedbackEvent]:
        """Feedback events received since the last call (at most ``max_frames`` frames read)."""
        events: list[FeedbackEvent] = []
        if self.bus_error is not None:
            return events
        wall = self.wall_clock()
        offset = self.clock() - wall
        for _ in range(self.max_frames):
            try:
                message = self.bus.recv(0.0)
            except Exception as exc:  # a dead socket or adapter
                self.bus_error = f"CAN receive failed: {_one_line(exc)}"
                break
            if message is None:
                break
            events.extend(self._classify(message, wall, offset))
        return events

    def _classify(
        self, message: can.Message, wall: float, offset: float
    ) -> tuple[FeedbackEvent, ...]:
        if self.use_receive_time:
            message.timestamp = wall
        elif abs(wall - message.timestamp) > MAX_TIMESTAMP_SKEW:
            self.counters.malformed["bad_timestamp"] += 1
            return ()
        # The frame is ours alone once received: restamp it on the loop's clock.
        message.timestamp += offset
        try:
            event = self.decode(message)
        except MalformedFrame as exc:
            self.counters.malformed[exc.reason] += 1
            return ()
        except Exception:  # a decoder bug must not reach the loop either
            self.counters.malformed["decode_error"] += 1
            return ()
        if isinstance(event, Ignored):
            self.counters.ignored[event.reason] += 1
            return ()
        self.counters.decoded += 1
        return event if isinstance(event, tuple) else (event,)
