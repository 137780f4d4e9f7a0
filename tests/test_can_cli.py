"""``rwp-twin can-check`` and ``rwp-twin emulate`` from the command line."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.cli import main
from rwp_twin.params import rig
from tests.runtime_helpers import wait_for

RIG_TEMPLATE = """
[rig]
preset = "rig"
[bus]
interface = "{interface}"
channel = "{channel}"
[wheel]
node = 0
sign = -1
[pendulum]
node = {pendulum}
sign = -1
offset = 0.5
[messages]
# Half the rates the test emulator sends: a busy machine must not fail the rate check.
encoder_period = 0.004
heartbeat_period = 0.1
"""


@pytest.fixture
def served() -> Iterator[OdriveEmulator]:
    """An emulator on the virtual channel ``rwp-test-cli`` (encoder 2 ms, heartbeat 50 ms)."""
    bus = can.Bus(interface="virtual", channel="rwp-test-cli")
    config = EmulatorConfig(encoder_period=0.002, heartbeat_period=0.05)
    emulator = OdriveEmulator(rig(), config, FaultPlan(), rng_seed=3)
    stop = threading.Event()
    thread = threading.Thread(
        target=run_emulator, args=(emulator, bus), kwargs={"stop": stop}, daemon=True
    )
    thread.start()
    # The emulator's first step loads the plant's compiled kernels, which on a loaded machine
    # takes longer than a 0.5 s listen: the check would hear nothing and fail for that.
    wait_for(
        lambda: emulator.stats.sent["Get_Encoder_Estimates"] > 0,
        what="the emulator's first encoder frame (its thread had not started sending)",
    )
    yield emulator
    stop.set()
    thread.join(2.0)
    bus.shutdown()


def _rig_file(tmp_path: Path, interface: str = "virtual", pendulum: int = 1) -> Path:
    path = tmp_path / "rig.toml"
    text = RIG_TEMPLATE.format(interface=interface, channel="rwp-test-cli", pendulum=pendulum)
    path.write_text(text, encoding="utf-8")
    return path


def test_can_check_lists_the_nodes_and_sends_nothing(
    served: OdriveEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_json = tmp_path / "check.json"
    status = main(
        ["can-check", "--rig", str(_rig_file(tmp_path)), "--duration", "0.5", "--json",
         str(out_json)]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert status == 0, text
    assert "node 0 (wheel): IDLE, errors none" in text
    assert "node 1 (pendulum): IDLE, errors none" in text
    # The pendulum is held at theta0 = 0.02 rad: reported as raw −θ + 0.5 rad.
    assert "position +0.4799 rad" in text or "position +0.4800 rad" in text
    assert text.strip().endswith("at its configured rates")
    assert served.stats.received.total == 0  # it never sent a single frame
    data = json.loads(out_json.read_text(encoding="utf-8"))
    assert data["problems"] == []
    assert data["nodes"]["0"]["state"] == "IDLE"
    assert 250 < data["nodes"]["1"]["rates_hz"]["encoder"] <= 500 * 1.05


def test_can_check_says_what_is_missing_and_exits_1(
    served: OdriveEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["can-check", "--rig", str(_rig_file(tmp_path, pendulum=5)), "--duration", "0.3"])
    text = capsys.readouterr().out
    assert status == 1
    assert "node 1 (not in the rig file)" in text
    assert "pendulum node 5: nothing heard" in text


def test_can_check_reports_drive_errors(
    served: OdriveEmulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    served.wheel.raise_error(0x01000000)
    status = main(["can-check", "--rig", str(_rig_file(tmp_path)), "--duration", "0.3"])
    text = capsys.readouterr().out
    assert status == 1
    assert "wheel node 0: reports errors WATCHDOG_TIMER_EXPIRED" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["can-check", "--rig", "/nonexistent/rig.toml"], "no such rig file"),
        (["can-check", "--rig", "{rig}", "--duration", "0"], "--duration: must be positive"),
        (["can-check", "--rig", "{rig}", "--duration", "inf"], "--duration: must be finite"),
        (["can-check", "--rig", "{rig}", "--json", "/nonexistent/x.json"],
         "--json: /nonexistent is not an existing directory"),
        (["bench", "size", "--json", "/nonexistent/x.json"], "--json: /nonexistent is not an"),
        (["emulate", "--interface", "sockcan", "--duration", "0.1"], "unknown CAN interface"),
        (["emulate", "--drop", "1.5", "--duration", "0.1"], "--drop: 1.5 is outside [0, 1]"),
        (["emulate", "--node", "3", "--pendulum-node", "3"], "different node ids"),
        (["emulate", "--rig", "/nonexistent.toml"], "no such rig file"),
        # Probe: nan sent 16 000 heartbeats/s; negatives and --duration -1 passed silently.
        (["emulate", "--heartbeat-period", "nan"], "--heartbeat-period: must be finite"),
        (["emulate", "--heartbeat-period", "-0.1"], "--heartbeat-period: must not be negative"),
        (["emulate", "--encoder-period", "1e-9"], "--encoder-period: 1e-09 s is outside"),
        (["emulate", "--duration", "-1"], "--duration: must be positive, got -1.0"),
        (["emulate", "--watchdog", "inf"], "--watchdog: must be finite"),
        (["emulate", "--json", "/nonexistent/x.json"], "--json: /nonexistent is not an"),
        (["serve", "--rate", "0"], "--rate: loop rate 0.0 Hz is outside 100–2000 Hz"),
        (["serve", "--name", "bad/name"], "--name: loop name 'bad/name' must be"),
        (["serve", "--name", "a" * 65], "must be 1–64 letters"),
        (["serve", "--record", "/nonexistent/run"], "--record: /nonexistent is not an"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    path = _rig_file(tmp_path)
    argv = [a.replace("{rig}", str(path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("rwp-twin ")


def test_can_check_on_a_bus_that_cannot_open_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _rig_file(tmp_path, interface="socketcan")
    status = main(["can-check", "--rig", str(path), "--duration", "0.1"])
    err = capsys.readouterr().err.strip()
    if status != 2:
        pytest.skip("this machine has SocketCAN and a can0")
    assert "cannot open CAN bus socketcan" in err and "\n" not in err


def _unwatched_rig(tmp_path: Path) -> Path:
    """The authors' EPOS2 rig (no drive-side watchdog, by design) on a virtual bus nobody
    serves: the loop gives up waiting for feedback after its 0.2 s start-up timeout."""
    shipped = Path(__file__).resolve().parents[1] / "hardware" / "authors-rig-epos2.toml"
    text = shipped.read_text(encoding="utf-8")
    for old, new in (
        ('interface = "socketcan"', 'interface = "virtual"'),
        ('channel = "can0"', 'channel = "rwp-test-unwatched"'),
        ("startup_timeout = 1.0", "startup_timeout = 0.2"),
    ):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "authors-virtual.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--backend", "can", "--rig", "{rig}", "--arm", "--duration", "0.2"],
        ["experiment", "steps", "--backend", "can", "--rig", "{rig}", "--arm", "--duration", "0.2"],
    ],
)
def test_arming_a_rig_with_no_drive_side_watchdog_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    """K2: with watchdog_timeout = 0 a killed loop leaves the last current on the drive."""
    path = _unwatched_rig(tmp_path)
    main([a.replace("{rig}", str(path)) for a in argv])
    lines = capsys.readouterr().err.splitlines()
    warned = [line for line in lines if "no drive-side watchdog" in line]
    assert len(warned) == 1, lines
    assert str(path) in warned[0] and "keeps the last current" in warned[0]
    assert warned[0].endswith("(arming now)")


def test_a_rig_with_its_watchdog_arms_without_the_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _rig_file(tmp_path)
    main(["run", "--backend", "can", "--rig", str(path), "--arm", "--duration", "0.1"])
    assert "drive-side watchdog" not in capsys.readouterr().err

@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--latency", "1e9"], "--latency: 1e+09 s is outside [0, 1] s"),
        (["--garbage-rate", "1e9"], "--garbage-rate: 1e+09 1/s is outside [0, 10000] 1/s"),
        (["--error-bits", "99999999999999999999"],
         "--error-bits: 99999999999999999999 is outside [1, 4294967295]"),
        (["--error-bits", "0"], "--error-bits: 0 is outside [1, 4294967295]"),
        (["--kick-impulse", "1e300"], "--kick-impulse: 1e+300 N·m·s is outside"),
        (["--kick-impulse", "-1e300"], "--kick-impulse: -1e+300 N·m·s is outside"),
        (["--bitrate", "-5"], "--bitrate: -5 is outside [10000, 1000000]"),
        (["--seed", "-1"], "--seed: -1 is outside [0, 4294967295]"),
        (["--seed", str(2**32)], "--seed: 4294967296 is outside [0, 4294967295]"),
        # probe part 2 re-run (K5): the emulator's own check said "drop must be in 0..1"
        (["--drop", "2"], "--drop: 2 is outside [0, 1]"),
        (["--drop", "-0.5"], "--drop: -0.5 is outside [0, 1]"),
        (["--drop", "nan"], "--drop:"),
    ],
)  # fmt: skip
def test_emulate_refuses_what_is_not_physical_in_one_line(
    capsys: pytest.CaptureFixture[str], option: list[str], message: str
) -> None:
    """K6: each was accepted (a kick of 1e300 spun the emulated wheel to 3.8e301 rad/s)."""
    assert main(["emulate", *option, "--duration", "0.1", "--interface", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("rwp-twin emulate: error:")


def test_the_kick_bound_is_four_root_a1_of_pendulum_speed() -> None:
    from rwp_twin.commands.emulate import MAX_KICK_SPEED_FACTOR, _check_kick
    from rwp_twin.errors import UserError

    params = rig()
    high = MAX_KICK_SPEED_FACTOR * params.a1**0.5 * params.J
    _check_kick(high, params)
    _check_kick(-high, params)
    with pytest.raises(UserError, match="--kick-impulse"):
        _check_kick(high * (1 + 1e-9), params)
