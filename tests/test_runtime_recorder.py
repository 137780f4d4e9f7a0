"""Recorder and loader: what goes in comes out, partial last lines, lost rows, bad paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rwp_twin.runtime.recorder import (
    Recorder,
    RecordingError,
    check_new_recording,
    load_recording,
    recording_meta,
)
from rwp_twin.runtime.telemetry import COLUMN_NAMES, TelemetryReader, TelemetryWriter

NCOLS = len(COLUMN_NAMES)


def row(n: int) -> list[float]:
    values = [n * 1e-3 + i * 0.25 for i in range(NCOLS)]
    values[0] = float(n)
    values[5] = np.nan  # a channel without a value
    return values


def record(tmp_path, rows: int, capacity_seconds: float = 1.0):
    writer = TelemetryWriter.private(rate=1000.0, seconds=capacity_seconds)
    recorder = Recorder(tmp_path / "run", TelemetryReader(writer.buffer), recording_meta(test=1))
    for n in range(rows // 2):
        writer.write(row(n), 0.0)
    writer.event({"t": 0.1, "tick": 100, "kind": "safety", "what": "tilt cut-off", "reason": "r"})
    recorder.drain()
    for n in range(rows // 2, rows):
        writer.write(row(n), 0.0)
    recorder.drain()
    return recorder


def test_a_recording_loads_back_exactly(tmp_path):
    recorder = record(tmp_path, 400)
    recorder.close("test over")
    loaded = load_recording(tmp_path / "run")
    assert loaded.complete and loaded.truncated_lines == 0
    expected = np.array([row(n) for n in range(400)])
    for i, name in enumerate(COLUMN_NAMES):
        np.testing.assert_allclose(loaded[name], expected[:, i], rtol=1e-11, equal_nan=True)
    assert loaded.events[0]["what"] == "tilt cut-off"
    assert loaded.events[-1] == {"kind": "recording", "what": "end", "reason": "test over",
                                 "rows": 400, "rows_lost": 0}
    assert loaded.units["theta_hat"] == "rad" and loaded.meta["test"] == 1
    header = (tmp_path / "run" / "telemetry.csv").read_text().splitlines()[0]
    assert header.startswith("tick,t [s],lateness [s]")


def test_partial_last_lines_are_dropped_not_fatal(tmp_path):
    recorder = record(tmp_path, 100)
    recorder._csv.write("100,0.1,0.2")  # a row cut off mid-write
    recorder._events.write('{"kind": "safety", "wh')
    recorder._csv.flush()
    recorder._events.flush()
    loaded = load_recording(tmp_path / "run")  # as after a SIGKILL: no end event
    assert not loaded.complete
    assert loaded.truncated_lines == 2
    assert len(loaded["tick"]) == 100 and loaded["tick"][-1] == 99


def test_rows_overwritten_before_the_recorder_read_them_are_reported(tmp_path):
    recorder = record(tmp_path, 200, capacity_seconds=0.05)  # 50-row ring, 100 rows per drain
    recorder.close("test over")
    loaded = load_recording(tmp_path / "run")
    lost = [e for e in loaded.events if e["what"] == "lost"]
    assert sum(e["rows"] for e in lost) == 200 - len(loaded["tick"]) > 0


def test_an_existing_recording_is_never_overwritten(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "telemetry.csv").write_text("precious")
    with pytest.raises(RecordingError, match="already exists"):
        check_new_recording(tmp_path / "old")
    with pytest.raises(RecordingError, match="parent directory"):
        check_new_recording(tmp_path / "missing" / "run")


def test_loading_something_else_says_what_is_wrong(tmp_path):
    with pytest.raises(RecordingError, match=r"meta\.json missing"):
        load_recording(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"format": "other"}))
    (tmp_path / "telemetry.csv").write_text("")
    (tmp_path / "events.jsonl").write_text("")
    with pytest.raises(RecordingError, match="is not an rwp-twin recording"):
        load_recording(tmp_path)
