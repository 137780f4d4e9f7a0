"""The *record* button (issue 22 item 8): a new folder per recording, never one that exists.

A recording made from the dashboard of a live simulated loop loads back complete (the
recorder drained the ring and wrote its end event on *stop recording*); a name already
taken, by a folder holding the user's file or by a plain file, is skipped and what was
there is left as it was. In Chromium the same through the page's buttons is in
tests/test_dashboard_scope_browser.py.
"""

from __future__ import annotations

import time

import pytest

from rwp_twin.dashboard import record
from rwp_twin.dashboard.record import new_recording_folder
from rwp_twin.runtime.recorder import load_recording
from tests.runtime_helpers import rig_dashboard


def test_a_taken_name_is_skipped_and_left_as_it_was(tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "mine.txt").write_text("the user's")
    (tmp_path / "rec-2").write_text("a file of the user's")
    made = new_recording_folder(tmp_path, "rec")
    assert made == tmp_path / "rec-3" and made.is_dir() and not any(made.iterdir())
    assert (tmp_path / "rec" / "mine.txt").read_text() == "the user's"
    assert (tmp_path / "rec-2").read_text() == "a file of the user's"
    assert new_recording_folder(tmp_path / "new" / "deeper", "rec").is_dir()  # made as needed


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-record") as board:
        yield board


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@pytest.mark.serial  # a real-time loop in a process (docs/testing.md)
def test_record_and_stop_make_a_complete_recording_in_a_fresh_folder(dashboard, tmp_path,
                                                                      monkeypatch):
    panel = dashboard.record
    panel.folder = tmp_path
    monkeypatch.setattr(record, "stamp", lambda: "T")  # two recordings, one name
    taken = tmp_path / "rec-T"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    report = panel.start()
    assert panel.path == tmp_path / "rec-T-2" and str(panel.path) in report
    with pytest.raises(Exception, match="already recording"):
        panel.start()
    csv = panel.path / "telemetry.csv"
    _wait(lambda: csv.is_file() and len(csv.read_text().splitlines()) > 200, 30,
          "200 rows written by the recorder")
    assert "recorded into" in panel.stop()
    recording = load_recording(panel.path)
    assert recording.complete, "no end event: the recorder was killed, not stopped"
    assert recording.events[-1]["reason"] == "stopped on request"
    assert len(recording["tick"]) > 200
    ticks = recording["tick"]
    assert (ticks[1:] > ticks[:-1]).all(), "rows repeated or out of order"
    # A tick the loop missed under load is skipped by the loop itself (its index is the
    # deadline's); rows the recorder fell behind on would be a "lost" event.
    assert not [e for e in recording.events if e.get("what") == "lost"]
    assert sorted(p.name for p in taken.iterdir()) == ["notes.txt"]  # the user's, untouched
    # The next one again gets a folder of its own.
    panel.start()
    assert panel.path == tmp_path / "rec-T-3"
    panel.stop()
    assert load_recording(tmp_path / "rec-T-3").complete
