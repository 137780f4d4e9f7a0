"""Replay: clock arithmetic, a recording written by the runtime's recorder, the Replay tab."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser

from rwp_twin.dashboard.replay import Replay, ReplayClock, ReplayPanel
from rwp_twin.dashboard.scene import TwinGeometry, TwinScene, y_rotation
from rwp_twin.errors import UserError
from rwp_twin.params import design_study
from rwp_twin.runtime.recorder import Recorder, load_recording, recording_meta
from rwp_twin.runtime.telemetry import COLUMN_INDEX, COLUMN_NAMES, TelemetryReader, TelemetryWriter

RATE = 500.0
SECONDS = 4.0


def test_clock_plays_pauses_seeks_and_stops_at_the_end():
    clock = ReplayClock(10.0, 20.0)
    assert clock.now(wall=0.0) == 10.0 and not clock.playing
    clock.play(wall=100.0)
    assert clock.now(wall=103.0) == pytest.approx(13.0)
    clock.set_speed(2.0, wall=103.0)
    assert clock.now(wall=104.0) == pytest.approx(15.0)
    clock.pause(wall=104.0)
    assert clock.now(wall=999.0) == pytest.approx(15.0)
    clock.seek(25.0)
    assert clock.now() == 20.0
    clock.play(wall=0.0)  # from the end: restarts at the beginning
    assert clock.now(wall=1.0) == pytest.approx(12.0)
    assert clock.now(wall=50.0) == 20.0 and not clock.playing


def _row(k: int) -> list[float]:
    row = [math.nan] * len(COLUMN_NAMES)
    t = k / RATE
    values = {
        "tick": k, "t": t, "lateness": 1e-5, "overruns": 0, "theta_measured": 0.1 * t + 0.01,
        "wheel_angle_measured": 2.0 * t, "theta_hat": 0.1 * t, "theta_dot_hat": 0.1,
        "wheel_speed_hat": 2.0, "bias_hat": 0.01, "current_command": 0.2,
        "armed": float(t < 3.0), "mode": 1.0 if t < 3.0 else 0.0, "theta": 0.1 * t,
        "theta_dot": 0.1, "wheel_angle": 2.0 * t, "wheel_speed": 2.0, "bias_injected": 0.01,
    }
    for name, value in values.items():
        row[COLUMN_INDEX[name]] = value
    return row


@pytest.fixture
def recording_path(tmp_path):
    """A recording made the way the runtime makes one: ring → recorder → directory."""
    writer = TelemetryWriter.private(rate=RATE, seconds=SECONDS + 1)
    reader = TelemetryReader(writer.buffer)
    path = tmp_path / "run"
    meta = recording_meta(backend={"backend": "sim", "sensor_bias": 0.01})
    recorder = Recorder(path, reader, meta)
    for k in range(int(RATE * SECONDS)):
        writer.write(_row(k), now=k / RATE)
        if k == int(RATE * 3.0):
            writer.event({"t": 3.0, "tick": k, "kind": "safety", "what": "tilt",
                          "reason": "|θ| 0.31 rad > 0.3 rad"})
    recorder.drain()
    recorder.close("test")
    return path


def test_replay_windows_end_at_the_replay_time(recording_path):
    replay = Replay(load_recording(recording_path))
    assert replay.backend == "sim"
    assert replay.clock.start == 0.0 and replay.clock.end == pytest.approx(SECONDS - 1 / RATE)
    replay.clock.seek(2.5)
    window = replay.window(1.0)
    assert window.t[-1] == pytest.approx(2.5)
    assert window.t[0] == pytest.approx(1.5)
    assert window.has_truth and window.current_measured is None  # NaN column → absent
    np.testing.assert_allclose(window.theta, 0.1 * window.t)
    assert replay.status().mode == "armed" and replay.status().fault is None
    replay.clock.seek(3.5)
    status = replay.status()
    assert status.mode == "disarmed" and status.fault == "tilt: |θ| 0.31 rad > 0.3 rad"


def test_empty_recording_is_refused(tmp_path):
    writer = TelemetryWriter.private(rate=RATE, seconds=1)
    Recorder(tmp_path / "empty", TelemetryReader(writer.buffer), recording_meta()).close("test")
    with pytest.raises(UserError, match="holds no telemetry"):
        Replay(load_recording(tmp_path / "empty"))


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_replay_panel_feeds_the_scene(server, recording_path):
    scene = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "simulated plant")
    panel = ReplayPanel(server.gui, scene, lambda: [str(recording_path)], load_recording)
    assert not panel.active and panel.window(10.0) is None
    panel.load(str(recording_path))
    assert panel.active and scene.backend_label == "REPLAY: run"
    panel.time.value = 2.0  # the user drags the slider
    window = panel.window(10.0)
    assert window.t[-1] == pytest.approx(2.0)
    scene.show_pose(window.last("theta"), window.last("wheel_angle"), window.last("theta_hat"))
    np.testing.assert_allclose(scene._pendulum.wxyz, y_rotation(0.2))
    panel.time.value = 99.0  # beyond the end: viser does not clamp, the clock does
    assert panel.window(1.0).t[-1] == pytest.approx(SECONDS - 1 / RATE)
    panel.speed.value = "11×"
    assert panel.guard.status.rejected and panel.speed.value == "1×"
    panel.back_to_live()
    assert not panel.active and scene.backend_label == "simulated plant"


def test_loading_a_non_recording_says_why(server, tmp_path):
    scene = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "simulated plant")
    panel = ReplayPanel(server.gui, scene, None, load_recording)
    with pytest.raises(UserError, match="not a recording"):
        panel.load(str(tmp_path))
