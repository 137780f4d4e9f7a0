"""The command line in a pipe whose reader has gone (``rwp-twin params | head -3``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys


def test_a_reader_that_closes_the_pipe_ends_the_command_quietly() -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # closed before the first write: the same as `| head -3` finishing first
    try:
        done = subprocess.run([sys.executable, "-m", "rwp_twin", "params"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert done.stderr == "", f"expected no traceback, got: {done.stderr}"
    assert done.returncode == 128 + signal.SIGPIPE
