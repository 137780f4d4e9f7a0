"""Replay: play a recording of the loop through the same scene and plots, with a time slider.

A recording (:mod:`rwp_twin.runtime.recorder`) holds the runtime's telemetry
columns and its events. While a
replay is active, the publisher takes its frames from :class:`ReplayPanel`
instead of the live loop; the live loop keeps running untouched and "Back to
live" returns to it. The replay clock is the recording's loop time ``t``:
playing advances it by wall time × speed; the slider seeks.

*Load* reads the files on a thread of its own, never on viser's shared pool of
GUI callback threads: a path that blocks (a FIFO, a hung network share) would
otherwise hold those threads, and with them every input in every browser,
E-STOP included. A load that has not finished after :data:`LOAD_TIMEOUT` is
reported as given up; at most :data:`MAX_LOADS_IN_FLIGHT` may be reading at
once, so hung loads cannot pile up threads either.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import viser

from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.link import LoopStatus
from rwp_twin.dashboard.scene import TwinScene
from rwp_twin.dashboard.telemetry import TelemetryWindow, window_from_columns
from rwp_twin.errors import UserError
from rwp_twin.runtime.recorder import Recording

SPEEDS = ("0.25×", "0.5×", "1×", "2×", "4×")
"""Playback speeds offered."""
MODE_NAMES = ("disarmed", "armed", "e-stop", "faulted")
"""Supervisor modes by the telemetry column ``mode`` (as the runtime numbers them)."""
SLIDER_UPDATES_PER_SECOND = 5.0
"""How often the time slider follows playback (each move is a message to every browser)."""
LOAD_TIMEOUT = 10.0
"""A load still reading after this long is given up on and said so [s]."""
MAX_LOADS_IN_FLIGHT = 2
"""Loads that may be reading at once (hung ones included); more are refused at once."""


Loader = Callable[[str], Recording]
"""Path → recording (:func:`rwp_twin.runtime.recorder.load_recording`); UserError if not one."""


def recorded_backend(recording: Recording) -> str:
    """'sim' or 'can' from a recording's metadata (the backend's ``describe()``)."""
    backend = recording.meta.get("backend", "sim")
    if isinstance(backend, Mapping):
        backend = backend.get("backend", "sim")
    return str(backend)


class ReplayClock:
    """Replay time [s]: a position that advances with wall time × speed while playing."""

    def __init__(self, start: float, end: float) -> None:
        self.start, self.end = start, end
        self._position = start
        self._speed = 1.0
        self._since: float | None = None

    @property
    def playing(self) -> bool:
        """Whether time advances."""
        return self._since is not None

    def now(self, wall: float | None = None) -> float:
        """The replay time; playback stops at the end."""
        if self._since is not None:
            wall = time.perf_counter() if wall is None else wall
            position = self._position + self._speed * (wall - self._since)
            if position >= self.end:
                self._position, self._since = self.end, None
                return self.end
            return position
        return self._position

    def seek(self, position: float, wall: float | None = None) -> None:
        """Jump to ``position`` (clamped to the recording)."""
        playing = self.playing
        self._position = min(max(position, self.start), self.end)
        self._since = (time.perf_counter() if wall is None else wall) if playing else None

    def play(self, wall: float | None = None) -> None:
        """Start advancing (from the start again if at the end)."""
        if self._position >= self.end:
            self._position = self.start
        self._since = time.perf_counter() if wall is None else wall

    def pause(self, wall: float | None = None) -> None:
        """Stop advancing where it is."""
        self._position = self.now(wall)
        self._since = None

    def set_speed(self, speed: float, wall: float | None = None) -> None:
        """Replay seconds per wall second."""
        playing = self.playing
        self._position = self.now(wall)
        self._speed = speed
        self._since = (time.perf_counter() if wall is None else wall) if playing else None


class Replay:
    """A loaded recording as a feed: telemetry windows and status at the replay time."""

    def __init__(self, recording: Recording) -> None:
        self.name = recording.path.name
        self.backend = recorded_backend(recording)
        window = window_from_columns(recording.telemetry)
        if window is None or len(window) < 2:
            raise UserError(f"{recording.path}: the recording holds no telemetry")
        self.recording = recording
        self.full: TelemetryWindow = window
        self.mode = np.asarray(recording.telemetry.get("mode", window.armed.astype(float)))
        self.clock = ReplayClock(float(window.t[0]), float(window.t[-1]))
        self._safety = sorted(
            (float(e.get("t", math.nan)), str(e.get("what", "")), str(e.get("reason", "")))
            for e in recording.events if e.get("kind") in ("safety", "fault")
        )

    def window(self, seconds: float) -> TelemetryWindow:
        """The ``seconds`` of telemetry up to the replay time."""
        now = self.clock.now()
        t = self.full.t
        stop = max(int(np.searchsorted(t, now, side="right")), 1)
        return self.full.slice(int(np.searchsorted(t, now - seconds, side="left")), stop)

    def status(self) -> LoopStatus:
        """The supervisor's mode at the replay time and the last trip before it."""
        now = self.clock.now()
        index = max(int(np.searchsorted(self.full.t, now, side="right")) - 1, 0)
        code = int(self.mode[index])
        mode = MODE_NAMES[code] if 0 <= code < len(MODE_NAMES) else "unknown"
        fault = None
        if mode != "armed":
            earlier = [e for e in self._safety if e[0] <= now]
            if earlier:
                fault = f"{earlier[-1][1]}: {earlier[-1][2]}"
        return LoopStatus(connected=False, backend=self.backend, state="replay", mode=mode,
                          fault=fault, detail=f"replay of {self.name} at t = {now:.2f} s")


class _Attempt:
    """One background load: its path, its give-up timer, whether it was given up on."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.timer: threading.Timer | None = None
        self.given_up = False


class ReplayPanel:
    """The Replay tab: choose a recording, play, pause, seek, change speed, back to live."""

    def __init__(self, gui: viser.GuiApi, scene: TwinScene,
                 recordings: Callable[[], list[str]] | None, loader: Loader | None) -> None:
        self._gui, self._scene = gui, scene
        self._recordings, self._loader = recordings, loader
        self._lock = threading.RLock()
        self.replay: Replay | None = None
        self._live_label = ""
        self._last_slider = 0.0
        self._loads_lock = threading.Lock()
        self._loads: dict[_Attempt, str] = {}
        self._build()

    @property
    def active(self) -> bool:
        """Whether frames come from the replay."""
        return self.replay is not None

    def _build(self) -> None:
        gui = self._gui
        self.info = gui.add_markdown("Live. Choose a recording to replay it here.")
        choices = tuple(self._recordings()) if self._recordings else ()
        self.file = gui.add_dropdown("recording", choices or ("(none found)",))
        self.path = gui.add_text("or file path", "")
        self.load_button = gui.add_button("Load", icon=viser.Icon.FOLDER_OPEN)
        self.time = gui.add_slider("time [s]", min=0.0, max=1.0, step=0.001, initial_value=0.0,
                                   disabled=True)
        self.play_button = gui.add_button("Play / Pause", icon=viser.Icon.PLAYER_PLAY,
                                          disabled=True)
        self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1×", disabled=True)
        self.live_button = gui.add_button("Back to live", icon=viser.Icon.BROADCAST,
                                          disabled=True)
        self.guard = Guard(StatusLine(gui), self._lock)
        self.guard.bind_button(self.load_button, self._load_chosen)
        self.guard.bind_button(self.play_button, self.toggle)
        self.guard.bind_button(self.live_button, self.back_to_live)
        self.guard.bind(self.time, self._seek)
        self.guard.bind(self.speed, self._set_speed)

    # --- actions ----------------------------------------------------------------------------

    def _load_chosen(self) -> str:
        path = self.path.value.strip() or self.file.value
        if not path or path == "(none found)":
            raise UserError("replay: choose a recording or type the path of one")
        return self.start_load(path)

    def load(self, path: str) -> str:
        """Load the recording at ``path`` here and now, and show its start (paused)."""
        return self._show(path, self._read(path))

    def start_load(self, path: str) -> str:
        """Load ``path`` on a thread of its own; the outcome appears in the status line."""
        _refuse_csv(path)  # at once, whatever loader there is: a CSV is never a recording
        if self._loader is None:
            raise UserError("replay: no recording loader is available")
        with self._loads_lock:
            if len(self._loads) >= MAX_LOADS_IN_FLIGHT:
                waiting = ", ".join(Path(p).name or p for p in self._loads.values())
                raise UserError(f"replay: {len(self._loads)} loads are still reading ({waiting}): "
                                "a FIFO or a hung network path? Try again when they end")
            attempt = _Attempt(path)
            self._loads[attempt] = path
        threading.Thread(target=self._load_in_background, args=(attempt,), daemon=True,
                         name="replay-load").start()
        timer = threading.Timer(LOAD_TIMEOUT, self._give_up, args=(attempt,))
        timer.daemon = True
        timer.start()
        attempt.timer = timer
        return f"loading {Path(path).name or path}…"

    @property
    def loads_in_flight(self) -> int:
        """Loads still reading (hung ones included)."""
        with self._loads_lock:
            return len(self._loads)

    def _load_in_background(self, attempt: _Attempt) -> None:
        try:
            outcome: Recording | UserError = self._read(attempt.path)
        except UserError as exc:
            outcome = exc
        except Exception as exc:  # a loader bug must not vanish with its thread
            outcome = UserError(f"replay: {attempt.path}: {type(exc).__name__}: {exc}")
        with self._loads_lock:
            self._loads.pop(attempt, None)
            abandoned = attempt.given_up
        if attempt.timer is not None:
            attempt.timer.cancel()
        if abandoned:
            return
        # Under the guard's lock: the click that started this load reports "loading…" while
        # holding it, so an outcome written without it (a file rejected at once) was
        # overwritten by that progress message and the rejection never seen.
        with self._lock:
            try:
                if isinstance(outcome, UserError):
                    raise outcome
                self.guard.status.accepted(self._show(attempt.path, outcome))
            except UserError as exc:
                self.guard.status.reject(str(exc))
            except Exception as exc:  # a recording whose columns the replay cannot use
                self.guard.status.reject(f"replay: {attempt.path}: cannot be shown "
                                         f"({type(exc).__name__}: {exc})")

    def _give_up(self, attempt: _Attempt) -> None:
        with self._loads_lock:
            if attempt not in self._loads:
                return
            attempt.given_up = True
        with self._lock:  # as above: after the click's own "loading…"
            self.guard.status.reject(
                f"replay: {attempt.path} still unreadable after {LOAD_TIMEOUT:g} s "
                "(a FIFO or a hung network path?); gave up")

    def _read(self, path: str) -> Recording:
        _refuse_csv(path)
        if self._loader is None:
            raise UserError("replay: no recording loader is available")
        return self._loader(path)

    def _show(self, path: str, recording: Recording) -> str:
        with self._lock:
            replay = Replay(recording)
            clock = replay.clock
            if not self.active:
                self._live_label = self._scene.backend_label
            self.replay = replay
            self.time.max = clock.end
            self.time.min = clock.start
            self.guard.set(self.time, clock.start)
            for handle in (self.time, self.play_button, self.speed, self.live_button):
                handle.disabled = False
            name = replay.name
            self._scene.set_backend_label(f"REPLAY: {name}")
            problems = recording.problems()
            note = f"\n\n⚠ {problems}." if problems else ""
            self.info.content = (f"**Replaying** {name} ({replay.backend}), "
                                 f"{clock.end - clock.start:.1f} s. The live loop keeps "
                                 f"running.{note}")
            report = f"loaded {Path(path).name}: {clock.end - clock.start:.1f} s"
            return f"{report} ({problems})" if problems else report

    def toggle(self) -> str:
        """Play if paused, pause if playing."""
        replay = self._require()
        if replay.clock.playing:
            replay.clock.pause()
            return f"paused at t = {replay.clock.now():.2f} s"
        replay.clock.play()
        return "playing"

    def back_to_live(self) -> str:
        """Leave the replay; frames come from the live loop again."""
        with self._lock:
            self._require()
            self.replay = None
            for handle in (self.time, self.play_button, self.speed, self.live_button):
                handle.disabled = True
            self._scene.set_backend_label(self._live_label)
            self.info.content = "Live. Choose a recording to replay it here."
            return "back to live"

    def _seek(self, value: Any) -> str:
        replay = self._require()
        replay.clock.seek(float(value))
        return f"t = {replay.clock.now():.2f} s"

    def _set_speed(self, value: Any) -> str:
        replay = self._require()
        if value not in SPEEDS:
            raise UserError(f"speed: {value!r} is not one of {', '.join(SPEEDS)}")
        replay.clock.set_speed(float(value.rstrip("×")))
        return f"speed {value}"

    def _require(self) -> Replay:
        if self.replay is None:
            raise UserError("replay: load a recording first")
        return self.replay

    # --- feed -------------------------------------------------------------------------------

    def window(self, seconds: float) -> TelemetryWindow | None:
        """The replay's window (the publisher calls this while :attr:`active`)."""
        replay = self.replay
        if replay is None:
            return None
        self._follow(replay)
        return replay.window(seconds)

    def status(self) -> LoopStatus:
        """The replay's status at its current time."""
        replay = self.replay
        if replay is None:
            return LoopStatus(connected=False, backend="sim", state="live")
        return replay.status()

    def changed_elsewhere(self) -> bool:
        """A recording does not change."""
        return False

    def _follow(self, replay: Replay) -> None:
        """Move the slider with playback, a few times a second."""
        wall = time.perf_counter()
        if replay.clock.playing and wall - self._last_slider >= 1.0 / SLIDER_UPDATES_PER_SECOND:
            self._last_slider = wall
            self.guard.set(self.time, round(replay.clock.now(), 3))


def _refuse_csv(path: str) -> None:
    """A log of the authors' (tests/data/rig-2018) is a CSV, not a recording folder: say
    where such a log is used instead of only that a meta.json is missing."""
    if path.lower().endswith(".csv") and Path(path).is_file():
        raise UserError(f"replay: {path} is a CSV log, not a recording folder (what "
                        "`--record DIR` writes); run an estimator over it with "
                        "'Run estimator on log' below, or fit it in the Identify folder")
