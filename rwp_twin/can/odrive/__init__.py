"""The ODrive CAN Simple family: protocol, the emulated axis and drive, garbage, DBC.

The host-side codec and protocol (:mod:`~rwp_twin.can.odrive.protocol`), the
message layouts of the shipped DBC (:mod:`~rwp_twin.can.odrive.dbc`), the emulated
axis (:mod:`~rwp_twin.can.odrive.axis`) and rig (:mod:`~rwp_twin.can.odrive.emulator`)
and malformed frames for fault injection (:mod:`~rwp_twin.can.odrive.garbage`).
Docs: docs/can.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rwp_twin.can.odrive.axis import OdriveAxis as OdriveAxis
    from rwp_twin.can.odrive.dbc import cached_dbc as cached_dbc
    from rwp_twin.can.odrive.dbc import load_dbc as load_dbc
    from rwp_twin.can.odrive.emulator import EmulatorConfig as EmulatorConfig
    from rwp_twin.can.odrive.emulator import OdriveEmulator as OdriveEmulator
    from rwp_twin.can.odrive.emulator import emulator_for_rig as emulator_for_rig
    from rwp_twin.can.odrive.garbage import GarbageGenerator as GarbageGenerator
    from rwp_twin.can.odrive.protocol import AxisState as AxisState
    from rwp_twin.can.odrive.protocol import ControlMode as ControlMode
    from rwp_twin.can.odrive.protocol import InputMode as InputMode
    from rwp_twin.can.odrive.protocol import OdriveCodec as OdriveCodec
    from rwp_twin.can.odrive.protocol import OdriveFrame as OdriveFrame
    from rwp_twin.can.odrive.protocol import OdriveProtocol as OdriveProtocol
    from rwp_twin.can.odrive.protocol import describe_odrive_errors as describe_odrive_errors
    from rwp_twin.can.odrive.protocol import protocol_for_rig as protocol_for_rig

_EXPORTS = {
    "AxisState": "rwp_twin.can.odrive.protocol",
    "ControlMode": "rwp_twin.can.odrive.protocol",
    "EmulatorConfig": "rwp_twin.can.odrive.emulator",
    "GarbageGenerator": "rwp_twin.can.odrive.garbage",
    "InputMode": "rwp_twin.can.odrive.protocol",
    "OdriveAxis": "rwp_twin.can.odrive.axis",
    "OdriveCodec": "rwp_twin.can.odrive.protocol",
    "OdriveEmulator": "rwp_twin.can.odrive.emulator",
    "OdriveFrame": "rwp_twin.can.odrive.protocol",
    "OdriveProtocol": "rwp_twin.can.odrive.protocol",
    "cached_dbc": "rwp_twin.can.odrive.dbc",
    "describe_odrive_errors": "rwp_twin.can.odrive.protocol",
    "emulator_for_rig": "rwp_twin.can.odrive.emulator",
    "load_dbc": "rwp_twin.can.odrive.dbc",
    "protocol_for_rig": "rwp_twin.can.odrive.protocol",
}
"""Re-exported name -> the module that defines it."""

__all__ = [
    "AxisState",
    "ControlMode",
    "EmulatorConfig",
    "GarbageGenerator",
    "InputMode",
    "OdriveAxis",
    "OdriveCodec",
    "OdriveEmulator",
    "OdriveFrame",
    "OdriveProtocol",
    "cached_dbc",
    "describe_odrive_errors",
    "emulator_for_rig",
    "load_dbc",
    "protocol_for_rig",
]

_SUBMODULES = ("axis", "dbc", "emulator", "garbage", "protocol")

if not TYPE_CHECKING:  # mypy sees the imports above; an unknown name stays an error for it

    def __getattr__(name: str) -> Any:
        """Import a re-exported name's module on first use (a light module of this package
        does not pull in the heavy ones)."""
        module = _EXPORTS.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted([*globals(), *__all__, *_SUBMODULES])
