"""The export on Cortex-M4F and Cortex-M3 under qemu-system-arm (MPS2 boards, semihosting).

Needs Debian's gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm
(``.ci/run`` installs them): without them the test skips, saying so, unless CI is set,
where their absence is a failure. The instructions per step are a figure, not a test of
speed; what is checked is the lockstep, the build and its size.
"""

from __future__ import annotations

import os

import pytest

from rwp_twin.export.c import write_export
from rwp_twin.export.spec import build_spec
from rwp_twin.export.target import INSTALL, missing_tools, verify_target
from rwp_twin.export.verify import DOUBLE_BOUND
from rwp_twin.params import rig

MISSING = missing_tools()
if MISSING and not os.environ.get("CI"):
    pytest.skip(f"{MISSING[0]} is not on PATH ({INSTALL}); CI is not set", allow_module_level=True)


@pytest.mark.parametrize(("target", "mode"), [("cortex-m4", "balance"), ("cortex-m3", "swing-up")])
def test_double_export_on_the_target_equals_the_python_step(tmp_path, target, mode):
    assert not MISSING, f"CI is set but {MISSING[0]} is missing ({INSTALL})"
    spec = build_spec(rig(), mode=mode)
    write_export(spec, tmp_path / "fw")
    report = verify_target(spec, tmp_path / "fw", target, duration=2.0)
    assert report["max_abs_current_difference"] <= DOUBLE_BOUND, report["runs"]
    assert report["ok"] and len(report["runs"]) >= 4
    assert 1000 < report["flash_bytes"] < 65536
    assert report["ram_bytes"] == 0, "the state is the caller's struct: no static RAM"
    assert report["instructions_per_step"] > 100


def test_float_export_builds_for_the_m4f_with_its_fpu(tmp_path):
    assert not MISSING, f"CI is set but {MISSING[0]} is missing ({INSTALL})"
    spec = build_spec(rig(), real="float")
    write_export(spec, tmp_path / "fw")
    report = verify_target(spec, tmp_path / "fw", "cortex-m4", duration=1.0)
    double = build_spec(rig())
    write_export(double, tmp_path / "fw2")
    soft = verify_target(double, tmp_path / "fw2", "cortex-m4", duration=1.0)
    # Single precision in the FPU against double in software: several times fewer.
    assert report["instructions_per_step"] * 4 < soft["instructions_per_step"]
