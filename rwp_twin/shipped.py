"""Files that ship inside the package: the CAN Simple DBC, rig files, parameter presets.

They are package data under ``rwp_twin/data/`` and are read through
:mod:`importlib.resources`, so an installed wheel finds them from any working
directory. ``rwp_twin/data/`` is the one source of these files; the
repository's ``hardware/`` folder holds byte-identical copies for people to
read, copy and edit beside the bring-up guide (``tests/test_packaging.py``
fails when the two differ). Layout, mirrored by ``hardware/``::

    odrive-cansimple.dbc     CAN Simple message layouts (firmware 0.6.x)
    <name>.toml              rig files, e.g. emulated-odrive.toml
    params/<name>.toml       parameter presets, e.g. params/rig.toml
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable

DATA_PACKAGE = "rwp_twin.data"
"""The package whose folder holds the shipped files."""
DBC_NAME = "odrive-cansimple.dbc"
"""File name of rwp-twin's own DBC of ODrive CAN Simple."""
PARAMS_FOLDER = "params"
"""Sub-folder of the parameter presets."""
_TOML = ".toml"


def data_file(*parts: str) -> Traversable:
    """A shipped file by its path below ``rwp_twin/data/`` (it may not exist)."""
    return files(DATA_PACKAGE).joinpath(*parts)


def dbc_file() -> Traversable:
    """The shipped ODrive CAN Simple DBC."""
    return data_file(DBC_NAME)


def _names(folder: Traversable) -> list[str]:
    return sorted(
        entry.name.removesuffix(_TOML)
        for entry in folder.iterdir()
        if entry.is_file() and entry.name.endswith(_TOML)
    )


def rig_names() -> list[str]:
    """Names of the shipped rig files (``--rig NAME``), without ``.toml``."""
    return _names(files(DATA_PACKAGE))


def rig_names_text() -> str:
    """The shipped rigs' names for the help of ``--rig``: ``authors-rig-epos2, …``."""
    return ", ".join(rig_names())


def preset_names() -> list[str]:
    """Names of the shipped parameter presets (``--preset NAME``), without ``.toml``."""
    return _names(data_file(PARAMS_FOLDER))


def rig_file(name: str) -> Traversable | None:
    """The shipped rig file called ``name`` (no folder, no ``.toml``), else None."""
    if name not in rig_names():
        return None
    return data_file(name + _TOML)


def preset_file(name: str) -> Traversable | None:
    """The shipped parameter preset called ``name``, else None."""
    if name not in preset_names():
        return None
    return data_file(PARAMS_FOLDER, name + _TOML)
