"""Long batch work from the CLI (probe R1, R2): refused beyond the budget unless asked for,
progress on stderr, and Ctrl-C (SIGINT) stops it with the one-line 'interrupted' exit.

The compiled batch runs in chunks of about 0.2 s (rwp_twin.sim.batch.CHUNK_SECONDS) and the
interpreter sees the signal between two; before, one compiled call ran for hours and the
signal waited for it.
"""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import time

import pytest

from rwp_twin.cli import main

# SIGINT to long runs, with deadlines on the exit (docs/testing.md)
pytestmark = pytest.mark.serial

STARTUP_DEADLINE = 600.0
"""Seconds allowed for the command to start its batch (imports and compiled kernels load
slowly on a loaded two-core machine)."""
EXIT_DEADLINE = 60.0
"""Seconds allowed between SIGINT and the exit: generous for the load; the chunks are 0.2 s."""

LONG = {
    "region": ["region", "--preset", "rig", "--estimator", "finite-difference", "--horizon",
               "60", "--theta", "-0.3:0.3:300", "--theta-dot", "-2:2:300"],
    "monte-carlo": ["simulate", "--preset", "rig", "--mode", "swing-up", "--theta0", "3.14159",
                    "--monte-carlo", "5000", "--within", "3600", "--hold", "3600"],
}


@pytest.mark.parametrize("kind", sorted(LONG))
def test_work_beyond_the_budget_is_refused_up_front_in_one_line(kind, capsys):
    assert main(LONG[kind]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "closed-loop samples, more than the 1e+09" in err, err
    assert "--allow-long" in err


def _read_until(process: subprocess.Popen, marker: bytes, deadline: float) -> bytes:
    """stderr of ``process`` until ``marker`` appears (or it exits, or the deadline)."""
    assert process.stderr is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stderr, selectors.EVENT_READ)
    seen = b""
    while marker not in seen and time.monotonic() < deadline and process.poll() is None:
        if selector.select(timeout=0.2):
            seen += os.read(process.stderr.fileno(), 65536)
    return seen


@pytest.mark.parametrize("kind", sorted(LONG))
def test_ctrl_c_stops_long_work_with_the_interrupted_exit(kind):
    command = [sys.executable, "-m", "rwp_twin.cli", *LONG[kind], "--allow-long", "--progress"]
    # SIGINT at its default in the child: a suite started in the background by a shell
    # (CI runners, `make test &`) inherits SIGINT ignored, and the test would measure that.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               preexec_fn=_default_sigint)
    try:
        started = _read_until(process, b"%", time.monotonic() + STARTUP_DEADLINE)
        assert b"%" in started, f"no progress line within {STARTUP_DEADLINE} s: {started!r}"
        assert process.poll() is None, "the work ended before it could be interrupted"
        process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + EXIT_DEADLINE
        while process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert process.poll() is not None, (
            f"still running {EXIT_DEADLINE} s after SIGINT: the batch does not see the signal"
        )
        out, err = process.communicate()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 130
    name = LONG[kind][0]
    assert err.decode().strip().splitlines()[-1] == f"rwp-twin {name}: interrupted"
    assert out == b"", "nothing of a result is printed for interrupted work"
    assert b"\n" not in started.split(b"\r")[-1], "progress is one carriage-return line"


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)
