"""What a scope does, on the Live plots tab: freeze, a longer window, export, a command line.

- **freeze plots** stops pushing data to the charts: what is shown stays, to be zoomed
  (drag across a chart; double-click zooms out), hovered (the legend reads every series
  out at the cursor) and exported, while the loop runs on.
- **hold y axes** keeps every chart's y axis as it is. A zoom lives in the page and is
  kept while the data scrolls, but a chart whose y axis must change is drawn anew, zoomed
  out; held axes keep the zoom (a trace that leaves its axis is clipped).
- **window** 10, 30 or 60 s. The loop's shared ring holds 20 s, so the dashboard keeps its
  own :class:`History`: every :data:`HISTORY_EVERY`-th tick (the ticks between count in
  the lateness, a maximum), :data:`HISTORY_SECONDS` long.
- **export CSV** sends the shown data of every live chart (one time column, one column
  per series, named ``chart: series``) to the browser that asked; **export PNG** the shown
  charts drawn with matplotlib. Nothing is written on the server.
- **copy as command** shows the ``rwp-twin serve`` line that starts this configuration
  (backend, rig file, parameters, loop name and rate); parameters that are no preset's are
  written to a new file first (:func:`command_line`).
"""

from __future__ import annotations

import io
import shlex
from collections.abc import Callable
from dataclasses import fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Protocol

import numpy as np
import viser

from rwp_twin.dashboard.telemetry import TelemetryWindow, bucket_max
from rwp_twin.params import PRESETS, Params, params_to_toml

HISTORY_SECONDS = 60.0
"""Longest window the charts show [s]."""
HISTORY_EVERY = 10
"""The history keeps ticks divisible by this (100 Hz at 1 kHz): 500 points over 60 s need
no more."""
WINDOWS = ("10 s", "30 s", "60 s")
"""Window lengths offered."""


class History:
    """The last :data:`HISTORY_SECONDS` of telemetry, thinned to every
    :data:`HISTORY_EVERY`-th tick, built from the overlapping windows of successive frames.

    A tick count that goes backwards (a restarted loop) or a changed channel set starts it
    afresh: a history never joins two loops.
    """

    def __init__(self, seconds: float = HISTORY_SECONDS, every: int = HISTORY_EVERY) -> None:
        self.seconds, self.every = seconds, every
        self._chunks: list[TelemetryWindow] = []
        self._last_tick = -1

    def clear(self) -> None:
        """Forget everything."""
        self._chunks.clear()
        self._last_tick = -1

    def add(self, window: TelemetryWindow) -> None:
        """Take the samples of ``window`` newer than those held."""
        if len(window) == 0:
            return
        if window.tick[-1] < self._last_tick or (
                self._chunks and self._chunks[-1].optional_channels != window.optional_channels):
            self.clear()
        first = int(np.searchsorted(window.tick, self._last_tick, side="right"))
        new = window.slice(first, len(window))
        self._last_tick = int(window.tick[-1])
        keep = np.flatnonzero(new.tick % self.every == 0)
        if len(keep) == 0:
            return
        values = {f.name: (None if getattr(new, f.name) is None else getattr(new, f.name)[keep])
                  for f in fields(new)}
        # A one-tick lateness spike between kept ticks must survive the thinning.
        values["lateness"] = bucket_max(new.lateness, keep)
        self._chunks.append(TelemetryWindow(**values))
        newest = float(window.t[-1])
        while self._chunks and float(self._chunks[0].t[-1]) < newest - self.seconds:
            self._chunks.pop(0)

    def window(self) -> TelemetryWindow | None:
        """Everything held as one window (None: nothing yet)."""
        if not self._chunks:
            return None
        first = self._chunks[0]
        values = {f.name: (None if getattr(first, f.name) is None else
                           np.concatenate([getattr(c, f.name) for c in self._chunks]))
                  for f in fields(first)}
        return TelemetryWindow(**values)


def shown_csv(shown: dict[str, tuple[str, tuple[str, ...], tuple[np.ndarray, ...]]]) -> str:
    """CSV text of the shown charts: ``t [s]`` then ``chart: series`` columns.

    ``shown`` maps a chart key to (title, series labels, (x, y1, y2 …)); every chart of one
    frame shares its x (the same samples).
    """
    if not shown:
        return "t [s]\n"
    x = next(iter(shown.values()))[2][0]
    header, columns = ["t [s]"], [x]
    for title, labels, data in shown.values():
        if len(data[0]) != len(x):  # a chart rebuilt between frames: skip, never misalign
            continue
        header += [f"{title}: {label}" for label in labels]
        columns += list(data[1:])
    buffer = io.StringIO()
    buffer.write(",".join(_csv_field(h) for h in header) + "\n")
    np.savetxt(buffer, np.column_stack(columns), fmt="%.9g", delimiter=",")
    return buffer.getvalue()


def _csv_field(text: str) -> str:
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n') else text


def shown_png(shown: dict[str, tuple[str, tuple[str, ...], tuple[np.ndarray, ...]]]) -> bytes:
    """The shown charts as one PNG (matplotlib, one panel per chart, shared time axis)."""
    import matplotlib

    matplotlib.use("Agg")  # no display on a server
    from matplotlib.figure import Figure

    n = max(len(shown), 1)
    figure = Figure(figsize=(8.0, 2.0 * n), dpi=100, layout="constrained")
    axes = figure.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for ax, (title, labels, data) in zip(axes, shown.values(), strict=False):
        for label, y in zip(labels, data[1:], strict=True):
            ax.plot(data[0], y, label=label, linewidth=1.0)
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s] (0 = newest sample)")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def command_line(backend: str, rig: Path | None, preset_name: str | None,
                 params_file: Path | None, name: str, rate: float) -> str:
    """The ``rwp-twin serve`` line for this configuration, quoted for a POSIX shell."""
    words = ["rwp-twin", "serve", "--backend", backend]
    if rig is not None:
        words += ["--rig", str(rig)]
    if preset_name is not None:
        words += ["--preset", preset_name]
    elif params_file is not None:
        words += ["--params", str(params_file)]
    if name != "default":
        words += ["--name", name]
    if rate != 1000.0:
        words += ["--rate", f"{rate:g}"]
    return shlex.join(words)


def configuration_command(backend: str, rig: Path | None, params: Params, name: str,
                          rate: float, folder: Path) -> tuple[str, Path | None]:
    """(:func:`command_line` for this loop, the parameter file written for it or None).

    Parameters equal to a preset's are named by it; others (a flywheel edit, identified
    constants) go to a new ``params-<stamp>.toml`` in ``folder`` (never overwriting).
    """
    preset_name = next((n for n, make in sorted(PRESETS.items()) if make() == params), None)
    written = None
    if preset_name is None:
        written = folder / f"params-{stamp()}.toml"
        with open(written, "x", encoding="utf-8") as out:  # "x": never overwrite
            out.write(params_to_toml(params))
    return command_line(backend, rig, preset_name, written, name, rate), written


def stamp() -> str:
    """A UTC time stamp for file names (to the microsecond: two exports never collide)."""
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")


class ShownPlots(Protocol):
    """What :class:`ScopeControls` needs of the charts (``LivePlots`` has it)."""

    @property
    def shown(self) -> dict[str, tuple[str, tuple[str, ...], tuple[np.ndarray, ...]]]:
        """Chart key → (title, series labels, (x, y1 …)) as last pushed."""

    def set_frozen(self, frozen: bool) -> None:
        """Stop (True) or resume pushing data."""

    def set_window(self, seconds: float) -> None:
        """Show the last ``seconds``."""

    def set_axes_held(self, held: bool) -> None:
        """Keep the y axes (True) or let them follow the data."""


class ScopeControls:
    """The controls above the live charts (see the module docstring)."""

    def __init__(self, gui: viser.GuiApi, plots: ShownPlots,
                 command: Callable[[], tuple[str, str]], order: float = 50.0) -> None:
        self._plots, self._command = plots, command
        # Above the charts, closed: a toolbar to open, not 200 px before the first chart.
        with gui.add_folder("Scope: freeze, window, export, command", order=order,
                            expand_by_default=False):
            self.freeze = gui.add_checkbox("freeze plots", False,
                                           hint="stop updating the charts (the loop runs on)")
            self.hold_axes = gui.add_checkbox(
                "hold y axes", False,
                hint="keep every y axis as it is: a zoom is kept, a trace that leaves its "
                     "axis is clipped")
            self.window = gui.add_dropdown("window", WINDOWS, initial_value=WINDOWS[0])
            self.export_csv = gui.add_button("export CSV", icon=viser.Icon.FILE_SPREADSHEET)
            self.export_png = gui.add_button("export PNG", icon=viser.Icon.PHOTO)
            self.copy_command = gui.add_button("copy as command", icon=viser.Icon.TERMINAL)
            self.command_text = gui.add_markdown("")
        self.freeze.on_update(lambda _e: self._plots.set_frozen(self.freeze.value))
        self.hold_axes.on_update(lambda _e: self._plots.set_axes_held(self.hold_axes.value))
        self.window.on_update(lambda _e: self._set_window())
        self.export_csv.on_click(lambda e: self._send(e.client, "csv"))
        self.export_png.on_click(lambda e: self._send(e.client, "png"))
        self.copy_command.on_click(lambda _e: self.show_command())

    def _set_window(self) -> None:
        if self.window.value not in WINDOWS:  # viser does not check a dropdown's value
            self.window.value = WINDOWS[0]
            return
        self._plots.set_window(float(self.window.value.split()[0]))

    def show_command(self) -> str:
        """Show (and return) the command line of the current configuration; select the
        text to copy it (a page cannot write the clipboard for the server)."""
        line, note = self._command()
        self.command_text.content = f"```\n{line}\n```" + (f"\n\n{note}" if note else "")
        return line

    def _send(self, client: viser.ClientHandle | None, kind: str) -> None:
        shown = self._plots.shown
        content = shown_csv(shown).encode() if kind == "csv" else shown_png(shown)
        name = f"rwp-twin-plots-{stamp()}.{kind}"
        targets = [client] if client is not None else []
        for target in targets:
            # save_immediately: the click is the request; viser's default instead shows
            # a notification with a link the user must click a second time.
            target.send_file_download(name, content, save_immediately=True)
