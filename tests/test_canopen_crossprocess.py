"""The twin and ``rwp-twin emulate --rig`` on a CANopen rig file, two processes over udp_multicast.

One short balancing run per protocol (CiA 402 CST with SYNC; the EPOS2's
Current Mode, event-driven), with generous limits (0.5 s stale limit and
heartbeat timeouts) so that a busy machine cannot fail it; the tight figures
come from ``rwp-twin bench loop --backend can --rig hardware/emulated-*.toml``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rwp_twin.can.backend import DISARMED, CanBackend
from rwp_twin.can.rig import load_rig
from rwp_twin.runtime.engine import LoopConfig, LoopEngine
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.rig_files import rig_with_slack

# Serial (docs/testing.md): the emulator and the loop in two processes on udp_multicast.
pytestmark = pytest.mark.serial


HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
RATE = 500.0
START_TIMEOUT = 120.0
"""Longest wait for ``rwp-twin emulate`` to open its bus [s]."""


@contextlib.contextmanager
def _scheduling_restored() -> Iterator[None]:
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def _wait_until_serving(process: subprocess.Popen[str]) -> None:
    """Its first stderr line comes once its bus is open; on a loaded machine its start (the
    imports, the plant's compiled kernels) has taken up to a minute here."""
    assert process.stderr is not None
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        ready, _, _ = select.select([process.stderr], [], [], 0.5)
        if ready:
            line = process.stderr.readline()
            assert line, f"rwp-twin emulate exited: {process.communicate(timeout=10)}"
            if line.startswith("emulate:"):
                return
    raise AssertionError(f"rwp-twin emulate did not open its bus within {START_TIMEOUT:g} s")


@pytest.mark.parametrize("name", ["emulated-epos4", "emulated-epos2"])
def test_balances_the_emulated_canopen_rig_across_processes(name: str, tmp_path: Path) -> None:
    port = random.Random(f"{os.getpid()}{name}").randrange(40_000, 60_000)
    path = HARDWARE / f"{name}.toml"
    rig = load_rig(path)
    rig = rig_with_slack(
        dataclasses.replace(
            rig,
            bus=dataclasses.replace(rig.bus, options={"port": port}),
            messages=dataclasses.replace(rig.messages, encoder=1 / RATE),
        )
    )
    summary_file = tmp_path / "emulator.json"
    command = [
        sys.executable, "-m", "rwp_twin", "emulate", "--rig", str(path), "--port", str(port),
        "--theta0", "0.05", "--seed", "1", "--duration", "300", "--json", str(summary_file),
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_serving(process)
        backend = CanBackend(rig, wait=False)
        backend.wait_for_feedback(10.0)
        prepared = prepare(Tunables.defaults(rig.params), rig.params, 1 / RATE)
        limits = SafetyLimits.for_params(rig.params, **backend.safety_overrides())
        config = LoopConfig(rate=RATE, duration=2.0, limits=limits, rt_priority=50)
        engine = LoopEngine(rig.params, backend, prepared, config)
        with _scheduling_restored():
            summary = engine.run_realtime()
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=30)
    assert not summary["faulted"], summary["error"]
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    assert abs(summary["final"]["measured"]["theta"]) < 0.02, "balanced from 0.05 rad"
    assert summary["backend"]["state"] == DISARMED and summary["backend"]["fault"] is None
    assert summary["backend"]["round_trip_us"]["samples"] > 100, "set-points echoed back"
    emulated = json.loads(summary_file.read_text(encoding="utf-8"))
    drive = emulated["axes"][str(rig.wheel.node)]
    # The exit path: zero set-point, then the rig file's quick stop.
    assert drive["state"] == "QUICK_STOP_ACTIVE", (drive, err)
    assert drive["transitions"][-1] == "OPERATION_ENABLED→QUICK_STOP_ACTIVE"
    assert emulated["watchdog_trips"] == 0
