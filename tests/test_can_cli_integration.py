"""``rwp-twin run --backend can`` and ``rwp-twin bench loop --backend can`` from the CLI.

The bench runs are short (about a second of loop each) and assert what the
figures are and how they hang together, never how fast anything was: the
timing itself is the bench's output, not a test's verdict.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from rwp_twin.bench.can_loop import kill_detection
from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.can.rig import load_rig
from rwp_twin.cli import main
from rwp_twin.commands.backend_options import loop_plant
from rwp_twin.errors import UserError
from rwp_twin.params import design_study, rig
from tests.rig_files import SLACK, on_virtual_bus, with_slack
from tests.runtime_helpers import children_of, unique_name

# Serial (docs/testing.md): real-time runs and `bench loop` on a CAN rig.
pytestmark = pytest.mark.serial


HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
EMULATED = HARDWARE / "emulated-odrive.toml"
AUTHORS = HARDWARE / "authors-rig-odrive.toml"


def _virtual_rig(tmp_path: Path, channel: str, keep: tuple[str, ...] = ()) -> Path:
    """hardware/emulated-odrive.toml on python-can's in-process virtual bus, with a loaded
    machine's time limits except those in ``keep`` (see tests/rig_files.py)."""
    text = with_slack(on_virtual_bus(EMULATED.read_text(encoding="utf-8"), channel), keep)
    path = tmp_path / "virtual-rig.toml"
    path.write_text(text, encoding="utf-8")
    assert load_rig(path).bus.interface == "virtual"
    return path


def _bench(tmp_path: Path, *options: str) -> dict:
    out = tmp_path / "bench.json"
    status = main(["bench", "loop", "--backend", "can", "--repeats", "1", "--duration", "1.2",
                   "--json", str(out), *options])  # fmt: skip
    assert status == 0
    return json.loads(out.read_text(encoding="utf-8"))


def _check_can_figures(result: dict, rate: float, duration: float) -> None:
    """The figures of one balancing run, against each other and against the emulator."""
    figures, details = result["figures"], result["details"]
    assert details["stop_reason"] == "duration reached" and details["error"] is None
    ticks = figures["ticks"]
    # The loop skips deadlines it cannot meet and counts them as overruns: on a loaded machine
    # it may tick far less, but every deadline of the run is either a tick or an overrun.
    expected = round(rate * duration)
    assert 0 < ticks <= expected, f"{ticks} ticks in a {duration} s run at {rate} Hz"
    # (The last skip may run past the end of the run, so the sum can exceed the deadlines.)
    assert ticks + figures["overruns"] >= expected - 2, (
        f"{ticks} ticks + {figures['overruns']} overruns should account for {expected} deadlines"
    )
    assert isinstance(figures["stale_ticks"], int) and 0 <= figures["stale_ticks"] <= ticks
    assert figures["stale_fraction"] == pytest.approx(figures["stale_ticks"] / ticks, rel=1e-12)
    # Every torque command the drive reported back is a round-trip sample: at most one a tick.
    assert 0 < figures["round_trip_samples"] <= ticks
    assert 0 < figures["round_trip_p50_us"] <= figures["round_trip_p99_us"]
    assert figures["feedback_age_p50_us"] <= figures["feedback_age_p99_us"]
    for key in ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us"):
        assert figures[key] >= 0
    # The emulator's own count: one Set_Input_Torque per tick, give or take the start-up's
    # and each shutdown's zero torque, so what it heard is what this loop sent.
    served = details["emulator"]
    assert served is not None
    torques = served["axes"]["0"]["commands"]["Set_Input_Torque"]
    assert ticks - 5 <= torques <= ticks + 5
    assert details["frames"]["malformed_total"] == 0


def test_bench_loop_can_starts_an_emulator_process_and_reports_the_round_trip(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = set(children_of(os.getpid()))
    policy = os.sched_getscheduler(0)
    rig_file = tmp_path / "rig.toml"  # the shipped rig, but a stall must not stop the run
    text = with_slack(EMULATED.read_text(encoding="utf-8"), keep=["stale_limit"])
    rig_file.write_text(text, encoding="utf-8")
    report = _bench(tmp_path, "--rig", str(rig_file), "--cases", "alone", "--rate", "500")
    out = capsys.readouterr().out
    assert report["backend"] == "can"
    assert report["parameters"] == "preset rig (the rig file's)"
    assert "child process" in report["served_by"]
    run = report["cases"]["alone"]["runs"][0]
    _check_can_figures(run, 500.0, 1.2)
    # The emulator served a port of its own, not the rig file's 43113.
    assert "239.74.163.2" in run["details"]["bus"] and "port=43113" not in run["details"]["bus"]
    assert report["cases"]["alone"]["median"]["round_trip_p99_us"] == (
        run["figures"]["round_trip_p99_us"]
    )
    assert "round trip µs p50" in out and "stale ticks" in out
    assert set(children_of(os.getpid())) <= before  # the emulator process is gone
    assert os.sched_getscheduler(0) == policy  # the bench gave back real-time priority


def test_bench_loop_can_on_a_virtual_bus_serves_it_in_process_and_sees_a_kill(
    tmp_path: Path,
) -> None:
    # With the slack's 0.5 s stale limit, only a longer stall before the kill could trip the
    # supervisor first (and leave the kill without a figure, see test_bench_kill_detection).
    path = _virtual_rig(tmp_path, unique_name("rwp-virtual"))
    report = _bench(tmp_path, "--rig", str(path), "--cases", "alone,kill", "--rt-priority", "0")
    assert "thread of this process" in report["served_by"]
    _check_can_figures(report["cases"]["alone"]["runs"][0], 1000.0, 1.2)
    kill = report["cases"]["kill"]["runs"][0]
    # Once the emulator stops, the feedback goes stale and the supervisor says so.
    assert kill["details"]["tripped_before_kill"] is None, kill["details"]["events"]
    assert any(e.startswith("stale measurement") for e in kill["details"]["events"])
    assert kill["figures"]["stale_declared_after_kill_ms"] > 0
    assert kill["figures"]["bound_ms"] == pytest.approx(1e3 * (3 / 1000 + SLACK["stale_limit"]))


def _event(t: float, what: str) -> dict:
    return {"t": t, "what": what, "reason": f"{what} reason"}


def test_bench_kill_detection_times_the_first_trip_after_the_kill_or_none() -> None:
    stale, exit_ = "stale measurement", "zero current on exit"
    assert kill_detection([_event(2.025, stale), _event(3.0, exit_)], 2.0) == (
        pytest.approx(0.025), None)  # fmt: skip
    # Nothing declared: no figure, nothing spoiled.
    assert kill_detection([_event(3.0, exit_)], 2.0) == (None, None)
    # A stall before the kill tripped the (latching) supervisor: no figure, and why.
    after, spoiled = kill_detection([_event(1.2, stale), _event(3.0, exit_)], 2.0)
    assert after is None and spoiled == "stale measurement at 1.200 s: stale measurement reason"
    assert kill_detection([_event(1.9, "tilt limit"), _event(2.1, stale)], 2.0)[0] is None


@pytest.fixture
def virtual_rig(tmp_path: Path) -> Iterator[tuple[Path, OdriveEmulator]]:
    """A virtual-bus rig file and the emulator serving it in a thread of the test process."""
    path = _virtual_rig(tmp_path, unique_name("rwp-run"))
    loaded = load_rig(path)
    bus = can.Bus(interface="virtual", channel=loaded.bus.channel)
    emulator = OdriveEmulator(
        loaded.params, EmulatorConfig.from_rig(loaded), FaultPlan(), rng_seed=2
    )
    stop = threading.Event()
    thread = threading.Thread(
        target=run_emulator, args=(emulator, bus), kwargs={"stop": stop}, daemon=True
    )
    thread.start()
    yield path, emulator
    stop.set()
    thread.join(2.0)
    bus.shutdown()


def test_run_on_a_rig_takes_the_rig_files_parameters(
    virtual_rig: tuple[Path, OdriveEmulator], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    virtual_rig, emulator = virtual_rig
    out = tmp_path / "run.json"
    status = main(["run", "--backend", "can", "--rig", str(virtual_rig), "--duration", "1",
                   "--arm", "--rt-priority", "0", "--no-status", "--name", unique_name("rig"),
                   "--json", str(out)])  # fmt: skip
    captured = capsys.readouterr()
    text = captured.out
    assert status == 0, f"the 1 s armed run failed:\n{text}\n{captured.err}"
    summary = json.loads(out.read_text(encoding="utf-8"))
    assert summary["parameters"] == "preset rig (the rig file's)"
    assert summary["backend"]["rig_file"] == str(virtual_rig)
    assert "parameters: preset rig (the rig file's)" in text
    assert "round trip [µs]: p50" in text and "stale ticks" in text
    assert emulator.armed_at is not None  # --arm: the drive was put in closed loop


def test_run_on_a_rig_without_arm_never_closes_the_drives_loop(
    virtual_rig: tuple[Path, OdriveEmulator], capsys: pytest.CaptureFixture[str]
) -> None:
    path, emulator = virtual_rig
    status = main(["run", "--backend", "can", "--rig", str(path), "--duration", "0.5",
                   "--rt-priority", "0", "--no-status", "--name", unique_name("rig")])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, f"the 0.5 s unarmed run failed:\n{captured.out}\n{captured.err}"
    assert emulator.armed_at is None  # hardware motion needs an explicit arm
    assert emulator.last_current == 0.0


def _args(**given: object) -> argparse.Namespace:
    values = {"backend": "can", "rig": str(EMULATED), "preset": None, "params": None}
    values.update(given)
    return argparse.Namespace(**values)


def test_the_rig_files_parameters_are_the_default_and_may_be_repeated() -> None:
    assert rig() != design_study()  # else the checks below could not tell them apart
    default = loop_plant(_args())
    assert default.params == rig() and default.rig is not None
    assert default.source == "preset rig (the rig file's)"
    assert loop_plant(_args(preset="rig")).params == rig()
    assert loop_plant(_args(params=str(HARDWARE / "params" / "rig.toml"))).params == rig()
    simulated = loop_plant(_args(backend="sim", rig=None))
    assert simulated.params == design_study() and simulated.rig is None


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--backend", "can", "--rig", str(EMULATED), "--preset", "design-study"],
         "--preset design-study: the rig file "),
        (["bench", "loop", "--backend", "can", "--rig", str(EMULATED), "--params",
          str(HARDWARE / "params" / "design-study.toml")], "runs with preset rig"),
        (["run", "--rig", str(EMULATED)], "--rig: only with --backend can"),
        (["run", "--backend", "can"], "--backend can: needs --rig FILE"),
        (["run", "--arm"], "--arm: only with --backend can"),
        (["bench", "loop", "--backend", "can"], "--backend can: needs --rig FILE"),
        (["run", "--backend", "can", "--rig", str(EMULATED), "--theta0", "0.1"],
         "--theta0: acts on the simulated plant only"),
        (["bench", "loop", "--attach"], "--attach: only with --backend can"),
        (["bench", "loop", "--backend", "can", "--rig", str(AUTHORS), "--cases", "alone,kill",
          "--arm"], "--cases kill: needs an emulator the bench starts"),
        (["bench", "loop", "--backend", "can", "--rig", str(AUTHORS)], "add --arm to let it move"),
        (["bench", "loop", "--backend", "can", "--rig", str(EMULATED), "--cases", "with_reader"],
         "unknown case 'with_reader' for --backend can"),
        (["bench", "loop", "--backend", "can", "--rig", str(EMULATED), "--garbage", "0"],
         "--garbage: at least 1 frame"),
    ],
)  # fmt: skip
def test_a_conflicting_or_misplaced_choice_is_a_one_line_error(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("rwp-twin ")


def test_an_emulator_that_cannot_start_is_a_one_line_error_with_its_reason(
    tmp_path: Path,
) -> None:
    from rwp_twin.bench.can_loop import _ProcessEmulator

    path = tmp_path / "vanishing.toml"
    path.write_text(EMULATED.read_text(encoding="utf-8"), encoding="utf-8")
    loaded = load_rig(path)
    path.unlink()  # the emulator reads the rig file again, and finds nothing
    with pytest.raises(UserError) as caught:
        _ProcessEmulator(loaded, 0, {})
    message = str(caught.value)
    assert "did not start serving udp_multicast" in message
    assert "no such rig file" in message and "\n" not in message
