"""Load the CAN Simple message layouts from the DBC file shipped with the package.

The DBC defines every command once, for node 0 (frame id = command id); the
codec adds ``node_id << 5``. Loading is the only place that reads the file.
The shipped copy is package data (:mod:`rwp_twin.shipped`), read through
importlib.resources so that an installed wheel finds it from any directory;
``hardware/odrive-cansimple.dbc`` is the same file for people to read.
"""

from __future__ import annotations

from functools import lru_cache
from importlib.resources.abc import Traversable
from pathlib import Path

import cantools
from cantools.database.can import Database

from rwp_twin.can.errors import CanConfigError
from rwp_twin.shipped import dbc_file

ODRIVE_DBC: Traversable = dbc_file()
"""rwp-twin's own DBC of ODrive CAN Simple, firmware 0.6.x (package data)."""


def load_dbc(path: str | Path | Traversable | None = None) -> Database:
    """Parse a DBC file (default: the shipped one); a missing or unparsable file is a
    :class:`CanConfigError`."""
    source: Path | Traversable
    if path is None:
        source = ODRIVE_DBC
    elif isinstance(path, str):
        source = Path(path)
    else:
        source = path
    where = "the shipped DBC " + ODRIVE_DBC.name if path is None else str(source)
    try:
        text = source.read_text(encoding="cp1252")  # what cantools assumes of a DBC
    except FileNotFoundError:
        raise CanConfigError(f"{where}: no such DBC file") from None
    except UnicodeDecodeError:
        raise CanConfigError(f"{where}: not a valid DBC file: not cp1252 text") from None
    except OSError as exc:
        raise CanConfigError(f"{where}: cannot read: {exc.strerror}") from None
    try:
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises parser-specific types
        first_line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CanConfigError(f"{where}: not a valid DBC file: {first_line}") from None


@lru_cache(maxsize=4)
def cached_dbc(path: str | None = None) -> Database:
    """:func:`load_dbc`, parsed once per process (codecs are built per node, per backend)."""
    return load_dbc(path)
