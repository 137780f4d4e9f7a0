"""Helpers for tests that run real loops in subprocesses."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from rwp_twin.runtime.channel import LoopUnavailableError
from rwp_twin.runtime.discovery import announcement_path, read_announcement, socket_path
from rwp_twin.runtime.shm import shm_directory
from rwp_twin.runtime.telemetry import TelemetryReader


def unique_name(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def wait_for(condition: Callable[[], object], timeout: float = 30.0, what: str = "") -> object:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what or condition}")


def announced(name: str) -> dict | None:
    with contextlib.suppress(LoopUnavailableError):
        return read_announcement(name)
    return None


def attach_telemetry(name: str, timeout: float = 30.0) -> TelemetryReader:
    """The telemetry of loop ``name`` once it is up and has written some rows."""
    announcement = wait_for(lambda: announced(name), timeout, f"loop {name}")
    reader = TelemetryReader.attach(announcement["segment"])
    wait_for(lambda: reader.head > 50, timeout, "telemetry rows")
    return reader


def start_run(name: str, *args: str) -> subprocess.Popen:
    """``rwp-twin run`` at 200 Hz, normal priority, under ``name``."""
    command = [sys.executable, "-m", "rwp_twin", "run", "--name", name, "--rate", "200",
               "--rt-priority", "0", "--no-status", *args]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def children_of(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                stat = (entry / "stat").read_text()
                if int(stat.rpartition(")")[2].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


def clean_up_loop(name: str, reader: TelemetryReader | None = None) -> None:
    """Remove what a loop killed with SIGKILL leaves behind."""
    for path in (announcement_path(name), socket_path(name)):
        path.unlink(missing_ok=True)
    if reader is not None and reader.segment is not None:
        reader.segment.path.unlink(missing_ok=True)
    for leftover in shm_directory().glob(f"rwp-twin-{name}-*"):
        leftover.unlink(missing_ok=True)


def process_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@contextlib.contextmanager
def rig_dashboard(prefix: str) -> Iterator[Any]:
    """A dashboard (any free port) on a loop of its own on the simulated `rig` preset, the one
    `make serve` opens on; the loop is named ``prefix`` and this process's pid. Stopped after."""
    from rwp_twin.dashboard.app import Dashboard
    from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
    from rwp_twin.params import rig

    link = start(LoopRequest(name=f"{prefix}-{os.getpid()}", params=rig()), "sim")
    board = Dashboard(link, port=0)
    try:
        yield board
    finally:
        board.stop()
        stop_owned(link)


_KEPT: list[Any] = []


def keep_a_semaphore() -> int:
    """A worker job that makes a multiprocessing semaphore and keeps it for the process's
    life, as numba's threading layer does with its init lock (an RLock of the worker's
    default context, the fork server's, which names it and registers the name with the
    resource tracker); returns the process id."""
    import multiprocessing

    _KEPT.append(multiprocessing.get_context().RLock())
    return os.getpid()
