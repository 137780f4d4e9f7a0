"""The twin and ``rwp-twin emulate`` in two processes over ``udp_multicast``.

One emulator process serves two runs of the real loop engine: a short
balancing run, then a run during which the emulator is killed with SIGKILL.
The limits are generous (0.5 s stale limit and watchdog) so that a busy
machine cannot fail the test; the tight figures are measured by
``rwp-twin bench loop --backend can`` instead. A random multicast port keeps
concurrent runs on this machine apart.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from rwp_twin.can.backend import DISARMED, CanBackend
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.runtime.engine import LoopConfig, LoopEngine
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.rig_files import rig_with_slack

# Serial (docs/testing.md): the emulator and the loop in two processes on udp_multicast.
pytestmark = pytest.mark.serial


EMULATED = Path(__file__).resolve().parents[1] / "hardware" / "emulated-odrive.toml"
RATE = 500.0


@contextlib.contextmanager
def _scheduling_restored() -> Iterator[None]:
    """Run the loop at real-time priority where granted, then give the test process back
    its normal scheduling (the engine asks for SCHED_FIFO for the calling thread)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


@pytest.fixture(scope="module")
def rig_and_emulator() -> Iterator[tuple[Rig, subprocess.Popen[str]]]:
    port = random.Random(os.getpid()).randrange(40_000, 60_000)
    rig = load_rig(EMULATED)
    rig = rig_with_slack(
        dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, options={"port": port}))
    )
    command = [
        sys.executable, "-m", "rwp_twin", "emulate", "--port", str(port), "--watchdog", "0.5",
        "--torques-period", "0.001", "--theta0", "0.05", "--seed", "1", "--duration", "60",
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield rig, process
    if process.poll() is None:
        process.kill()
    process.communicate(timeout=10)


def _run(rig: Rig, duration: float, during: threading.Thread | None = None) -> dict:
    backend = CanBackend(rig, wait=False)
    backend.wait_for_feedback(20.0)  # the emulator process may still be starting
    prepared = prepare(Tunables.defaults(rig.params), rig.params, 1 / RATE)
    limits = SafetyLimits.for_params(rig.params, **backend.safety_overrides())
    config = LoopConfig(rate=RATE, duration=duration, limits=limits, rt_priority=50)
    engine = LoopEngine(rig.params, backend, prepared, config)
    if during is not None:
        during.start()
    with _scheduling_restored():
        return engine.run_realtime()


def test_balances_across_processes(rig_and_emulator: tuple[Rig, subprocess.Popen[str]]) -> None:
    rig, process = rig_and_emulator
    summary = _run(rig, 3.0)
    assert process.poll() is None, process.stderr.read() if process.stderr else ""
    assert not summary["faulted"], summary["error"]
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    assert abs(summary["final"]["measured"]["theta"]) < 0.01
    backend = summary["backend"]
    assert backend["state"] == DISARMED and backend["fault"] is None
    assert backend["round_trip_us"]["samples"] > 100  # torque echoes came back


def test_killing_the_emulator_trips_stale_and_disarms(
    rig_and_emulator: tuple[Rig, subprocess.Popen[str]],
) -> None:
    rig, process = rig_and_emulator
    killer = threading.Timer(1.0, lambda: os.kill(process.pid, signal.SIGKILL))
    summary = _run(rig, 2.0, during=killer)
    killer.join()
    events = summary["safety_events"]
    stale = [e for e in events if e["what"] == "stale measurement"]
    assert stale, json.dumps(events)
    assert "old (limit 500.0 ms)" in stale[0]["reason"]
    assert summary["final"]["mode"] == "disarmed"
    assert summary["backend"]["state"] == DISARMED
    assert not summary["faulted"]  # a trip, not an exception
