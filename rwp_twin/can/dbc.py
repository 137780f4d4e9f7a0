"""Load the CAN Simple message layouts from the DBC file in ``hardware/``.

The DBC defines every command once, for node 0 (frame id = command id); the
codec adds ``node_id << 5``. Loading is the only place that reads the file.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools
from cantools.database.can import Database

from rwp_twin.can.errors import CanConfigError

HARDWARE_DIR = Path(__file__).resolve().parents[2] / "hardware"
"""The repository's ``hardware/`` folder (rig files, DBC, bring-up guide)."""

ODRIVE_DBC = HARDWARE_DIR / "odrive-cansimple.dbc"
"""rwp-twin's own DBC of ODrive CAN Simple, firmware 0.6.x."""


def load_dbc(path: str | Path = ODRIVE_DBC) -> Database:
    """Parse a DBC file; a missing or unparsable file is a :class:`CanConfigError`."""
    path = Path(path)
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except FileNotFoundError:
        raise CanConfigError(f"{path}: no such DBC file") from None
    except OSError as exc:
        raise CanConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except Exception as exc:  # cantools raises parser-specific types
        first_line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CanConfigError(f"{path}: not a valid DBC file: {first_line}") from None


@lru_cache(maxsize=4)
def cached_dbc(path: str = str(ODRIVE_DBC)) -> Database:
    """:func:`load_dbc`, parsed once per process (codecs are built per node, per backend)."""
    return load_dbc(path)
