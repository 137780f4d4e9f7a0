"""The rig picker in the Plant folder: the shipped rigs and the rig files of a chosen folder.

*rig* lists the shipped rigs by name (``rwp_twin/shipped.py``) and then the ``*.toml``
files of *rig folder* (typed, then *list folder*). *Use this rig* reads and checks the
chosen file first: a file that does not load is one line in the folder's status and the
loop is not touched. A good one restarts the loop on the CAN backend with that rig, as
the backend switch does, without restarting ``serve``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import viser

from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.errors import UserError
from rwp_twin.shipped import rig_names

SwitchRig = Callable[[str], str]
"""Check the rig file (a path or a shipped name) and switch the loop to it; the report."""
NO_RIGS = "(no rig files)"


def rig_choices(folder: Path | None) -> tuple[str, ...]:
    """Shipped rig names, then the ``*.toml`` paths directly in ``folder`` (sorted)."""
    found = list(rig_names())
    if folder is not None and folder.is_dir():
        found += sorted(str(p) for p in folder.glob("*.toml") if p.is_file())
    return tuple(found) or (NO_RIGS,)


def _no_rig_switch(rig: str) -> str:
    raise UserError(f"rig {rig}: this dashboard attached to a running loop; stop it and "
                    f"start `rwp-twin serve --rig {rig}`")


class RigPicker:
    """The rig dropdown, folder field and buttons (see the module docstring)."""

    def __init__(self, gui: viser.GuiApi, switch_rig: SwitchRig | None,
                 current: str | None, order: float | None = None) -> None:
        self._switch = switch_rig or _no_rig_switch
        self._folder: Path | None = None
        choices = rig_choices(None)
        if current and current not in choices:
            choices = (current, *choices)
        initial = current if current else choices[0]
        step = 0.0 if order is None else 0.001  # keep the picker's rows together, in order
        self.rig = gui.add_dropdown("rig", choices, initial_value=initial, order=order)
        self.folder = gui.add_text("rig folder", "", order=None if order is None else
                                   order + step, hint="a folder of rig files (*.toml)")
        self.list_button = gui.add_button("list folder", icon=viser.Icon.FOLDER,
                                          order=None if order is None else order + 2 * step)
        self.use_button = gui.add_button("Use this rig", icon=viser.Icon.PLUG,
                                         order=None if order is None else order + 3 * step)
        self.guard = Guard(StatusLine(gui, order=None if order is None else order + 4 * step))
        self.guard.bind_button(self.list_button, self.list_folder)
        self.guard.bind_button(self.use_button, self.use)

    @property
    def choices(self) -> tuple[str, ...]:
        """The rigs offered."""
        return tuple(self.rig.options)

    def list_folder(self) -> str:
        """Offer the rig files of the folder typed (a missing folder is refused)."""
        text = self.folder.value.strip()
        folder = Path(text).expanduser() if text else None
        if folder is not None and not folder.is_dir():
            raise UserError(f"rig folder {text}: not a folder")
        self._folder = folder
        choices = rig_choices(folder)
        chosen = self.rig.value if self.rig.value in choices else choices[0]
        self.rig.options = choices
        self.rig.value = chosen
        files = len(choices) - len(rig_names())
        return f"{len(rig_names())} shipped rigs, {files} files in {folder}" if folder \
            else f"{len(rig_names())} shipped rigs"

    def use(self) -> str:
        """Switch to the chosen rig (checked before the loop is touched)."""
        chosen = self.rig.value
        if chosen not in self.choices or chosen == NO_RIGS:  # viser does not check it
            raise UserError(f"rig {chosen}: not one of the rigs listed")
        return self._switch(chosen)
