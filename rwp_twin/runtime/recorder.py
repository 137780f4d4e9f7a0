"""Recording a run as it happens, in its own process, and loading a recording back.

A recording is a directory that common tools open directly::

    meta.json       written at the start: format, columns with units, parameters,
                    initial tunables, loop config, backend, software versions
    telemetry.csv   header ``name [unit]``, then one row per tick (``nan``: no value)
    events.jsonl    one JSON object per line: t, tick, kind, what, reason, details;
                    commands, tunables changes, safety events and faults

The recorder is a separate process that copies new rows and events out of the
loop's shared-memory ring every 50 ms and flushes both files each time, so a
killed recorder loses at most the last 50 ms. When the *loop* dies (even by
SIGKILL), the ring stays readable and the recorder drains it completely before
writing a final ``{"kind": "recording", "what": "end"}`` event. The loader
loads what is readable (a truncated last line, a bad row, a non-UTF-8 tail are
skipped and listed) and refuses, with the reason, what it cannot serve.
"""

from __future__ import annotations

import contextlib
import io
import json
import platform
import select
import signal
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.runtime.shm import pid_alive
from rwp_twin.runtime.telemetry import TELEMETRY_COLUMNS, TelemetryReader

FORMAT = "rwp-twin recording"
FORMAT_VERSION = 1
FLUSH_INTERVAL = 0.05
"""How often the recorder copies and flushes [s]: the most a killed recorder loses."""
_ROW_FORMAT = "%.12g"


class RecordingError(UserError):
    """A recording cannot be written or read; the message names the path and the reason."""


def software_versions() -> dict[str, str]:
    """Versions that shape a run's numbers."""
    import numba
    import scipy

    from rwp_twin import __version__

    return {
        "rwp_twin": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }


def recording_meta(**sections: Any) -> dict[str, Any]:
    """``meta.json`` content: format header, columns, versions, then ``sections``."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "host": platform.node(),
        "versions": software_versions(),
        "columns": [c.__dict__ for c in TELEMETRY_COLUMNS],
        **sections,
    }


def check_new_recording(path: str | Path) -> Path:
    """``path`` as a Path if a recording can be created there, else RecordingError."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise RecordingError(f"{path}: already exists and is not an empty directory")
    if not path.parent.exists():
        raise RecordingError(f"{path}: parent directory {path.parent} does not exist")
    return path


def _header(columns: Any) -> str:
    return ",".join(
        c["name"] if c["unit"] in ("", "1") else f"{c['name']} [{c['unit']}]" for c in columns
    )


class Recorder:
    """Copies a loop's telemetry ring and event log into a recording directory."""

    def __init__(self, path: str | Path, reader: TelemetryReader, meta: dict[str, Any],
                 midway: bool = False) -> None:
        self.path = check_new_recording(path)
        self.path.mkdir(exist_ok=True)
        (self.path / "meta.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
        self.reader = reader
        self._csv: TextIO = open(self.path / "telemetry.csv", "w", encoding="utf-8")
        self._events: TextIO = open(self.path / "events.jsonl", "w", encoding="utf-8")
        self._csv.write(_header(meta["columns"]) + "\n")
        self._csv.flush()
        # Midway (the dashboard's record button on a running loop): from near the oldest row
        # the ring still holds (the seconds before the click) and no "lost" rows before them;
        # a second of rows spare, which the loop overwrites before the first drain reads them.
        self._next_row, self._next_event = 0, 0
        if midway:
            oldest_row, self._next_event = reader.oldest()
            self._next_row = min(oldest_row + int(reader.rate), reader.head)
        self.rows = 0
        self.rows_lost = 0

    def drain(self) -> int:
        """Write the rows and events that arrived since the last call, then flush; row count."""
        start, rows, lost = self.reader.rows_since(self._next_row)
        if len(rows):
            buffer = io.StringIO()
            np.savetxt(buffer, rows, fmt=_ROW_FORMAT, delimiter=",")
            self._csv.write(buffer.getvalue())
        self._next_row = start + len(rows)
        events, self._next_event, events_lost = self.reader.events_since(self._next_event)
        if lost or events_lost:
            self.rows_lost += lost
            events.append({
                "kind": "recording", "what": "lost", "reason": "recorder fell behind the ring",
                "rows": lost, "events": events_lost,
            })
        for event in events:
            self._events.write(json.dumps(event, default=str) + "\n")
        self._csv.flush()
        self._events.flush()
        self.rows += len(rows)
        return len(rows)

    def run(self, writer_alive: Callable[[], bool],
            stop_requested: Callable[[], bool] = lambda: False) -> str:
        """Record until the loop stops or vanishes, or ``stop_requested()`` (SIGTERM of the
        recorder process: the dashboard's *stop recording*); returns how it ended."""
        while True:
            self.drain()
            if self.reader.state in ("stopped", "faulted"):
                ended = f"loop {self.reader.state}"
                break
            if not writer_alive():
                ended = "loop process vanished"
                break
            if stop_requested():
                ended = "stopped on request"
                break
            time.sleep(FLUSH_INTERVAL)
        self.drain()
        self.close(ended)
        return ended

    def close(self, ended: str) -> None:
        """Write the end event and close both files."""
        end = {
            "kind": "recording", "what": "end", "reason": ended,
            "rows": self.rows, "rows_lost": self.rows_lost,
        }
        self._events.write(json.dumps(end) + "\n")
        self._csv.close()
        self._events.close()


def start_recorder(
    path: Path, segment: str, meta: dict[str, Any], timeout: float = 30.0,
    midway: bool = False,
) -> subprocess.Popen:
    """Spawn a recorder process on telemetry segment ``segment``; returns once it attached.
    ``midway``: the loop runs already (see :class:`Recorder`)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin.runtime.recorder"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        # A terminal's Ctrl-C must reach only the loop, which then ends the recording.
        start_new_session=True,
    )
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(json.dumps({"path": str(path), "segment": segment, "meta": meta,
                                 "midway": midway}, default=str))
    proc.stdin.close()
    line = _read_line(proc, timeout)
    reply = json.loads(line) if line else {"error": "recorder exited before it was ready"}
    if "error" in reply:
        proc.wait(timeout)
        raise RecordingError(f"{path}: {reply['error']}")
    return proc


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    return proc.stdout.readline() if ready else ""


def _main() -> int:
    """Recorder process: spec on stdin, one ready line on stdout, then record."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGTERM ends the recording as the loop's stop does: drained, with its end event. The
    # handler is in place before the ready line: a stop sent the moment start_recorder
    # returned (the dashboard's record then stop) killed the recorder with no end event.
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda _signum, _frame: stop.set())
    spec = json.loads(sys.stdin.read())
    try:
        reader = TelemetryReader.attach(spec["segment"])
        recorder = Recorder(spec["path"], reader, spec["meta"], spec.get("midway", False))
    except (OSError, ValueError) as exc:
        print(json.dumps({"error": str(exc)}), flush=True)
        return 1
    print(json.dumps({"ready": True}), flush=True)
    with contextlib.suppress(OSError):
        sys.stdout.close()
    pid = reader.writer_pid
    recorder.run(lambda: pid_alive(pid), stop.is_set)
    return 0


# --- loading ------------------------------------------------------------------


@dataclass(frozen=True)
class Recording:
    """A loaded recording."""

    path: Path
    meta: dict[str, Any]
    telemetry: dict[str, np.ndarray]
    """Column name → 1-D array, one entry per tick."""
    events: list[dict[str, Any]]
    complete: bool
    """Whether the recorder wrote its end event (False after it was killed)."""
    truncated_lines: int
    """Lines dropped: partial last lines, and unreadable rows and events."""
    bad_rows: tuple[int, ...] = ()
    """Line numbers in telemetry.csv (header = 1) of rows that could not be read."""
    bad_events: tuple[int, ...] = ()
    """Line numbers in events.jsonl of lines that are not JSON objects."""

    def __getitem__(self, name: str) -> np.ndarray:
        return self.telemetry[name]

    @property
    def units(self) -> dict[str, str]:
        """Column name → unit."""
        return {c["name"]: c.get("unit", "") for c in self.meta["columns"]}

    def problems(self) -> str | None:
        """One line on what could not be read (None when everything could)."""
        parts = []
        if self.bad_rows:
            parts.append(f"telemetry.csv rows skipped at {_line_list(self.bad_rows)}")
        if self.bad_events:
            parts.append(f"events.jsonl lines skipped at {_line_list(self.bad_events)}")
        return "; ".join(parts) if parts else None


def _line_list(lines: tuple[int, ...], shown: int = 5) -> str:
    text = ", ".join(f"line {n}" for n in lines[:shown])
    return text + (f" and {len(lines) - shown} more" if len(lines) > shown else "")


def _complete_lines(text: str) -> tuple[list[tuple[int, str]], int]:
    """Numbered non-empty lines of ``text`` (first = 1) without a partial (unterminated) last
    line; (lines, dropped)."""
    lines = text.split("\n")
    tail = lines.pop()  # "" when the text ends with a newline
    return [(n, line) for n, line in enumerate(lines, 1) if line], int(bool(tail))


def _read_text(path: Path) -> str:
    """A recording file as text; bytes that are not UTF-8 become U+FFFD (their rows are
    then skipped as unreadable). Refuses what is not a regular file: opening a FIFO would
    block until someone writes to it."""
    info = path.stat()
    if not stat.S_ISREG(info.st_mode):
        raise RecordingError(f"{path}: not a regular file (a FIFO, device or directory)")
    return path.read_bytes().decode("utf-8", errors="replace")


def _column_names(path: Path, meta: Any) -> list[str]:
    """The telemetry column names from meta.json, or a RecordingError saying what is wrong."""
    if not isinstance(meta, dict):
        raise RecordingError(
            f"{path}: meta.json is not a JSON object (found {type(meta).__name__})")
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise RecordingError(f"{path}: meta.json is not an {FORMAT} of version {FORMAT_VERSION}")
    columns = meta.get("columns")
    if not isinstance(columns, list) or not columns:
        raise RecordingError(
            f"{path}: meta.json has no 'columns' list, so the telemetry cannot be read")
    names = [c.get("name") if isinstance(c, dict) else None for c in columns]
    if not all(isinstance(n, str) and n for n in names):
        raise RecordingError(f"{path}: meta.json: every entry of 'columns' needs a 'name'")
    return [str(n) for n in names]


def _parse_rows(lines: list[tuple[int, str]], width: int) -> tuple[np.ndarray, list[int]]:
    """Rows of ``width`` numbers; (array, line numbers of rows that are not)."""
    shaped = [(n, line) for n, line in lines if line.count(",") == width - 1]
    bad = [n for n, line in lines if line.count(",") != width - 1]
    if not shaped:
        return np.zeros((0, width)), bad
    try:  # the common case, fast: every row parses
        return np.loadtxt(io.StringIO("\n".join(line for _, line in shaped)), delimiter=",",
                          ndmin=2), bad
    except ValueError:
        pass
    good = []
    for n, line in shaped:
        try:
            good.append([float(cell) for cell in line.split(",")])
        except ValueError:
            bad.append(n)
    data = np.array(good, dtype=float).reshape(-1, width)
    return data, sorted(bad)


def load_recording(path: str | Path) -> Recording:
    """Read a recording directory; RecordingError naming the file and the reason.

    What is readable is loaded: a row that is not ``len(columns)`` numbers, an
    events line that is not a JSON object, bytes that are not UTF-8 are
    skipped and listed in ``bad_rows``/``bad_events`` (:meth:`Recording.problems`).
    """
    path = Path(path)
    try:
        meta = json.loads(_read_text(path / "meta.json"))
        csv_text = _read_text(path / "telemetry.csv")
        events_text = _read_text(path / "events.jsonl")
    except FileNotFoundError as exc:
        missing = Path(exc.filename).name
        raise RecordingError(f"{path}: not a recording ({missing} missing)") from None
    except RecordingError:
        raise
    except (OSError, ValueError, RecursionError) as exc:
        raise RecordingError(f"{path}: cannot read: {exc}") from None
    names = _column_names(path, meta)
    lines, dropped = _complete_lines(csv_text)
    data, bad_rows = _parse_rows(lines[1:], len(names))
    telemetry = {name: data[:, i].copy() for i, name in enumerate(names)}
    event_lines, events_dropped = _complete_lines(events_text)
    events, bad_events = [], []
    for n, line in event_lines:
        try:
            event = json.loads(line)
        except (ValueError, RecursionError):
            event = None
        if isinstance(event, dict):
            events.append(event)
        else:
            bad_events.append(n)
    last = events[-1] if events else {}
    complete = last.get("kind") == "recording" and last.get("what") == "end"
    return Recording(path, meta, telemetry, events, complete,
                     dropped + events_dropped + len(bad_rows) + len(bad_events),
                     tuple(bad_rows), tuple(bad_events))


if __name__ == "__main__":
    sys.exit(_main())
