"""Readers for measured logs: the project's recordings, the authors' CSV, any mapped CSV.

Every reader returns a :class:`Log` in SI units with the project's signs
(docs/design.md §1): θ from upright, the wheel angle relative to the pendulum, the
measured current as the model's input. A file that cannot serve raises
:class:`LogError`, one line naming the file and the problem.

Column mapping for foreign CSV files (``--columns``)::

    time=NAME[:UNIT],current=NAME[:UNIT],wheel=NAME[:UNIT],pendulum=NAME[:UNIT][,reference=NAME[:UNIT]]
    [,accel_ax=NAME[:UNIT],accel_ay=...,accel_bx=...,accel_by=...]

NAME is the header text of the column (or its 0-based index); UNIT one of
:data:`UNITS` (default: SI; accelerations default to g, the ADXL345's unit).
Pendulum angles are taken as θ from upright. A file whose first line is all
numbers has no header: its columns are named by their 0-based indices.

The authors' accelerometer logs (tests/data/rig-2018-accel/README.md) are read
without a mapping: the chirps' five-name header over nine columns, and the
free swings' headerless six columns (µs, rad, four readings in g). Rows where
all four readings are exactly zero are sensors not yet read and are dropped
(a real reading carries about 1 g of gravity on some axis).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from rwp_twin import checks
from rwp_twin.errors import UserError

AUTHORS_HEADER = (
    "time(s)",
    "reference current(A)",
    "current(A)",
    "rw angle(rad)",
    "pendulum angle(rad)",
)
"""The header of the seed authors' five-column logs (data/rig-2018/README.md)."""

UNITS: dict[str, float] = {
    "g": 1.0,
    "m/s2": 1.0 / 9.80665,
    "s": 1.0,
    "ms": 1e-3,
    "us": 1e-6,
    "A": 1.0,
    "mA": 1e-3,
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "rev": 2.0 * math.pi,
}
"""Unit name → factor to SI."""

ACCEL_ROLES = ("accel_ax", "accel_ay", "accel_bx", "accel_by")
"""The four accelerometer readings: sensor A (the one farther from the pivot) x, y; B x, y."""
ROLES = ("time", "current", "wheel", "pendulum", "reference", *ACCEL_ROLES)
REQUIRED_ROLES = ("time", "current", "wheel", "pendulum")
_ROLE_KIND = {"time": "s", "current": "A", "reference": "A", "wheel": "rad", "pendulum": "rad",
              **{role: "g" for role in ACCEL_ROLES}}
_UNIT_KIND = {"s": "s", "ms": "s", "us": "s", "A": "A", "mA": "A", "rad": "rad", "deg": "rad",
              "rev": "rad", "g": "g", "m/s2": "g"}
AUTHORS_ACCEL_NAMES = ("accel A x(g)", "accel A y(g)", "accel B x(g)", "accel B y(g)")
"""Names given to the four unnamed columns after the authors' five-name header."""
FREE_SWING_NAMES = ("time(us)", "pendulum angle(rad)", *AUTHORS_ACCEL_NAMES)
"""Names given to the six columns of the authors' headerless free-swing logs."""

CLAMPED_SPREAD = 5e-3
"""A pendulum whose robust spread of angle (:func:`robust_spread`) is below this [rad] did
not swing: it is clamped. Eight counts of the authors' 10 000-count encoder, so that
quantisation and a noisy encoder's flicker of a count or two (which the peak-to-peak span
counts in full) are not taken for motion, while the chirps' 0.2 rad swing is far above."""
CLAMPED_SWING = 0.05
"""A log declared clamped whose pendulum's robust spread exceeds this [rad] (about 3°) swung:
it is fitted as declared, with a warning that the declaration looks wrong."""
MAX_LOG_BYTES = 64 << 20
"""Largest CSV log read [bytes] (64 MiB). The authors' logs are 0.2–1.2 MB (10 s at
1–3 kHz); 64 MiB holds about ten minutes at 3 kHz, and parsing it takes about 1 GB."""
LIMITS = {"time": 1e10, "current": 1e3, "reference": 1e3, "wheel": 1e9, "pendulum": 1e9,
          **{role: 1e3 for role in ACCEL_ROLES}}
"""Largest magnitude of each signal a log may hold (SI: s, A, rad): time stamps up to about
300 years (Unix epoch times pass), currents up to 1 kA (far beyond any rig's driver),
angles up to 1e9 rad (a wheel at 10⁴ rad/s for a day). Larger values are not a
measurement, and overflow the fit's arithmetic (1e300 became inf, then a traceback).
Accelerations up to 1000 g (the ADXL345 ends at 16 g)."""
GAP_FACTOR = 50.0
"""A sample interval longer than this many median steps is a gap in the recording: the fit
and the estimators cut the log there rather than integrate across it."""
MIN_SAMPLES = 50
"""Fewest samples a log (or a piece of it between gaps) needs to be fitted or estimated on:
the smoothed derivatives fit a cubic over a window; three samples 'identified' nonsense."""
MIN_DURATION = 0.3
"""Shortest log (or piece) fitted or estimated on [s]: five 60 ms smoothing windows."""


def robust_spread(values: np.ndarray) -> float:
    """The spread of ``values`` that a few outlying samples do not set: the range of the
    middle 90 % (5th to 95th percentile) [same unit]."""
    low, high = np.percentile(values, [5.0, 95.0])
    return float(high - low)


class LogError(UserError):
    """A log cannot serve for identification; the message names the file and the problem."""


@dataclass(frozen=True)
class Log:
    """One measured run, SI units, on its own (possibly uneven) time stamps."""

    file: str
    """The path as the user gave it."""
    t: np.ndarray
    """Sample times [s], strictly increasing, starting where the file starts."""
    current: np.ndarray
    """Measured motor current [A]: the model's input."""
    wheel: np.ndarray
    """Rotor angle relative to the pendulum θ_r [rad]."""
    theta: np.ndarray
    """Pendulum angle from upright θ [rad]."""
    reference: np.ndarray | None = None
    """The current the host asked for [A], when the log has it."""
    declared_kind: str | None = None
    """What the log says it is (a recording of ``rwp-twin experiment``: ``clamped`` or
    ``free-swing``); None: judged from the θ trace."""
    experiment: str | None = None
    """The experiment that made the log (chirp, steps, free-swing), when it says so."""
    accel: np.ndarray | None = None
    """Accelerometer readings [g], one row per sample: A x, A y, B x, B y (A the sensor
    farther from the pivot); None when the log has none."""
    unread_rows: int = 0
    """Rows dropped because every accelerometer reading was exactly zero (not yet read)."""

    @property
    def kind(self) -> str:
        """``"clamped"`` or ``"free-swing"``: as the log declares it, else clamped when the
        pendulum did not move (θ constant)."""
        if self.declared_kind is not None:
            return self.declared_kind
        return "clamped" if robust_spread(self.theta) < CLAMPED_SPREAD else "free-swing"

    def kind_warning(self) -> str | None:
        """A line saying why the kind looks wrong, or None: a log declared clamped whose
        pendulum swung more than :data:`CLAMPED_SWING`, or a judged-clamped log whose
        peak-to-peak span (only a few samples) exceeds the robust spread by far."""
        spread = robust_spread(self.theta)
        if self.declared_kind == "clamped" and spread > CLAMPED_SWING:
            return (f"{self.file}: declared clamped, but the pendulum angle spreads "
                    f"{spread:.3g} rad (5th to 95th percentile, more than {CLAMPED_SWING:g}): "
                    "it swung; fitted as clamped, so θ is not fitted: check the recording")
        if self.declared_kind is None and self.kind == "clamped" \
                and float(np.ptp(self.theta)) > 2 * CLAMPED_SPREAD:
            return (f"{self.file}: judged clamped (the pendulum angle spreads {spread:.3g} rad, "
                    f"5th to 95th percentile, less than {CLAMPED_SPREAD:g}) although it spans "
                    f"{float(np.ptp(self.theta)):.3g} rad peak to peak: outlying samples or a "
                    "noisy encoder, not a swing")
        return None

    def kind_reason(self) -> str:
        """Why the log is taken for its kind, in words."""
        if self.declared_kind is not None:
            return "as the recording declares"
        return (f"judged: the pendulum angle spreads {robust_spread(self.theta):.3g} rad, 5th to "
                f"95th percentile; below {CLAMPED_SPREAD:g} rad is clamped")

    @property
    def median_step(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.t[-1] - self.t[0])


def parse_columns(spec: str) -> dict[str, tuple[str, float]]:
    """Parse a ``--columns`` mapping into role → (column, factor to SI); UserError if bad."""
    mapping: dict[str, tuple[str, float]] = {}
    for item in spec.split(","):
        role, sep, rest = item.partition("=")
        role = role.strip()
        if not sep or not rest.strip():
            raise UserError(f"--columns: {item!r}: expected ROLE=COLUMN[:UNIT]")
        if role not in ROLES:
            raise UserError(
                f"--columns: {role!r}: unknown role (expected one of {', '.join(ROLES)})"
            )
        if role in mapping:
            raise UserError(f"--columns: {role!r} given twice")
        name, _, unit = rest.rpartition(":") if ":" in rest else (rest, "", "")
        unit = unit.strip() or {"s": "s", "A": "A", "rad": "rad", "g": "g"}[_ROLE_KIND[role]]
        if unit not in UNITS:
            raise UserError(f"--columns: {role}: unknown unit {unit!r} (expected one of "
                            f"{', '.join(UNITS)})")
        if _UNIT_KIND[unit] != _ROLE_KIND[role]:
            raise UserError(f"--columns: {role}: unit {unit!r} is not a {_ROLE_KIND[role]} unit")
        mapping[role] = (name.strip(), UNITS[unit])
    missing = [r for r in REQUIRED_ROLES if r not in mapping]
    if missing:
        raise UserError(f"--columns: missing {', '.join(missing)} (needs "
                        f"{', '.join(REQUIRED_ROLES)})")
    return mapping


def _check(file: str, t: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
    if len(t) < 2:
        what = "no data rows" if len(t) == 0 else "only one data row"
        raise LogError(f"{file}: {what} (a log needs at least two samples)")
    for name, values in {"time": t, **arrays}.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise LogError(f"{file}: {name}: not a finite number at sample {bad[0]} "
                           f"(of {len(values)})")
    for name, values in {"time": t, **arrays}.items():
        limit = LIMITS[name]
        bad = np.flatnonzero(np.abs(values) > limit)
        if bad.size:
            raise LogError(f"{file}: {name}: {values[bad[0]]:.3g} at sample {bad[0]} is not a "
                           f"measurement (the limit is ±{limit:g} {_ROLE_KIND[name]})")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = bad[0]
        raise LogError(f"{file}: time is not increasing at sample {i + 1} "
                       f"({t[i]:.6g} s then {t[i + 1]:.6g} s)")


def _build(file: str, columns: dict[str, np.ndarray]) -> Log:
    t = columns["time"]
    signals: dict[str, np.ndarray] = {
        k: columns[k] for k in ("current", "wheel", "pendulum", "reference") if k in columns
    }
    accel_given = [role for role in ACCEL_ROLES if role in columns]
    if accel_given and len(accel_given) != len(ACCEL_ROLES):
        missing = [role for role in ACCEL_ROLES if role not in columns]
        raise LogError(f"{file}: accelerometer columns need all four of "
                       f"{', '.join(ACCEL_ROLES)}; missing {', '.join(missing)}")
    unread = 0
    if accel_given:
        accel = np.column_stack([columns[role] for role in ACCEL_ROLES])
        # All four exactly zero: the sensors were not read yet (README of the logs).
        keep = ~np.all(accel == 0.0, axis=1)
        unread = int(np.count_nonzero(~keep))
        columns = {role: values[keep] for role, values in columns.items()}
        t = columns["time"]
        signals = {k: columns[k] for k in (*signals, *ACCEL_ROLES)}
    _check(file, t, signals)
    return Log(
        file=file,
        t=t.copy(),
        current=columns["current"].copy(),
        wheel=columns["wheel"].copy(),
        theta=columns["pendulum"].copy(),
        reference=columns["reference"].copy() if "reference" in columns else None,
        accel=np.column_stack([columns[r] for r in ACCEL_ROLES]) if accel_given else None,
        unread_rows=unread,
    )


def _read_table(file: str, text: str, known: Iterable[str] = ()) -> tuple[list[str], np.ndarray]:
    """Header names and a float table from CSV text; LogError for anything not numeric.

    The messages say where (line, column) and what was expected, never the text found
    there: the file may be anything the user (or a page's visitor) named. A column is
    named only when its header is one of ``known`` (what the user typed, or the authors'
    header), since a header is the file's first line.
    """
    shown = {name.lower() for name in known}
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise LogError(f"{file}: empty file") from None
    except csv.Error as exc:
        raise LogError(f"{file}: line 1: not CSV ({_csv_problem(exc)})") from None
    header = [h.strip() for h in header]
    width = len(header)
    body = text.split("\n", 1)[1] if "\n" in text else ""
    table = _fast_table(body, width)
    if table is not None:
        return header, table
    rows: list[list[float]] = []
    try:
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != width:
                raise LogError(f"{file}: line {line_no}: {len(row)} fields, the header has "
                               f"{width}")
            values = []
            for column, cell in enumerate(row):
                try:
                    values.append(float(cell))
                except ValueError:
                    label = header[column]
                    named = f" ({label})" if label.lower() in shown else ""
                    raise LogError(f"{file}: line {line_no}: column {column + 1} of {width}"
                                   f"{named}: expected a number") from None
            rows.append(values)
    except csv.Error as exc:
        raise LogError(f"{file}: line {reader.line_num}: not CSV ({_csv_problem(exc)})") from None
    return header, np.array(rows, dtype=float).reshape(len(rows), width)


def _csv_problem(exc: csv.Error) -> str:
    """The csv module's complaint without the text it quotes (a field limit names a size)."""
    message = str(exc)
    return message.split("(")[0].strip() if "field larger" in message else "malformed"


def _fast_table(body: str, width: int) -> np.ndarray | None:
    """The rows of ``body`` parsed by numpy's C reader (a few times faster and leaner than
    csv + float), or None when a row is not ``width`` plain numbers (then the slow path
    finds and words the first bad one)."""
    if not body.strip():
        return np.zeros((0, width))
    try:
        table = np.loadtxt(io.StringIO(body), delimiter=",", dtype=float, ndmin=2,
                           comments=None, quotechar='"')
    except ValueError:
        return None
    return table if table.shape[1] == width else None


def _column_index(file: str, header: list[str], name: str, role: str) -> int:
    if name in header:
        return header.index(name)
    # isdecimal, not isdigit: '²' is a digit to Python but no number int() reads.
    if name.isascii() and name.isdecimal():
        if int(name) < len(header):
            return int(name)
        raise LogError(f"{file}: --columns {role}: column index {name} is beyond the "
                       f"{len(header)} columns (0-based)")
    raise LogError(f"{file}: no column {name!r} for {role} in the header's {len(header)} "
                   "columns (give the header text or a 0-based index)")


def read_csv(path: str | Path, columns: dict[str, tuple[str, float]] | None = None) -> Log:
    """A CSV log: the authors' five columns (recognised by the header) or a ``columns`` mapping.

    Read by :func:`rwp_twin.checks.read_user_file` within :data:`MAX_LOG_BYTES`.
    """
    file = str(path)
    raw = checks.read_user_file(path, LogError, "log", MAX_LOG_BYTES)
    try:
        text = raw.decode("utf-8-sig")  # a spreadsheet's BOM is no header
    except UnicodeDecodeError as exc:
        raise LogError(f"{file}: not UTF-8 text (byte {exc.start} of {len(raw)}); "
                       "a CSV log is UTF-8 or ASCII") from None
    typed = [name for name, _ in columns.values()] if columns else []
    text, layout = _name_columns(text)
    header, table = _read_table(file, text, [*AUTHORS_HEADER, *typed])
    if columns is None and layout == "free-swing":
        # The authors' free swings: µs stamps from an arbitrary origin, no current, no wheel.
        t = (table[:, 0] - table[0, 0]) * UNITS["us"] if len(table) else table[:, 0]
        zeros = np.zeros(len(table))
        data = {"time": t, "current": zeros, "wheel": zeros, "pendulum": table[:, 1],
                **{role: table[:, 2 + i] for i, role in enumerate(ACCEL_ROLES)}}
        return replace(_build(file, data), declared_kind="free-swing", experiment="free-swing")
    if columns is None:
        if layout == "authors-accel":
            columns = {role: (str(i), 1.0) for i, role in enumerate(
                ("time", "reference", "current", "wheel", "pendulum", *ACCEL_ROLES))}
        elif tuple(h.lower() for h in header) != tuple(h.lower() for h in AUTHORS_HEADER):
            raise LogError(f"{file}: unknown CSV layout (a header of {len(header)} columns that "
                           f"is not the authors' {','.join(AUTHORS_HEADER)}); "
                           "give --columns time=...,current=...,wheel=...,pendulum=...")
        else:
            columns = {role: (str(i), 1.0) for i, role in
                       enumerate(("time", "reference", "current", "wheel", "pendulum"))}
    data = {role: table[:, _column_index(file, header, name, role)] * factor
            for role, (name, factor) in columns.items()}
    return _build(file, data)


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _name_columns(text: str) -> tuple[str, str]:
    """``text`` with a header line that names every column, and its layout.

    Layouts: ``"authors-accel"`` (the authors' five names over nine columns: four
    accelerometer columns appended), ``"free-swing"`` (the authors' headerless six
    columns), ``"headerless"`` (any other file whose first line is all numbers: the
    columns are named by their 0-based indices), ``"named"`` (left as it is).
    """
    first, newline, rest = text.partition("\n")
    cells = [c.strip() for c in first.rstrip("\r").split(",")]
    if cells and all(cells) and all(_is_number(c) for c in cells):
        names = FREE_SWING_NAMES if len(cells) == len(FREE_SWING_NAMES) else \
            [str(i) for i in range(len(cells))]
        layout = "free-swing" if len(cells) == len(FREE_SWING_NAMES) else "headerless"
        return ",".join(names) + "\n" + text, layout
    if tuple(c.lower() for c in cells) == tuple(h.lower() for h in AUTHORS_HEADER):
        second = rest.partition("\n")[0]
        if second.count(",") + 1 == len(AUTHORS_HEADER) + len(AUTHORS_ACCEL_NAMES):
            return ",".join([*AUTHORS_HEADER, *AUTHORS_ACCEL_NAMES]) + newline + rest, \
                "authors-accel"
    return text, "named"


def read_recording(path: str | Path) -> Log:
    """A recording directory of ``rwp-twin run --record`` (docs/runtime.md)."""
    from rwp_twin.runtime.recorder import load_recording

    file = str(path)
    try:
        rec = load_recording(path)
    except UserError as exc:
        raise LogError(str(exc)) from None
    missing = [c for c in ("t", "theta_measured", "wheel_angle_measured", "current_command")
               if c not in rec.telemetry]
    if missing:
        raise LogError(f"{file}: recording has no column {missing[0]}")
    measured = rec["current_measured"] if "current_measured" in rec.telemetry else None
    command = rec["current_command"]
    # A backend that cannot report its current (NaN) leaves the command as the best input.
    current = command if measured is None or np.isnan(measured).all() else measured
    log = _build(file, {
        "time": rec["t"],
        "current": current,
        "wheel": rec["wheel_angle_measured"],
        "pendulum": rec["theta_measured"],
        "reference": command,
    })
    experiment = (rec.meta.get("config") or {}).get("experiment")
    if not isinstance(experiment, dict):
        return log
    # An experiment knows whether the pendulum was clamped; a free pendulum that an aborted
    # experiment barely moved would otherwise be taken for a clamped one.
    declared = "clamped" if experiment.get("clamped") else "free-swing"
    kind = experiment.get("kind")
    return replace(log, declared_kind=declared, experiment=kind if isinstance(kind, str) else None)


def read_log(path: str | Path, columns: dict[str, tuple[str, float]] | None = None) -> Log:
    """One log from a file or recording directory (a directory with ``meta.json``)."""
    p = Path(path)
    if p.is_dir():
        if not (p / "meta.json").exists():
            raise LogError(f"{path}: a directory but not a recording (no meta.json)")
        return read_recording(path)
    if p.name == "meta.json" or p.name == "telemetry.csv":
        # A file inside a recording: read the recording it belongs to.
        return read_recording(p.parent)
    return read_csv(path, columns)


def expand_paths(paths: Iterable[str]) -> list[str]:
    """Files and recordings named by ``paths``: a plain directory stands for its logs.

    A directory that is a recording stays one entry; any other directory gives
    its ``*.csv`` files and recording subdirectories, sorted by name.
    """
    out: list[str] = []
    for given in paths:
        p = Path(given)
        if p.is_dir() and not (p / "meta.json").exists():
            entries = sorted(
                str(child) for child in p.iterdir()
                if (child.is_file() and child.suffix == ".csv")
                or (child.is_dir() and (child / "meta.json").exists())
            )
            if not entries:
                raise LogError(f"{given}: directory holds no logs (*.csv or recordings)")
            out.extend(entries)
        else:
            out.append(given)
    return out


def read_logs(paths: Iterable[str], columns: dict[str, tuple[str, float]] | None = None,
              ) -> list[Log]:
    """Every log named by ``paths`` (see :func:`expand_paths`)."""
    return [read_log(p, columns) for p in expand_paths(paths)]


def split_at_gaps(log: Log) -> tuple[list[Log], list[str]]:
    """``log`` cut at every interval longer than :data:`GAP_FACTOR` median steps, and one
    warning line per cut saying where it is (sample index and time)."""
    steps = np.diff(log.t)
    median = float(np.median(steps))
    gaps = np.flatnonzero(steps > GAP_FACTOR * median)
    if not gaps.size:
        return [log], []
    warnings = [
        f"{log.file}: a gap of {steps[i]:.6g} s ({steps[i] / median:.3g} median steps) after "
        f"sample {i} (t = {log.t[i]:.6g} s, next {log.t[i + 1]:.6g} s); the log is cut there"
        for i in gaps[:5]
    ]
    if gaps.size > 5:
        warnings.append(f"{log.file}: {gaps.size - 5} more gaps like these; cut at each")
    bounds = [0, *(int(i) + 1 for i in gaps), len(log.t)]
    pieces = [_piece(log, lo, hi) for lo, hi in itertools.pairwise(bounds)]
    return pieces, warnings


def _piece(log: Log, lo: int, hi: int) -> Log:
    part = slice(lo, hi)
    return replace(log, t=log.t[part], current=log.current[part], wheel=log.wheel[part],
                   theta=log.theta[part],
                   reference=None if log.reference is None else log.reference[part],
                   accel=None if log.accel is None else log.accel[part])


def _long_enough(log: Log) -> bool:
    return len(log.t) >= MIN_SAMPLES and log.duration >= MIN_DURATION


def usable_pieces(logs: Iterable[Log]) -> tuple[list[Log], list[str]]:
    """The logs cut at gaps (:func:`split_at_gaps`), pieces too short to use dropped, and the
    warning lines to show (gaps, dropped pieces, doubtful kinds and time units).

    LogError naming the file when a log has no piece of :data:`MIN_SAMPLES` samples over
    :data:`MIN_DURATION` seconds.
    """
    out: list[Log] = []
    warnings: list[str] = []
    for log in logs:
        pieces, notes = split_at_gaps(log)
        kept = [p for p in pieces if _long_enough(p)]
        if not kept:
            longest = max(pieces, key=lambda p: len(p.t))
            where = " between its gaps" if len(pieces) > 1 else ""
            raise LogError(f"{log.file}: {len(longest.t)} samples over {longest.duration:.3g} s"
                           f"{where}; a fit or estimate needs at least {MIN_SAMPLES} samples "
                           f"over {MIN_DURATION:g} s")
        warnings += notes
        dropped = sum(len(p.t) for p in pieces if not _long_enough(p))
        if dropped:
            warnings.append(f"{log.file}: {dropped} sample(s) in pieces shorter than "
                            f"{MIN_SAMPLES} samples or {MIN_DURATION:g} s are left out")
        for piece in kept:
            note = piece.kind_warning()
            if note is not None and note not in warnings:
                warnings.append(note)
        hint = time_unit_hint(log)
        if hint is not None:
            warnings.append(hint)
        out += kept
    return out, warnings


SLOW_STEP = 0.05
"""A median sample step above this [s] (slower than 20 Hz) is no rig log in seconds: the
authors' logs step 0.3–2 ms, so it is most likely a time column in milliseconds."""


def time_unit_hint(log: Log) -> str | None:
    """A line suggesting the time unit when the median step is implausible, else None."""
    step = log.median_step
    if step > SLOW_STEP:
        return (f"{log.file}: the median time step is {step:.6g} s (slower than "
                f"{1 / SLOW_STEP:g} Hz): if the time column is in milliseconds, map it as "
                "--columns time=NAME:ms")
    return None
