"""Compiling an export with the host's C compiler, and calling it through ctypes.

The flags are the issue's (``-std=c99 -Wall -Wextra -Werror -pedantic``) plus
``-ffp-contract=off``: a fused multiply-add rounds once where the twin rounds twice.
The object's undefined symbols are listed with ``nm``; anything but libm's is an error
(a firmware links no C library beyond it).
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from rwp_twin.control.layout import AFTER_FALL_NAMES, MODE_NAMES
from rwp_twin.errors import UserError
from rwp_twin.export.c import HEADER, SOURCE

WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
"""The export compiles cleanly under these."""
HOST_FLAGS = (*WARNINGS, "-O2", "-ffp-contract=off")
LIBM = frozenset({
    "sin", "cos", "sincos", "exp", "tanh", "pow", "sqrt", "fabs", "floor", "ceil", "copysign",
    "remainder", "nearbyint",
    "sinf", "cosf", "sincosf", "expf", "tanhf", "powf", "sqrtf", "fabsf", "floorf", "ceilf",
    "copysignf", "remainderf",
})
"""What the export may leave to the C library: <math.h>'s functions it calls (gcc may
fuse a sin and a cos of one angle into sincos)."""


def compiler(name: str = "gcc") -> str:
    """The path of the C compiler ``name``; a UserError naming how to get it if absent."""
    path = shutil.which(name)
    if path is None:
        raise UserError(f"--verify: no C compiler {name!r} on PATH (apt-get install gcc)")
    return path


def _run(command: list[str], what: str) -> str:
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        first = (result.stderr.strip() or result.stdout.strip()).splitlines()
        raise UserError(f"{what} failed: {first[0] if first else result.returncode}")
    return result.stdout


def undefined_symbols(obj: Path, nm: str = "nm") -> set[str]:
    """The undefined symbols of an object file."""
    out = _run([shutil.which(nm) or nm, "-u", str(obj)], f"{nm} {obj.name}")
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def check_symbols(obj: Path, nm: str = "nm", runtime: tuple[str, ...] = ()) -> set[str]:
    """The object's undefined symbols, all of them libm's (or the compiler's own runtime,
    names starting with one of ``runtime``); else a UserError naming one."""
    symbols = undefined_symbols(obj, nm)
    foreign = sorted(s for s in symbols - LIBM if not s.startswith(runtime or ("\0",)))
    if foreign:
        raise UserError(f"{obj.name}: undefined symbol {foreign[0]!r} is not libm's")
    return symbols


def build_host(folder: Path, work: Path) -> Path:
    """Compile the export in ``folder`` (and the size shim) into a shared library in ``work``."""
    gcc = compiler()
    work.mkdir(parents=True, exist_ok=True)
    obj = work / "rwp_controller.o"
    _run([gcc, *HOST_FLAGS, "-fPIC", "-c", str(folder / SOURCE), "-o", str(obj)],
         f"gcc {SOURCE}")
    check_symbols(obj)
    shim = work / "rwp_shim.c"
    shim.write_text(
        resources.files("rwp_twin.export").joinpath("templates", "shim.c.tmpl").read_text()
    )
    library = work / "librwp_controller.so"
    _run([gcc, *HOST_FLAGS, "-fPIC", "-shared", "-I", str(folder), str(obj), str(shim),
          "-o", str(library), "-lm"], "gcc -shared")
    return library


@dataclass(frozen=True)
class ExportInfo:
    """What an export's header says about the controller it holds."""

    real: str
    estimator: str
    rate: float
    """[Hz]."""
    start_mode: str
    after_fall: str
    K: tuple[float, float, float]


def export_info(folder: Path) -> ExportInfo:
    """Read an export's header in ``folder``; a UserError if it is not one of rwp-twin's."""
    path = folder / HEADER
    if not path.is_file():
        raise UserError(f"{folder}: no {HEADER} (write one with rwp-twin export c --out)")
    text = path.read_text(encoding="utf-8")
    found = dict(re.findall(r"^#define (RWP_\w+) (\S+)", text, re.MULTILINE))
    try:
        return ExportInfo(
            real=header_real(folder),
            estimator=found["RWP_ESTIMATOR_NAME"].strip('"'),
            rate=float(found["RWP_RATE_HZ"]),
            start_mode=MODE_NAMES[int(found["RWP_START_MODE"])],
            after_fall=AFTER_FALL_NAMES[int(found["RWP_AFTER_FALL"])],
            K=tuple(float(found[f"RWP_K{i}"].strip("()")) for i in (1, 2, 3)),  # type: ignore[arg-type]
        )
    except (KeyError, ValueError, IndexError):
        raise UserError(f"{path}: not an rwp-twin export (its #define lines are missing)") from None


def header_real(folder: Path) -> str:
    """``double`` or ``float``: the real type the export in ``folder`` was made with."""
    text = (folder / HEADER).read_text(encoding="utf-8")
    for line in text.splitlines():
        if line.startswith("typedef ") and line.rstrip().endswith(" rwp_real;"):
            return line.split()[1]
    raise UserError(f"{folder / HEADER}: no 'typedef ... rwp_real;' (not an rwp-twin export)")


class CController:
    """One ``rwp_controller`` of a compiled export, called through ctypes."""

    def __init__(self, library: Path, real: str) -> None:
        self.lib = ctypes.CDLL(str(library))
        self.real = real
        r = ctypes.c_double if real == "double" else ctypes.c_float
        lib, vp = self.lib, ctypes.c_void_p
        lib.rwp_controller_size.restype = ctypes.c_size_t
        self._state = ctypes.create_string_buffer(int(lib.rwp_controller_size()))
        self._ptr = ctypes.cast(self._state, vp)
        for name in ("init", "arm", "disarm"):
            getattr(lib, f"rwp_controller_{name}").argtypes = [vp]
        lib.rwp_controller_step_at.argtypes = [vp, ctypes.c_double, ctypes.c_double, r, r]
        lib.rwp_controller_step_at.restype = r
        for name in ("mode", "armed", "trip"):
            getattr(lib, f"rwp_controller_{name}").argtypes = [vp]
            getattr(lib, f"rwp_controller_{name}").restype = ctypes.c_int
        lib.rwp_controller_estimate.argtypes = [vp]
        lib.rwp_controller_estimate.restype = ctypes.POINTER(r)
        lib.rwp_controller_flat_size.restype = ctypes.c_size_t
        self._flat = np.zeros(int(lib.rwp_controller_flat_size()))
        flat = ctypes.POINTER(ctypes.c_double)
        lib.rwp_controller_save.argtypes = [vp, flat]
        lib.rwp_controller_load.argtypes = [vp, flat]
        self._step = lib.rwp_controller_step_at
        self.init()

    def init(self) -> None:
        """Disarmed, estimators reset."""
        self.lib.rwp_controller_init(self._ptr)

    def arm(self) -> None:
        """Arm at the next step if its reading is safe."""
        self.lib.rwp_controller_arm(self._ptr)

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """One step at loop clock ``now`` [s] on a reading taken at ``t`` [s]; the current [A]."""
        return float(self._step(self._ptr, now, t, theta, wheel_angle))

    def save(self) -> np.ndarray:
        """The whole state as doubles (the shim's flat order: est, estimate, ctrl, the
        scalars, the flags); a copy."""
        self.lib.rwp_controller_save(self._ptr, self._flat.ctypes.data_as(
            ctypes.POINTER(ctypes.c_double)))
        return self._flat.copy()

    def load(self, state: np.ndarray) -> None:
        """Set the whole state from :meth:`save`'s doubles (rounded to this build's real)."""
        flat = np.ascontiguousarray(state, dtype=float)
        if flat.shape != self._flat.shape:
            raise ValueError(f"a state of {self._flat.size} doubles, got {flat.shape}")
        self.lib.rwp_controller_load(self._ptr, flat.ctypes.data_as(
            ctypes.POINTER(ctypes.c_double)))

    @property
    def mode(self) -> int:
        """The controller mode (MODE_*)."""
        return int(self.lib.rwp_controller_mode(self._ptr))

    @property
    def armed(self) -> bool:
        """Whether current may flow."""
        return bool(self.lib.rwp_controller_armed(self._ptr))

    @property
    def trip(self) -> int:
        """RWP_TRIP_* of the last stop."""
        return int(self.lib.rwp_controller_trip(self._ptr))

    @property
    def estimate(self) -> np.ndarray:
        """(θ̂, θ̇̂, θ̇_r̂, d̂) after the last step."""
        pointer = self.lib.rwp_controller_estimate(self._ptr)
        return np.array([pointer[i] for i in range(4)], dtype=float)
