"""``rwp-twin run`` as a user runs it: signals, kill -9, injected faults, bad options."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.runtime.recorder import load_recording
from tests.runtime_helpers import (
    attach_telemetry,
    children_of,
    clean_up_loop,
    start_run,
    unique_name,
    wait_for,
)

# Serial (docs/testing.md): `rwp-twin run` processes: signals, kill -9, faults at 200 Hz.
pytestmark = pytest.mark.serial


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_with_zero_current_and_a_complete_recording(
    tmp_path, signum, status
):
    name = unique_name("sig")
    record = tmp_path / "run"
    # Design-study's 5 A clamp holds only |b1|·5/a1 ≈ 0.048 rad: from 0.05 rad it falls (tilt
    # cut-off at t ≈ 1.2 s, `rwp-twin simulate --preset design-study --theta0 0.05`); from
    # 0.02 rad it settles in 0.18 s at 200 Hz, so it is balancing whenever the signal lands.
    proc = start_run(name, "--preset", "design-study", "--theta0", "0.02", "--record",
                     str(record), "--json", str(tmp_path / "summary.json"))
    reader = attach_telemetry(name)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    reader.close()
    assert proc.returncode == status, err
    signame = signal.Signals(signum).name
    assert f"stopped: stopped by {signame}" in out
    recording = load_recording(record)
    assert recording.complete and recording.truncated_lines == 0
    current, armed = recording["current_command"], recording["armed"]
    assert np.any(current != 0.0) and armed[0] == 1.0
    # It was balancing up to the signal (armed on the last tick before the stop row, upright,
    # no safety event before the exit's)...
    assert armed[-2] == 1.0 and abs(recording["theta"][-2]) < 0.02
    assert [e["what"] for e in recording.events if e["kind"] == "safety"] == [
        "zero current on exit"
    ]
    assert current[-1] == 0.0 and armed[-1] == 0.0  # ...and left the motor at zero
    exit_events = [e for e in recording.events if e["what"] == "zero current on exit"]
    assert exit_events[-1]["reason"] == f"stopped by {signame}"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["final"]["current"] == 0.0 and summary["stop_reason"].endswith(signame)


def test_sigkill_of_the_run_loses_no_recorded_telemetry(tmp_path):
    name = unique_name("kill")
    record = tmp_path / "run"
    proc = start_run(name, "--record", str(record))
    reader = attach_telemetry(name)
    try:
        proc.kill()
        proc.wait(10)
        # The loop is gone; its ring is still mapped here and by the recorder, which drains it.
        recording = wait_for(lambda: _complete(record), 20, "recorder to finish")
        final = reader.latest(1)[0]
        assert recording["tick"][-1] == final[0]
        assert recording.events[-1]["reason"] == "loop process vanished"
    finally:
        reader.close()
        clean_up_loop(name, reader)


def test_sigkill_of_run_and_recorder_together_loses_under_a_tenth_of_a_second(tmp_path):
    name = unique_name("kill2")
    record = tmp_path / "run"
    proc = start_run(name, "--record", str(record))
    reader = attach_telemetry(name)
    try:
        wait_for(lambda: reader.head > 200, 20, "a second of telemetry")
        (recorder,) = children_of(proc.pid)
        os.kill(recorder, signal.SIGKILL)
        proc.kill()
        proc.wait(10)
        last_t = reader.latest(1)[0][1]
        recording = load_recording(record)
        assert not recording.complete
        lost = last_t - recording["t"][-1]
        # The CSV keeps 12 significant digits: nothing lost reads as ±1e-12 s, not 0.
        assert -1e-9 <= lost < 0.1
    finally:
        reader.close()
        clean_up_loop(name, reader)


def _complete(path):
    try:
        recording = load_recording(path)
    except Exception:
        return None
    return recording if recording.complete else None


def test_frozen_measurement_injected_in_a_real_time_run_trips_the_stale_cut_off(tmp_path):
    name = unique_name("freeze")
    proc = start_run(name, "--duration", "1.5", "--theta0", "0.05", "--inject", "freeze@0.5",
                     "--record",
                     str(tmp_path / "run"))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    recording = load_recording(tmp_path / "run")
    (stale,) = [e for e in recording.events if e["what"] == "stale measurement"]
    t, age, current = recording["t"], recording["measurement_age"], recording["current_command"]
    tripped = int(np.argmax(t >= stale["t"]))
    assert age[tripped] > 0.02 and current[tripped] == 0.0
    assert np.all(current[tripped:] == 0.0)
    assert np.any(current[t < 0.5] != 0.0)


def test_a_fault_in_the_tick_is_reported_once_and_exits_1(tmp_path):
    name = unique_name("fault")
    proc = start_run(name, "--duration", "5", "--inject", "backend-error@0.3", "--record",
                     str(tmp_path / "run"))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    message = "fault: InjectedFault: injected backend error: the driver stopped answering"
    assert err.strip().splitlines()[-1] == f"rwp-twin run: error: {message}"
    recording = load_recording(tmp_path / "run")
    faults = [e for e in recording.events if e["kind"] == "fault"]
    assert len(faults) == 1 and "faults.py" in faults[0]["where"]
    assert recording["current_command"][-1] == 0.0
    assert recording["t"][-1] < 1.0  # stopped at the fault, not at the end of --duration


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rate", "50"], "--rate: loop rate 50.0 Hz is outside 100–2000 Hz"),
        (["--rate", "2500"], "outside 100–2000 Hz"),
        (["--duration", "-1"], "--duration: must be positive"),
        (["--inject", "melt@1"], "--inject: expected FAULT@SECONDS"),
        (["--gains", "1,2"], "--gains: expected 3 comma-separated numbers"),
        (["--estimator-option", "bias_gain"], "--estimator-option: expected KEY=VALUE"),
        # Probe: unstable under ZOH at 100 Hz (radius 3.19) yet run exited 0.
        (["--preset", "design-study", "--rate", "100", "--gains", "-16570,-3620,-7.586"],
         "--gains: K = (-16570, -3620, -7.586) is unstable at 100 Hz under zero-order hold "
         "(closed-loop spectral radius 3.18948, must be below 1)"),
        (["--gains", "1e300,0,0"], "--gains[0]: 1e+300 is outside [-1e+06, 1e+06]"),
        (["--gains", "nan,0,0"], "--gains: value 1 must be finite"),
        (["--q", "-1,0,0"], "--q: tunable Q[0]: must not be negative, got -1.0"),
        (["--r", "1e-7"], "--r: tunable R: 1e-07 is outside [1e-06, 1e+06]"),
        (["--estimator-option", "gains=1e308,12"], "--estimator-option: tunable gains[0]"),
        (["--delay", "1000000000"], "--delay: 1000000000 is outside [0, 1000] samples"),
        (["--diameter", "1e200"], "--diameter: 1e+200 m is outside [0, 10] m"),
        (["--name", "bad/name"], "--name: loop name 'bad/name' must be 1–64"),
        (["--name", ""], "--name: loop name '' must be"),
        (["--name", "x\n"], "--name: loop name 'x\\n' must be"),
        (["--name", "a" * 65], "must be 1–64 letters"),
        (["--json", "/nonexistent/x.json"], "--json: /nonexistent is not an existing directory"),
        (["--record", "/nonexistent/run"], "--record: /nonexistent is not an existing directory"),
    ],
)
def test_bad_options_are_one_line_errors(args, message, capsys):
    assert main(["run", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_a_socket_path_too_long_for_af_unix_is_one_line(tmp_path, monkeypatch, capsys):
    """Probe: a long TMPDIR gave "OSError: AF_UNIX path too long" from deep in the loop."""
    deep = tmp_path / ("d" * 100)
    deep.mkdir()
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(deep))
    monkeypatch.setattr("tempfile.tempdir", None)  # gettempdir() caches its first answer
    assert main(["run", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "over the 107 a Unix socket may have" in err and len(err.strip().splitlines()) == 1
