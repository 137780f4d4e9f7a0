"""An emulator is ready to serve once made: its first steps load no compiled code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

# Every shipped emulated rig: the family's drives are made and served in a fresh process.
EMULATED_RIGS = ("emulated-odrive", "emulated-epos2", "emulated-epos4", "emulated-moteus",
                 "emulated-ak")  # fmt: skip

FIRST_STEPS = """
import sys
from numba.core.dispatcher import Dispatcher
from rwp_twin.can.registry import emulator_for
from rwp_twin.can.rig import load_rig
emulator = emulator_for(load_rig(sys.argv[1]), None, 1)
loaded = []
first_call = Dispatcher._compile_for_args
def spy(self, *args, **kws):
    loaded.append(self.py_func.__name__)
    return first_call(self, *args, **kws)
Dispatcher._compile_for_args = spy
emulator.start(0.0)
for k in range(1, 4):
    emulator.update(0.002 * k)
    emulator.pop_due(0.002 * k)
print(",".join(loaded))
"""


@pytest.mark.parametrize("name", EMULATED_RIGS)
def test_an_emulators_first_steps_load_no_compiled_code(name: str) -> None:
    # A compiled function's first call in a process loads it from numba's cache or compiles
    # it: 0.9 s on a cold cache (a fresh clone), so an emulator doing that at its first step
    # answered nobody for 0.9 s (CI: can-check heard no frame in 0.5 s). Its constructor
    # must have called everything its steps call; a fresh process shows what it missed.
    rig_file = Path(__file__).parents[1] / "hardware" / f"{name}.toml"
    done = subprocess.run([sys.executable, "-c", FIRST_STEPS, str(rig_file)],
                          capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    loaded = done.stdout.strip()
    assert loaded == "", f"{name}: first loaded at its first steps, not when made: {loaded}"
