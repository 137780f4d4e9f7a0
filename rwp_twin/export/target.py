"""The export on its targets: Cortex-M4F and Cortex-M3 builds, and the lockstep under qemu.

Debian's ``gcc-arm-none-eabi`` and ``libnewlib-arm-none-eabi`` build the export for
Cortex-M4F (``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os``) and Cortex-M3
(no FPU, as the authors' STM32F1). ``size`` of the controller's own object gives its
flash (text + data) and RAM (data + bss; the state is the caller's ``rwp_controller``).

The lockstep runs the loops of :mod:`rwp_twin.export.verify` on the host first (the plant
holds the Python step's current, so the readings do not depend on the C), then steps
the export over the very same readings on an MPS2 board (AN386: Cortex-M4; AN385:
Cortex-M3) under ``qemu-system-arm``, the inputs and outputs through semihosting, and
compares the currents. Instructions per step come from the SysTick under
``-icount shift=0`` (one instruction per virtual nanosecond), calibrated on a loop of a
known instruction count; a figure, not a test of speed.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.export.build import WARNINGS, check_symbols, export_info
from rwp_twin.export.c import SOURCE
from rwp_twin.export.spec import ExportSpec
from rwp_twin.export.verify import DOUBLE_BOUND, RunResult, run_scenario, scenarios_for

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-nm", "arm-none-eabi-size", "qemu-system-arm")
INSTALL = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
CALIBRATION_INSTRUCTIONS = 2_000_000
"""The harness's calibration loop: 1e6 turns of (subs, bne)."""


@dataclass(frozen=True)
class Target:
    """A Cortex-M build and the MPS2 board qemu runs it on."""

    board: str
    flags: tuple[str, ...]


TARGETS = {
    "cortex-m4": Target("mps2-an386", ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16",
                                       "-mfloat-abi=hard", "-Os")),
    "cortex-m3": Target("mps2-an385", ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft",
                                       "-Os")),
}


def missing_tools() -> list[str]:
    """The cross tools not on PATH (newlib is checked by the first link)."""
    return [tool for tool in TOOLS if shutil.which(tool) is None]


def check_toolchain() -> None:
    """A UserError naming the install line when the cross toolchain or qemu is missing."""
    missing = missing_tools()
    if missing:
        raise UserError(f"--target: {missing[0]} is not on PATH ({INSTALL})")


def _run(command: list[str], what: str, cwd: Path | None = None, timeout: float = 600) -> str:
    try:
        result = subprocess.run(command, capture_output=True, text=True, check=False,
                                cwd=cwd, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise UserError(f"{what}: no answer within {timeout:g} s") from None
    if result.returncode != 0:
        lines = (result.stderr.strip() or result.stdout.strip()).splitlines()
        raise UserError(f"{what} failed: {lines[0] if lines else result.returncode}")
    return result.stdout


def _template(name: str) -> str:
    return resources.files("rwp_twin.export").joinpath("templates", name).read_text("utf-8")


def object_size(folder: Path, work: Path, target: str) -> dict[str, int]:
    """Compile the controller alone for ``target``; its text, data and bss [bytes]."""
    flags = TARGETS[target].flags
    obj = work / f"rwp_controller-{target}.o"
    # -fno-tree-loop-distribute-patterns: -Os would turn the state's zeroing loops into
    # memset calls, a C-library symbol beyond libm.
    _run(["arm-none-eabi-gcc", *WARNINGS, *flags, "-ffp-contract=off",
          "-fno-tree-loop-distribute-patterns", "-c",
          str(folder / SOURCE), "-o", str(obj)], f"arm-none-eabi-gcc {target}")
    # __aeabi_*: libgcc's soft-float and division helpers, the compiler's own runtime.
    check_symbols(obj, "arm-none-eabi-nm", runtime=("__aeabi_",))
    out = _run(["arm-none-eabi-size", str(obj)], "arm-none-eabi-size").splitlines()
    text, data, bss = (int(v) for v in out[1].split()[:3])
    return {"text_bytes": text, "data_bytes": data, "bss_bytes": bss,
            "flash_bytes": text + data, "ram_bytes": data + bss}


def build_harness(folder: Path, work: Path, target: str, steps: int) -> Path:
    """The harness ELF for ``target`` stepping the export over ``steps`` samples."""
    harness = work / "harness.c"
    harness.write_text(_template("target_main.c.tmpl").replace("$max_steps", str(steps))
                       .replace("$inputs", "inputs.bin").replace("$outputs", "outputs.bin"))
    startup = work / "startup.c"
    startup.write_text(_template("startup.c.tmpl"))
    script = work / "mps2.ld"
    script.write_text(_template("mps2.ld.tmpl"))
    elf = work / f"harness-{target}.elf"
    _run(["arm-none-eabi-gcc", *TARGETS[target].flags, "-ffp-contract=off",
          "--specs=rdimon.specs", "-T", str(script), "-I", str(folder), str(startup),
          str(folder / SOURCE), str(harness), "-o", str(elf), "-lm"], "link the harness")
    return elf


class _Recorder:
    """A stepper that records what the lockstep gives the C (the readings, the arms)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float]] = []
        self.arms: list[int] = []
        self._arm = 0

    def arm(self) -> None:
        """The next step's row carries the arm."""
        self._arm = 1

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """Record the step's inputs; 0 A (the plant holds the Python step's current)."""
        self.rows.append((now, t, theta, wheel_angle))
        self.arms.append(self._arm)
        self._arm = 0
        return 0.0

    @property
    def mode(self) -> int:
        """Not known here (the harness runs later)."""
        return 0


def run_on_target(
    elf: Path, work: Path, target: str, recorder: _Recorder
) -> tuple[np.ndarray, float]:
    """Step the harness on qemu over the recorded readings; (currents [A], instructions/step)."""
    n = len(recorder.rows)
    inputs = work / "inputs.bin"
    inputs.write_bytes(struct.pack("<I", n) + np.asarray(recorder.rows, "<f8").tobytes()
                       + bytes(recorder.arms))
    outputs = work / "outputs.bin"
    outputs.unlink(missing_ok=True)
    _run(["qemu-system-arm", "-M", TARGETS[target].board, "-nographic", "-monitor", "none",
          "-serial", "none", "-semihosting-config", "enable=on,target=native",
          "-icount", "shift=0", "-kernel", str(elf)], f"qemu-system-arm {target}", cwd=work)
    if not outputs.is_file():
        raise UserError(f"qemu-system-arm {target}: the harness wrote no outputs")
    data = outputs.read_bytes()
    count, ticks, calibration = struct.unpack("<III", data[:12])
    currents = np.frombuffer(data[12:12 + 8 * count], "<f8")
    per_tick = CALIBRATION_INSTRUCTIONS / calibration if calibration else float("nan")
    return currents, ticks / max(count, 1) * per_tick


def verify_target(spec: ExportSpec, folder: Path, target: str, *,
                  duration: float = 10.0) -> dict[str, Any]:
    """The lockstep of the export in ``folder`` on ``target`` under qemu; the report."""
    check_toolchain()
    real = export_info(folder).real
    steps = round(duration * spec.rate)
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix=f"rwp-{target}-") as scratch:
        work = Path(scratch)
        size = object_size(folder, work, target)
        elf = build_harness(folder, work, target, steps)
        worst, instructions = 0.0, []
        for scenario in scenarios_for(spec.mode):
            recorder = _Recorder()
            python: list[float] = []
            result: RunResult = run_scenario(
                spec, lambda r=recorder: r, scenario,  # type: ignore[misc]
                duration=duration, python_currents=python,
            )
            currents, per_step = run_on_target(elf, work, target, recorder)
            difference = np.abs(currents - np.asarray(python))
            worst = max(worst, float(np.max(difference)))
            instructions.append(per_step)
            runs.append({"scenario": scenario.name, "samples": len(python),
                         "max_abs_current_difference": float(np.max(difference)),
                         "at_time": recorder.rows[int(np.argmax(difference))][0],
                         "final_abs_theta": result.final_abs_theta,
                         "final_mode": result.final_mode, "balanced": result.balanced,
                         "driver": target, "instructions_per_step": per_step})
    bound = DOUBLE_BOUND if real == "double" else None
    within = None if bound is None else worst <= bound
    return {"estimator": spec.estimator_name, "mode": spec.mode, "real": real,
            "rate_hz": spec.rate, "target": target, "board": TARGETS[target].board,
            "max_abs_current_difference": worst, "bound": bound, "within_bound": within,
            "c_driven_all_balanced": None, "ok": within is not False,
            "instructions_per_step": float(np.mean(instructions)), **size,
            "runs": runs}
