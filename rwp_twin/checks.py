"""The value checks every input of rwp-twin goes through, with one wording.

Parameter files, rig files, tunables (CLI, dashboard, command channel), the
dashboard's inputs and the controller all check their numbers here. Each check
takes ``where`` — what names the value for the user: ``"params.toml: [pendulum]
mass"``, ``"--gains"``, ``"tunable K[1]"``, ``"current limit"`` — and returns
the accepted value or raises :class:`InvalidValue` with one line::

    <where>: expected a number, got 'big'
    <where>: must be finite, got nan
    <where>: must be positive, got -0.578
    <where>: must not be negative, got -1.0
    <where>: 2000 kg is outside (0, 1000] kg
    <where>: must be a whole number, got 2.5
    <where>: expected 3 numbers, got [1, 2]
    <where>: K = (-1.66e+05, …): unstable at 100 Hz under zero-order hold (…)

A module with its own error class (``ParameterError``, ``TunablesError``,
``CanConfigError``) wraps its checks in ``with as_error(ItsError):`` so its
callers keep catching what they caught.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import stat
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin.errors import UserError

FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Largest finite float32 (≈ 3.4e38): what a value sent in a float32 CAN field can be."""
SIMULATED_RATE = (10.0, 100_000.0)
"""The rate range [Hz] of a control loop on simulated time (``simulate``, ``region``, a
study's spec, benchmarks): below 10 Hz a sample period is several times the pendulum's
fall time constant (about 0.05 s for the rig); above 100 kHz is finer than any rig's
loop. The real-time loop has its own, narrower range (the scheduler's ``MIN_RATE`` to
``MAX_RATE``): it has a wall clock to keep."""

MAX_GAIN = 1e6
"""Largest magnitude of any gain accepted (state feedback K [A/rad, A·s/rad], estimator gains).
At 1e6 A/rad a one-microradian reading already saturates any driver the twin models; larger
gains only turn round-off into full-scale current or overflow the estimators to NaN."""


class InvalidValue(UserError):  # noqa: N818 - it is the value that is invalid, not the program
    """A value failed a check; the message is one line naming where and why."""


@contextlib.contextmanager
def as_error(error: type[UserError]) -> Iterator[None]:
    """Re-raise an :class:`InvalidValue` from the block as ``error`` (same message)."""
    try:
        yield
    except InvalidValue as exc:
        if isinstance(exc, error):
            raise
        raise error(str(exc)) from None


def fmt(value: float) -> str:
    """A number as the messages show it: six significant digits."""
    return f"{value:.6g}"


def _unit(unit: str) -> str:
    return f" {unit}" if unit else ""


def _shown(value: Any) -> str:
    """``value`` as the user typed it (a numpy scalar shown as a plain number)."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def number(where: str, value: Any) -> float:
    """``value`` as a finite float; a bool, a string or None is not a number."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidValue(f"{where}: expected a number, got {_shown(value)}")
    try:
        result = float(value)
    except OverflowError:  # an int beyond float range
        raise InvalidValue(f"{where}: must be finite, got {_shown(value)}") from None
    if not math.isfinite(result):
        raise InvalidValue(f"{where}: must be finite, got {_shown(value)}")
    return result


def in_range(
    where: str,
    value: Any,
    low: float,
    high: float,
    unit: str = "",
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite number in [low, high] [``unit``]; an open end excludes its bound."""
    return _within(where, number(where, value), low, high, unit, low_open, high_open)


def _within(
    where: str, result: float, low: float, high: float, unit: str,
    low_open: bool = False, high_open: bool = False,
) -> float:
    below = result <= low if low_open else result < low
    above = result >= high if high_open else result > high
    if below or above:
        left, right = "(" if low_open else "[", ")" if high_open else "]"
        raise InvalidValue(
            f"{where}: {fmt(result)}{_unit(unit)} is outside "
            f"{left}{fmt(low)}, {fmt(high)}{right}{_unit(unit)}"
        )
    return result


def positive(where: str, value: Any, high: float = math.inf, unit: str = "") -> float:
    """A finite number in (0, ``high``] [``unit``]."""
    result = number(where, value)
    if result <= 0:
        raise InvalidValue(f"{where}: must be positive, got {_shown(value)}")
    return _within(where, result, 0.0, high, unit, low_open=True)


def non_negative(where: str, value: Any, high: float = math.inf, unit: str = "") -> float:
    """A finite number in [0, ``high``] [``unit``]."""
    result = number(where, value)
    if result < 0:
        raise InvalidValue(f"{where}: must not be negative, got {_shown(value)}")
    return _within(where, result, 0.0, high, unit)


def float32(where: str, value: Any, unit: str = "") -> float:
    """A number that stays finite when sent as a float32 (|value| ≤ 3.4e38)."""
    return in_range(where, value, -FLOAT32_MAX, FLOAT32_MAX, unit)


def whole_number(where: str, value: Any, low: int, high: int) -> int:
    """An integer in [low, high]; a float with a fractional part is rejected.

    Python ints are compared exactly, so 2**63 is out of an int64 range, not rounded into it.
    """
    if isinstance(value, int | np.integer) and not isinstance(value, bool):
        result = int(value)
    else:
        as_float = number(where, value)
        if not as_float.is_integer():
            raise InvalidValue(f"{where}: must be a whole number, got {fmt(as_float)}")
        result = int(as_float)
    if not low <= result <= high:  # every digit shown: 16777217 is not 1.67772e+07
        raise InvalidValue(f"{where}: {result} is outside [{low}, {high}]")
    return result


def choice(where: str, value: Any, options: Sequence[str]) -> str:
    """One of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise InvalidValue(f"{where}: {value!r} is not one of {', '.join(options)}")
    return value


def vector(where: str, value: Any, size: int, bound: float = math.inf) -> tuple[float, ...]:
    """``size`` finite numbers, each of magnitude at most ``bound``."""
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence | np.ndarray):
        raise InvalidValue(f"{where}: expected {size} numbers, got {value!r}")
    if len(value) != size:
        raise InvalidValue(f"{where}: expected {size} numbers, got {len(value)}: {value!r}")
    # The loop checks every snapshot's arrays between ticks: the well-formed case is one
    # pass (NaN fails both comparisons); anything else takes the path that words the reason.
    if all(type(v) is float or type(v) is int for v in value):
        floats = tuple(float(v) for v in value)
        if all(-bound <= v <= bound for v in floats):
            return floats
    return tuple(in_range(f"{where}[{i}]", v, -bound, bound) for i, v in enumerate(value))


def number_list(where: str, text: str, size: int | None = None, sep: str = ",") -> list[float]:
    """Numbers typed as ``1,-2,3`` on a command line (``size`` of them, if given)."""
    count = f"{size} " if size is not None else ""
    spelled = {",": "comma", ":": "colon"}.get(sep, repr(sep))
    problem = f"{where}: expected {count}{spelled}-separated numbers, got {text!r}"
    try:
        values = [float(v) for v in text.split(sep)]
    except ValueError:
        raise InvalidValue(problem) from None
    if size is not None and len(values) != size:
        raise InvalidValue(problem)
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise InvalidValue(f"{where}: value {i + 1} must be finite, got {text!r}")
    return values


# --- stability in discrete time -------------------------------------------------------------


def zoh_current_model(
    a1: float, b1: float, b2: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (Φ, Γ) of the current-input linearisation over ``dt`` [s].

    Closed form (microseconds, no matrix exponential): with ω = √a1 the (θ, θ̇) block is
    the hyperbolic rotation of θ̈ = a1·θ + b1·I, and θ̇_r needs no integral of its own
    because θ̈_r = −a1·θ + b2·I = −(θ̈ − b1·I) + b2·I, so
    θ̇_r(dt) = θ̇_r(0) − (θ̇(dt) − θ̇(0)) + (b1 + b2)·I·dt.
    """
    if not a1 > 0:
        raise InvalidValue(f"model: a1 must be positive for the upright linearisation, got {a1!r}")
    w = math.sqrt(a1)
    c, s = math.cosh(w * dt), math.sinh(w * dt)
    phi = np.array([[c, s / w, 0.0], [w * s, c, 0.0], [-w * s, 1.0 - c, 1.0]])
    gamma_dot = b1 * s / w
    gamma = np.array([b1 * (c - 1.0) / a1, gamma_dot, -gamma_dot + (b1 + b2) * dt])
    return phi, gamma


def spectral_radius(
    a1: float, b1: float, b2: float, gains: Sequence[float] | np.ndarray, dt: float
) -> float:
    """Largest |eigenvalue| of Φ − Γ·K: the loop I = −K·X sampled every ``dt`` [s] under ZOH.

    a1 [1/s²], b1 and b2 [rad/(s²·A)] as in ``Params``; below 1 is stable.
    """
    phi, gamma = zoh_current_model(float(a1), float(b1), float(b2), float(dt))
    closed = phi - np.outer(gamma, np.asarray(gains, dtype=float))
    return float(np.max(np.abs(np.linalg.eigvals(closed))))


def _schur_stable(m: np.ndarray, radius: float) -> bool:
    """Whether every eigenvalue of the 3×3 ``m`` lies inside |z| < ``radius`` (Jury's test on
    its characteristic polynomial; pure arithmetic, no eigen-solver in the loop)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    trace = a + e + i
    minors = (a * e - b * d) + (a * i - c * g) + (e * i - f * h)
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    # p(z) = z³ + c2 z² + c1 z + c0 of m/radius
    c2, c1, c0 = -trace / radius, minors / radius**2, -det / radius**3
    p_plus, p_minus = 1 + c2 + c1 + c0, -1 + c2 - c1 + c0
    return abs(c0) < 1 and p_plus > 0 and p_minus < 0 and abs(c0 * c0 - 1) > abs(c0 * c2 - c1)


def stable_gains(
    where: str, gains: Any, a1: float, b1: float, b2: float, rate: float
) -> tuple[float, float, float]:
    """K = (k1, k2, k3) [A/rad, A·s/rad, A·s/rad], bounded by :data:`MAX_GAIN`, whose loop is
    stable when sampled at ``rate`` [Hz] under zero-order hold (spectral radius below 1)."""
    k = vector(where, gains, 3, MAX_GAIN)
    phi, gamma = zoh_current_model(float(a1), float(b1), float(b2), 1.0 / float(rate))
    # A radius a hair below 1 is a loop that never settles; demand a visible margin.
    if not _schur_stable(phi - np.outer(gamma, k), 1.0 - 1e-9):
        radius = spectral_radius(a1, b1, b2, k, 1.0 / rate)
        raise InvalidValue(
            f"{where}: K = ({', '.join(fmt(g) for g in k)}) is unstable at {fmt(rate)} Hz under "
            f"zero-order hold (closed-loop spectral radius {fmt(radius)}, must be below 1)"
        )
    return k  # type: ignore[return-value]


# --- files ----------------------------------------------------------------------------------


def output_file(where: str, path: str | os.PathLike[str]) -> Path:
    """A file the command will write: its folder exists and is writable, it is no folder."""
    target = Path(path)
    if target.is_dir():
        raise InvalidValue(f"{where}: {target} is a directory, expected a file path")
    _writable_folder(where, target)
    return target


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file: one resolved path (symbolic links followed),
    or one inode (a hard link)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): not the same file
        return False


def outputs_apart(outputs: Mapping[str, str | os.PathLike[str] | None],
                  inputs: Sequence[str | os.PathLike[str]]) -> dict[str, Path]:
    """The given ``outputs`` (option → path; None: not asked for) as :func:`output_file`
    checks them, none of them one of the ``inputs`` nor inside an input folder (a
    recording), nor two of them the same file; else :class:`InvalidValue` naming the
    option. Called before any work, so that nothing the user has is written over.
    """
    checked: dict[str, Path] = {}
    for where, given in outputs.items():
        if given is None:
            continue
        target = output_file(where, given)
        real = target.resolve()
        for source in inputs:
            src = Path(source)
            inside = src.is_dir() and src.resolve() in real.parents
            if inside or _same_file(target, src):
                what = "inside the input" if inside else "the input"
                raise InvalidValue(f"{where}: {target} is {what} {src}; writing there would "
                                   "destroy it (choose another path)")
        for other, path in checked.items():
            if _same_file(target, path):
                raise InvalidValue(f"{where}: {target} is the same file as {other}")
        checked[where] = target
    return checked


def image_file(where: str, path: str | os.PathLike[str]) -> Path:
    """A figure the command will write (:func:`output_file`) whose suffix names a format
    matplotlib writes (png, pdf, svg, ...): checked before the work, not after it."""
    target = output_file(where, path)
    from matplotlib.backend_bases import FigureCanvasBase  # only when a figure is asked for

    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    suffix = target.suffix.lower().lstrip(".")
    if suffix not in formats:
        got = f"'.{suffix}'" if suffix else "no suffix"
        raise InvalidValue(f"{where}: {target}: {got} is not an image format that can be "
                           f"written (one of {', '.join('.' + f for f in formats)})")
    return target


def new_directory(where: str, path: str | os.PathLike[str]) -> Path:
    """A directory the command will create: it does not exist and its parent is writable."""
    target = Path(path)
    if target.exists():
        raise InvalidValue(f"{where}: {target} already exists")
    _writable_folder(where, target)
    return target


def _writable_folder(where: str, target: Path) -> None:
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InvalidValue(f"{where}: {folder} is not an existing directory")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InvalidValue(f"{where}: {folder} is not writable")


MAX_TOML_BYTES = 1 << 20
"""Largest parameter or rig file read [bytes] (1 MiB): the shipped ones are a few kB."""
KERNEL_FOLDERS = (Path("/proc"), Path("/sys"), Path("/dev"))
"""Folders whose files are kernel interfaces, not data: their reported size is no promise
(/proc/self/environ says 0 bytes and has the environment; a read of /proc/kmsg waits for
the kernel's next message for good), so nothing under them is read."""


def _size(count: int) -> str:
    """A byte count as the messages show it: ``2.1 GB (2147483648 bytes)``."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if count >= scale:
            return f"{count / scale:.3g} {unit} ({count} bytes)"
    return f"{count} bytes"


def _kind_of(mode: int) -> str | None:
    """What a file that is not a regular file is, in words; None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def read_user_file(path: str | os.PathLike[str], error: type[UserError], kind: str,
                   budget: int) -> bytes:
    """The bytes of the user's regular file ``path``, at most ``budget`` bytes.

    Every reader of a file the user names goes through here. Refused with ``error`` and one
    line naming the file and what is wrong with it, before anything is read: a path under
    :data:`KERNEL_FOLDERS` (also through a symbolic link), a directory, FIFO, socket or
    device, a file larger than ``budget``. The file is opened non-blocking and checked
    again on the open descriptor, so a FIFO swapped in after the check cannot block the
    caller either. No message quotes the file's content.
    """
    given = Path(path)
    try:
        real = given.resolve()
    except (OSError, RuntimeError):  # a symbolic-link loop
        raise error(f"{given}: cannot resolve the path (a symbolic-link loop?)") from None
    for folder in KERNEL_FOLDERS:
        if real == folder or folder in real.parents:
            raise error(f"{given}: is under {folder}, a kernel interface, not a {kind} file")
    try:
        info = os.stat(real)
    except FileNotFoundError:
        raise error(f"{given}: no such {kind} file") from None
    except OSError as exc:
        raise error(f"{given}: cannot read: {exc.strerror}") from None
    what = _kind_of(info.st_mode)
    if what is not None:
        raise error(f"{given}: is {what}, expected a {kind} file")
    if info.st_size > budget:
        raise error(f"{given}: {_size(info.st_size)} is more than the {_size(budget)} a "
                    f"{kind} file may have")
    try:
        fd = os.open(real, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise error(f"{given}: cannot read: {exc.strerror}") from None
    try:
        opened = os.fstat(fd)
        what = _kind_of(opened.st_mode)
        if what is not None or (opened.st_dev, opened.st_ino) != (info.st_dev, info.st_ino):
            raise error(f"{given}: changed while it was opened (now {what or 'another file'})")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            raw = handle.read(budget + 1)  # a file that grew past the stat is still bounded
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
            raise error(f"{given}: would block on reading, not a {kind} file") from None
        raise error(f"{given}: cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(raw) > budget:
        raise error(f"{given}: more than the {_size(budget)} a {kind} file may have")
    return raw


def read_toml(path: Path, error: type[UserError], kind: str) -> dict[str, Any]:
    """A TOML file's tables; an unreadable, non-UTF-8 or too deeply nested file is ``error``
    (read by :func:`read_user_file` within :data:`MAX_TOML_BYTES`)."""
    raw = read_user_file(path, error, kind, MAX_TOML_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(
            f"{path}: not UTF-8 text (byte {exc.start} is {raw[exc.start]:#04x}); "
            "TOML files are UTF-8"
        ) from None
    return parse_toml(text, error, str(path))


def parse_toml(text: str, error: type[UserError], where: str) -> dict[str, Any]:
    """The tables of TOML ``text``; invalid or too deeply nested text is ``error`` naming
    ``where``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{where}: not valid TOML: nested too deeply") from None
