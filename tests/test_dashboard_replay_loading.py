"""Loading recordings: damaged ones load what is readable, blocked ones never starve the GUI.

Probe findings 3, 8 and 15: one bad CSV row or a non-UTF-8 tail made a recording
unloadable; a meta.json of `[]`, one without `columns` and an events line `5` gave
tracebacks; a path that blocks (a FIFO, a hung network share) held viser's callback
threads until every input in every browser, E-STOP included, was dead.
"""

from __future__ import annotations

import json
import os
import threading
import time

import msgspec
import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from rwp_twin.dashboard import replay as replay_module
from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import _camera_message
from rwp_twin.dashboard.replay import MAX_LOADS_IN_FLIGHT, Replay, ReplayPanel
from rwp_twin.dashboard.scene import TwinGeometry, TwinScene
from rwp_twin.errors import UserError
from rwp_twin.params import design_study
from rwp_twin.runtime.recorder import Recorder, RecordingError, load_recording, recording_meta
from rwp_twin.runtime.telemetry import TELEMETRY_COLUMNS, TelemetryReader, TelemetryWriter

RATE = 100.0
TICKS = 300


@pytest.fixture
def recording(tmp_path):
    writer = TelemetryWriter.private(rate=RATE, seconds=TICKS / RATE + 1)
    path = tmp_path / "run"
    recorder = Recorder(path, TelemetryReader(writer.buffer), recording_meta(backend="sim"))
    for k in range(TICKS):
        row = np.zeros(len(TELEMETRY_COLUMNS))
        row[0], row[1] = k, k / RATE
        writer.write(row, now=k / RATE)
    writer.event({"t": 0.5, "tick": 50, "kind": "safety", "what": "tilt", "reason": "test"})
    recorder.drain()
    recorder.close("test")
    return path


def _replace_line(path, number: int, text: bytes) -> None:
    lines = path.read_bytes().split(b"\n")
    lines[number - 1] = text
    path.write_bytes(b"\n".join(lines))


def test_a_bad_row_and_a_non_utf8_tail_skip_only_themselves(recording):
    csv = recording / "telemetry.csv"
    _replace_line(csv, 101, b"1,2,not-a-number")             # wrong width
    width = len(TELEMETRY_COLUMNS)
    _replace_line(csv, 151, b",".join([b"x"] * width))        # right width, not numbers
    with csv.open("ab") as f:
        f.write(b"\xff\xfe\x00garbage," * 3 + b"\n")          # a non-UTF-8 tail
    loaded = load_recording(recording)
    assert loaded.bad_rows == (101, 151, TICKS + 2)
    assert len(loaded["t"]) == TICKS - 2
    assert "telemetry.csv rows skipped at line 101, line 151" in loaded.problems()
    replay = Replay(loaded)
    assert replay.clock.end == pytest.approx((TICKS - 1) / RATE)


def test_an_events_line_that_is_not_an_object_is_skipped(recording):
    with (recording / "events.jsonl").open("a") as f:
        f.write("5\n[1, 2]\n")
    loaded = load_recording(recording)
    assert len(loaded.bad_events) == 2 and "events.jsonl lines skipped" in loaded.problems()
    assert all(isinstance(e, dict) for e in loaded.events)
    Replay(loaded).status()


@pytest.mark.parametrize("meta, message", [
    ([], "not a JSON object"),
    ({"format": "rwp-twin recording", "format_version": 1}, "no 'columns' list"),
    ({"format": "rwp-twin recording", "format_version": 1, "columns": [5]}, "needs a 'name'"),
    ("[" * 100_000, "cannot read"),
])
def test_a_bad_meta_json_is_refused_with_the_reason(recording, meta, message):
    text = meta if isinstance(meta, str) else json.dumps(meta)
    (recording / "meta.json").write_text(text)
    with pytest.raises(RecordingError, match=message):
        load_recording(recording)


def test_a_fifo_is_refused_at_once_instead_of_blocking(recording):
    (recording / "telemetry.csv").unlink()
    os.mkfifo(recording / "telemetry.csv")
    started = time.monotonic()
    with pytest.raises(RecordingError, match="not a regular file"):
        load_recording(recording)
    assert time.monotonic() - started < 1.0


@pytest.fixture
def panel():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    release = threading.Event()

    def hanging_loader(path: str):
        release.wait(60.0)  # a hung network path
        raise UserError(f"{path}: released")

    scene = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "simulated plant")
    yield ReplayPanel(server.gui, scene, None, hanging_loader), release
    release.set()
    server.stop()


def test_hung_loads_are_capped_given_up_on_and_never_block_the_caller(panel, monkeypatch):
    monkeypatch.setattr(replay_module, "LOAD_TIMEOUT", 0.3)
    replay_panel, release = panel
    started = time.monotonic()
    replies = []
    for _ in range(40):
        try:
            replies.append(replay_panel.start_load("/net/hung/run"))
        except UserError as exc:
            replies.append(str(exc))
    assert time.monotonic() - started < 2.0, "clicking Load waited for the hung loads"
    assert replies[:MAX_LOADS_IN_FLIGHT] == ["loading run…"] * MAX_LOADS_IN_FLIGHT
    assert all("loads are still reading" in r for r in replies[MAX_LOADS_IN_FLIGHT:])
    assert replay_panel.loads_in_flight == MAX_LOADS_IN_FLIGHT
    deadline = time.monotonic() + 10.0
    while not all(a.given_up for a in list(replay_panel._loads)):
        assert time.monotonic() < deadline, "a hung load was never given up on"
        time.sleep(0.02)
    assert "gave up" in replay_panel.guard.status.text
    release.set()
    deadline = time.monotonic() + 10.0
    while replay_panel.loads_in_flight:
        assert time.monotonic() < deadline, "released loads did not end"
        time.sleep(0.02)
    assert "gave up" in replay_panel.guard.status.text, "an abandoned load reported late"


def test_a_damaged_recording_loads_in_the_panel_and_says_what_was_skipped(recording):
    _replace_line(recording / "telemetry.csv", 101, b"1,2,not-a-number")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "sim")
        replay_panel = ReplayPanel(server.gui, scene, None, load_recording)
        replay_panel.start_load(str(recording))
        deadline = time.monotonic() + 20.0
        while not replay_panel.guard.status.text.startswith("loaded"):
            assert time.monotonic() < deadline, replay_panel.guard.status.text
            time.sleep(0.02)
        assert replay_panel.active
        assert "rows skipped at line 101" in replay_panel.info.content
        (recording / "meta.json").write_text("[]")
        replay_panel.start_load(str(recording))
        while "not a JSON object" not in replay_panel.guard.status.text:
            assert time.monotonic() < deadline, replay_panel.guard.status.text
            time.sleep(0.02)
        assert replay_panel.guard.status.rejected
    finally:
        server.stop()


def _click(socket, button) -> None:
    socket.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": button._impl.uuid,
                                        "updates": {"value": True}}))


@pytest.mark.serial  # a real-time loop process (docs/testing.md)
def test_estop_acts_while_forty_loads_hang(tmp_path):
    """The probe's reproduction through the websocket: 40 Loads of a blocked path, then E-STOP."""
    release = threading.Event()

    def hanging_loader(path: str):
        release.wait(120.0)
        raise UserError("released")

    link = start(LoopRequest(name=f"test-replay-hang-{os.getpid()}", params=design_study(),
                             rate=200.0), "sim")
    board = Dashboard(link, port=0, load_recording=hanging_loader)
    try:
        board.replay.path.value = str(tmp_path / "blocked")
        with connect(board.websocket_url, subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=10) as socket:
            socket.send(_camera_message())
            for _ in range(40):
                _click(socket, board.replay.load_button)
            _click(socket, board.panels.inputs["button_estop"])
            deadline = time.monotonic() + 10.0
            while board.link.status().mode != "e-stop":
                assert time.monotonic() < deadline, (
                    f"E-STOP did not act within 10 s behind 40 hung loads "
                    f"(mode {board.link.status().mode}, {board.replay.loads_in_flight} loading)")
                time.sleep(0.05)
        assert board.replay.loads_in_flight <= MAX_LOADS_IN_FLIGHT
    finally:
        release.set()
        board.stop()
        stop_owned(link)
