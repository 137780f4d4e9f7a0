"""The *record* button: a recording of the live loop from the page, into a folder of its own.

*record* starts the runtime's recorder process (``rwp_twin.runtime.recorder``, the one
``--record DIR`` starts) on the loop's shared telemetry, writing into a new folder
``rec-<UTC stamp>`` inside the recordings folder (``serve --recordings DIR``, default
``./recordings``, created if missing). The folder is made with an exclusive ``mkdir``: a
folder that exists already, the user's or an earlier recording's, is never written into;
the next name (``-2``, ``-3`` …) is taken instead. *stop recording* sends the recorder
SIGTERM, on which it drains the ring and writes its end event. A recording starts with
the seconds the loop's ring still holds from before the click (a scope's pre-trigger); it
also ends when the loop stops or is replaced (a backend switch). The status line names
the folder.
"""

from __future__ import annotations

import os
import subprocess
import threading
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import viser

from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.scope import stamp
from rwp_twin.errors import UserError
from rwp_twin.runtime.process import params_to_plain
from rwp_twin.runtime.recorder import recording_meta, start_recorder

STOP_GRACE = 5.0
"""Seconds the recorder gets to drain and close after SIGTERM before it is killed."""
MAX_SUFFIX = 1000
"""Names tried after the first (``-2`` … ``-1000``) before giving up."""


def new_recording_folder(parent: Path, base: str) -> Path:
    """Make and return a new empty folder ``parent/base`` (or ``base-2``, ``base-3`` …).

    ``os.mkdir`` fails on an existing name, so nothing already there (a file or folder of
    the user's, a recording made a moment earlier by another page) is ever reused.
    """
    parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, MAX_SUFFIX + 1):
        folder = parent / (base if n == 1 else f"{base}-{n}")
        try:
            os.mkdir(folder)
        except FileExistsError:
            continue
        return folder
    raise UserError(f"record: {parent}: {MAX_SUFFIX} folders named {base}… exist already")


class RecordPanel:
    """The *record* and *stop recording* buttons with their status line."""

    def __init__(self, gui: viser.GuiApi, link: Callable[[], Any], folder: Path) -> None:
        self._link, self.folder = link, folder
        self._lock = threading.Lock()
        self.recorder: subprocess.Popen | None = None
        self.path: Path | None = None
        """The folder of the recording in progress or last made (None before any)."""
        self.record_button = gui.add_button("record", icon=viser.Icon.PLAYER_RECORD,
                                            color="red", hint=f"a new folder in {folder}")
        self.stop_button = gui.add_button("stop recording", icon=viser.Icon.PLAYER_STOP,
                                          disabled=True)
        self.guard = Guard(StatusLine(gui))
        self.guard.bind_button(self.record_button, self.start)
        self.guard.bind_button(self.stop_button, self.stop)

    @property
    def recording(self) -> bool:
        """Whether a recorder runs."""
        return self.recorder is not None and self.recorder.poll() is None

    def start(self) -> str:
        """Start recording into a new folder; the report names it."""
        with self._lock:
            if self.recording:
                raise UserError(f"record: already recording into {self.path}")
            link = self._link()
            reader = getattr(getattr(link, "client", None), "telemetry", None)
            segment = getattr(reader, "segment", None)
            if segment is None:
                raise UserError("record: this loop has no shared telemetry to record")
            path = new_recording_folder(self.folder, f"rec-{stamp()}")
            meta = recording_meta(
                name=link.client.name, params=params_to_plain(link.params),
                limits=asdict(link.limits), backend=link.backend,
                command=["rwp-twin serve", "record button"])
            try:
                self.recorder = start_recorder(path, segment.name, meta, midway=True)
            except Exception as exc:
                os.rmdir(path)  # still empty: the recorder refused before writing
                raise UserError(f"record: {exc}") from exc
            self.path = path
            self.record_button.disabled, self.stop_button.disabled = True, False
            return f"recording into {path}"

    def stop(self) -> str:
        """End the recording (the recorder drains the ring and writes its end event)."""
        with self._lock:
            recorder, self.recorder = self.recorder, None
            self.record_button.disabled, self.stop_button.disabled = False, True
            if recorder is None:
                raise UserError("stop recording: nothing is being recorded")
            if recorder.poll() is None:
                recorder.terminate()
                try:
                    recorder.wait(STOP_GRACE)
                except subprocess.TimeoutExpired:
                    recorder.kill()
                    recorder.wait(STOP_GRACE)
            return f"recorded into {self.path}"

    def close(self) -> None:
        """Stop a recording in progress (the dashboard stops or switches loops)."""
        if self.recorder is not None:
            self.stop()
