"""Errors of the CAN edge; each carries a one-line message meant for the user."""

from __future__ import annotations

from rwp_twin.errors import UserError


class CanConfigError(UserError):
    """A rig file, DBC file or CAN option is invalid (names the file, key and reason)."""


class CanBusError(UserError):
    """The bus cannot be opened or used: missing adapter, bad interface, bus-off, send failure."""


class MalformedFrame(Exception):  # noqa: N818 - a frame, not an error of the program
    """A received frame that cannot be decoded; ``reason`` is the counter it is filed under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
