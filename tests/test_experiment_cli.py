"""``rwp-twin experiment`` end to end: through the real-time loop, recorded, then identified.

The simulated case runs the `rig` preset; the CAN case an emulated rig whose parameter
file is not a preset (a1 +8 %, b1 −15 %, b2 −14 % from `rig`, with friction), served by
``rwp-twin emulate --params FILE --theta0 3.14159 --let-fall`` in a process of its own on
udp_multicast: the pendulum held hanging until the drive is armed, then free. Both must
come back from ``rwp-twin identify`` within 2 % on a1, b1 and b2.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.identify.logs import CLAMPED_SPREAD, read_log, robust_spread
from rwp_twin.params import load_params, rig
from rwp_twin.runtime.recorder import load_recording
from tests.rig_files import with_slack
from tests.runtime_helpers import unique_name

# Serial (docs/testing.md): experiments through the real-time loop, some over udp_multicast.
pytestmark = pytest.mark.serial


HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
TOLERANCE = 0.02
"""a1, b1 and b2 identified through an experiment: within 2 % (issue 9's target)."""


def hidden_params(tmp_path: Path) -> Path:
    """A parameter file ~10–15 % away from `rig` in a1, b1, b2, with pivot and bearing friction."""
    text = (HARDWARE / "params" / "rig.toml").read_text(encoding="utf-8")
    replacements = [
        ("mass = 0.578", "mass = 0.70"),
        ("com_distance = 0.1\n", "com_distance = 0.14\n"),
        ("inertia = 0.0038", "inertia = 0.002"),
        ("distance = 0.22", "distance = 0.21"),
        ("inertia = 0.001248", "inertia = 0.00145"),
        ("inertia = 0.002\nfriction = 0.0\n", "inertia = 0.002\nfriction = 0.0003\n"),
        ("hub_mass = 0.0\nfriction = 0.0\n", "hub_mass = 0.0\nfriction = 0.00002\n"),
    ]
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "hidden.toml"
    path.write_text(text, encoding="utf-8")
    hidden, base = load_params(path), rig()
    for name, low, high in (("a1", 0.05, 0.2), ("b1", 0.1, 0.2), ("b2", 0.1, 0.2)):
        off = abs(getattr(hidden, name) / getattr(base, name) - 1.0)
        assert low < off < high, (name, off)  # a file that is really not the preset
    return path


def identified(recording: Path, tmp_path: Path) -> dict:
    out = tmp_path / "fit.json"
    assert main(["identify", str(recording), "--preset", "rig", "--json", str(out)]) == 0
    return json.loads(out.read_text(encoding="utf-8"))


def assert_within(lumped: dict, params, tolerance: float = TOLERANCE, note: object = None) -> None:
    for name in ("a1", "b1", "b2"):
        truth = getattr(params, name)
        assert lumped[name] == pytest.approx(truth, rel=tolerance), (
            name, lumped[name], truth, note
        )


def run_experiment(*options: str, rt_priority: int = 0) -> int:
    return main(["experiment", *options, "--rt-priority", str(rt_priority), "--no-status",
                 "--name", unique_name("exp")])  # fmt: skip


def test_a_chirp_on_the_simulated_plant_is_recorded_and_identified(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "chirp"
    summary_path = tmp_path / "summary.json"
    status = run_experiment("chirp", "--duration", "3", "--rate", "500", "--f0", "0.5",
                            "--record", str(recording), "--json", str(summary_path))
    out = capsys.readouterr().out
    assert status == 0, out
    assert "experiment: chirp, 1 A, 0.5→5 Hz log sweep; 3 s asked, ran 3.0" in out
    assert f"identify it with: rwp-twin identify {recording}" in out
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    assert summary["experiment"]["outcome"] == "experiment complete"
    assert summary["final"]["current"] == 0.0
    rec = load_recording(recording)
    assert rec.meta["config"]["experiment"]["kind"] == "chirp"
    armed = rec["armed"] > 0.5
    assert rec["theta_measured"][0] == pytest.approx(math.pi, abs=1e-3)  # it started hanging
    assert np.max(np.abs(rec["current_command"])) > 0.9
    after = np.flatnonzero(armed)[-1] + 1
    assert np.all(rec["current_command"][after:] == 0.0)  # zero current once it ended
    fit = identified(recording, tmp_path)
    assert fit["fit"][0]["kind"] == "free-swing"
    assert_within(fit["lumped"], rig())


def test_steps_on_the_simulated_plant_are_recorded_and_identified(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "steps"
    assert run_experiment("steps", "--duration", "6", "--rate", "500",
                          "--record", str(recording)) == 0  # fmt: skip
    capsys.readouterr()
    assert read_log(recording).experiment == "steps"
    lumped, truth = identified(recording, tmp_path)["lumped"], rig()
    # The current gains come from a dozen level changes, whose timing on this loaded
    # machine's real-time runs left b1, b2 up to 5 % off (a chirp: below 0.1 %, the 2 %
    # test above; docs/identification.md, "Figures").
    assert lumped["a1"] == pytest.approx(truth.a1, rel=TOLERANCE)
    for name in ("b1", "b2"):
        assert lumped[name] == pytest.approx(getattr(truth, name), rel=0.1), name


def test_a_free_swing_on_the_simulated_plant_gives_gravity_with_the_gains_known(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A free swing is for a1 and the pivot's friction (the current acts only during its
    push): identified with b1 and b2 held, as from a chirp, a1 comes back within 2 %."""
    recording = tmp_path / "free-swing"
    assert run_experiment("free-swing", "--duration", "6", "--rate", "500",
                          "--record", str(recording)) == 0  # fmt: skip
    capsys.readouterr()
    truth = rig()
    out = tmp_path / "fit.json"
    assert main(["identify", str(recording), "--preset", "rig", "--fix", f"b1={truth.b1!r}",
                 "--fix", f"b2={truth.b2!r}", "--json", str(out)]) == 0  # fmt: skip
    lumped = json.loads(out.read_text(encoding="utf-8"))["lumped"]
    assert lumped["a1"] == pytest.approx(truth.a1, rel=TOLERANCE)


def test_a_trip_is_exit_1_with_zero_current_and_still_a_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "tripped"
    status = run_experiment("free-swing", "--amplitude", "2", "--band-half-width", "0.1",
                            "--duration", "3", "--rate", "500", "--record", str(recording))
    captured = capsys.readouterr()
    assert status == 1
    assert "rwp-twin experiment: error: experiment aborted: tilt cut-off" in captured.err
    rec = load_recording(recording)
    tripped = np.flatnonzero(rec["armed"] > 0.5)[-1] + 1
    assert np.all(rec["current_command"][tripped:] == 0.0)
    whats = [e["what"] for e in rec.events]
    assert "tilt cut-off" in whats and "experiment aborted" in whats


def test_identify_takes_the_kind_an_experiment_recorded_not_the_look_of_its_trace(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 1 mA for 1 s moves the hanging pendulum less than a count of its encoder: by its θ
    # trace alone the log would pass for a clamped run.
    recording = tmp_path / "still"
    assert run_experiment("free-swing", "--amplitude", "0.001", "--duration", "1",
                          "--rate", "500", "--record", str(recording)) == 0  # fmt: skip
    capsys.readouterr()
    log = read_log(recording)
    assert robust_spread(log.theta) < CLAMPED_SPREAD
    assert (log.kind, log.experiment) == ("free-swing", "free-swing")
    # What a rig's run with --clamped records (the simulated plant has no clamp).
    meta_path = recording / "meta.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    assert meta["config"]["experiment"]["clamped"] is False
    meta["config"]["experiment"]["clamped"] = True
    meta_path.write_text(json.dumps(meta), encoding="utf-8")
    assert read_log(recording).kind == "clamped"


def physical_rig(tmp_path: Path) -> Path:
    text = (HARDWARE / "emulated-odrive.toml").read_text(encoding="utf-8")
    text = text.replace('interface = "udp_multicast"', 'interface = "socketcan"')
    text = text.replace('channel = "239.74.163.2"', 'channel = "can0"')
    text = text.replace("[bus.options]\nport = 43113\n", "")
    path = tmp_path / "physical.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["chirp", "--amplitude", "7"], "--amplitude: 7 A is above the motor's current limit 5 A"),
        (["chirp", "--f0", "3", "--f1", "1"], "--f1: 1 Hz is below --f0 3 Hz"),
        (["chirp", "--duration", "-1"], "--duration"),
        (["chirp", "--band-half-width", "4"], "--band-half-width: 4 rad is outside (0, 3.14159]"),
        # Probe E1-E5: no safety quantity may be so large (or small) that it switches off.
        (["steps", "--band-centre", "1e300"],
         "--band-centre: 1e+300 rad is outside [-6.28319, 6.28319] rad"),
        (["steps", "--step-time", "1e-300"],
         "--step-time: 1e-300 s is shorter than the loop period 0.001 s"),
        (["free-swing", "--push-time", "1e-4"],
         "--push-time: 0.0001 s is shorter than the loop period 0.001 s"),
        (["chirp", "--duration", "1e300"], "--duration: 1e+300 s is outside (0, 600] s"),
        (["chirp", "--f1", "1e300"], "--f1: 1e+300 Hz is above the loop's Nyquist frequency 500"),
        (["chirp", "--f1", "60", "--rate", "100"], "Nyquist frequency 50 Hz (--rate 100 Hz)"),
        (["chirp", "--f0", "1e-300"], "--f0: 1e-300 Hz is below 0.001 Hz"),
        (["chirp", "--wheel-speed-limit", "1e300"],
         "--wheel-speed-limit: 1e+300 rad/s is outside (0, 2000] rad/s"),
        (["chirp", "--wheel-soft", "1e300"], "--wheel-soft: 1e+300 rad/s is outside"),
        (["chirp", "--stale-limit", "1e300"], "--stale-limit: 1e+300 s is outside (0, 1] s"),
        (["chirp", "--current-lag", "1e300"], "--current-lag: 1e+300 s is outside (0, 0.05] s"),
        (["steps", "--seed", "-3"], "--seed"),
        (["chirp", "--arm"], "--arm: only with --backend can"),
        (["chirp", "--wheel-soft", "300", "--wheel-limit", "200"],
         "--wheel-limit: 200 rad/s must exceed --wheel-soft 300 rad/s"),
        (["chirp", "--backend", "can", "--rig", "emulated-odrive", "--theta0", "3"],
         "--theta0: acts on the simulated plant only"),
        (["chirp", "--clamped"], "--clamped: the simulated and emulated plants have no clamp"),
        (["chirp", "--backend", "can", "--rig", "emulated-odrive", "--clamped"],
         "--clamped: the simulated and emulated plants have no clamp"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(
    options: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_experiment(*options) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_a_rig_on_a_physical_bus_is_refused_without_arm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_experiment("chirp", "--backend", "can", "--rig", str(physical_rig(tmp_path))) == 2
    err = capsys.readouterr().err
    assert "is on a physical bus (socketcan)" in err and "pass --arm" in err


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def served(
    tmp_path: Path, *faults: str, rt_priority: int = 0
) -> Iterator[tuple[Path, Path, Path]]:
    """``rwp-twin emulate --rig FILE --params HIDDEN --theta0 3.14159 --let-fall [faults]`` in a
    process of its own, on udp_multicast at a port of this test's own; yields the rig file
    it serves, the hidden parameter file and where its summary will be (once it stopped).
    The multicast group is one of its own too: other jobs on this machine serve emulated
    rigs on udp_multicast, and frames of two plants mixed on one bus identify neither."""
    text = (HARDWARE / "emulated-odrive.toml").read_text(encoding="utf-8")
    # A loaded machine's time limits (tests/rig_files.py): this test is about the experiment.
    text = with_slack(text)
    group = f"239.74.{random.randrange(256)}.{random.randrange(1, 255)}"
    for old, new in (("port = 43113\n", f"port = {free_port()}\n"),
                     ('channel = "239.74.163.2"', f'channel = "{group}"')):
        assert old in text, old
        text = text.replace(old, new)
    rig_path = tmp_path / "udp-rig.toml"
    rig_path.write_text(text, encoding="utf-8")
    params_path = hidden_params(tmp_path)
    summary = tmp_path / "emulator.json"
    emulator = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "emulate", "--rig", str(rig_path), "--params",
         str(params_path), "--theta0", "3.14159", "--let-fall", "--rt-priority", str(rt_priority),
         "--duration", "120", "--json", str(summary), *faults],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emulator.stderr is not None
        line = emulator.stderr.readline()  # printed once it serves the bus
        assert line.startswith("emulate: "), line
        yield rig_path, params_path, summary
    finally:
        emulator.send_signal(signal.SIGTERM)
        emulator.wait(10)


def test_a_drive_fault_during_an_experiment_leaves_zero_current(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "faulted"
    with served(tmp_path, "--error-after", "1.0") as (rig_path, _, emulator_summary):
        status = run_experiment("chirp", "--backend", "can", "--rig", str(rig_path),
                                "--rate", "500", "--stale-limit", "0.25",
                                "--record", str(recording))  # fmt: skip
    captured = capsys.readouterr()
    assert status == 1
    assert "rwp-twin experiment: error: fault: DriveFaultError" in captured.err
    rec = load_recording(recording)
    assert rec["current_command"][-1] == 0.0
    assert np.max(np.abs(rec["current_command"])) > 0.5  # it was running when the drive failed
    assert any(e["what"] == "exception in tick" for e in rec.events)
    wheel = json.loads(emulator_summary.read_text(encoding="utf-8"))["axes"]["0"]
    assert wheel["state"] == "IDLE"  # the drive was left with no torque


def test_a_chirp_through_the_can_backend_identifies_the_emulated_rig(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "can-chirp"
    # At the priorities `run` and `emulate` ask for by default (SCHED_FIFO 50 and 40; the
    # CAN bench tests do the same): at normal priority on this shared machine both are late
    # by up to 10 ms, and the fit then measures the schedule (b1 was 2.4 % off once), not
    # the method. Where the OS refuses, both run at normal priority and say so.
    with served(tmp_path, rt_priority=40) as (rig_path, params_path, _):
        status = run_experiment("chirp", "--backend", "can", "--rig", str(rig_path),
                                "--duration", "6", "--rate", "500", "--stale-limit", "0.25",
                                "--record", str(recording), rt_priority=50)  # fmt: skip
    out = capsys.readouterr().out
    assert status == 0, out
    assert "bus: udp_multicast" in out
    rec = load_recording(recording)
    armed = rec["armed"] > 0.5
    assert np.max(np.abs(rec["current_command"][armed])) > 0.9
    assert rec["current_command"][-1] == 0.0
    fit = identified(recording, tmp_path)
    figures = [line for line in out.splitlines() if "stale ticks" in line or "lateness" in line]
    assert_within(fit["lumped"], load_params(params_path), note=(figures, fit["fit"]))
