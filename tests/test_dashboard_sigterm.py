"""SIGTERM stops ``rwp-twin serve`` within seconds while a fit runs, and takes its workers
and the loop it started with it (probe part 2, D2: 28–73 s, the fit holding the
interpreter lock of the serve process)."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import pytest
from test_dashboard_worker import long_log

from rwp_twin.dashboard.probe import Probe
from tests.runtime_helpers import children_of, process_gone, unique_name

pytestmark = pytest.mark.serial  # times serve's exit after SIGTERM (docs/testing.md)

EXIT_BOUND = 10.0
"""Seconds serve may take to exit after SIGTERM: measured about 1–2 s (stopping the
dashboard, killing the workers, the loop's zero-current stop); the margin is for a loaded
2-core machine. Today's tree took 28–73 s."""


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        for child in children_of(todo.pop()):
            found.append(child)
            todo.append(child)
    return found


def _comm(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/comm").read_text().strip()
    return ""


def _wait(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


def test_sigterm_stops_serve_during_a_fit_within_seconds(tmp_path):
    log = long_log(tmp_path)
    serve = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "serve", "--port", "0", "--rate", "200",
         "--name", unique_name("test-sigterm"), "--recordings", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([serve.stdout], [], [], 180.0)
        assert ready, "serve printed no address within 180 s"
        line = serve.stdout.readline()
        assert line.startswith("rwp-twin dashboard: "), line + serve.stderr.read()
        page = urllib.parse.urlsplit(line.split()[2])
        websocket = urllib.parse.parse_qs(page.query)["websocket"][0]
        with Probe(websocket) as probe:
            assert _wait(lambda: {"Fit", "or paths (;-separated)"} <= set(probe.gui_values),
                         60.0), "the Identify folder never reached the test's client"
            probe.set_value("or paths (;-separated)", str(log))
            time.sleep(0.5)
            probe.set_value("Fit", True)
            # The fit's worker beside the catching region's (today's tree has neither: the
            # wait ends without them and the fit runs inside serve).
            _wait(lambda: sum(_comm(p) == "rwp-worker" for p in _descendants(serve.pid)) >= 2,
                  60.0)
            time.sleep(3.0)  # into the fit
            before = _descendants(serve.pid)
            workers = [p for p in before if _comm(p) == "rwp-worker"]
            started = time.monotonic()
            serve.send_signal(signal.SIGTERM)
            try:
                serve.wait(EXIT_BOUND)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"serve still running {EXIT_BOUND:g} s after SIGTERM "
                                     "during a fit") from None
            took = time.monotonic() - started
        assert serve.returncode == 0, serve.stderr.read()
        assert len(workers) >= 2, f"the fit did not run in a worker process ({before})"
        assert _wait(lambda: all(process_gone(p) for p in before), 5.0), (
            f"left running after serve exited: {[p for p in before if not process_gone(p)]}")
        assert took < EXIT_BOUND
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait(10)
        for pid in _descendants(os.getpid()):
            if _comm(pid) == "rwp-worker":
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
