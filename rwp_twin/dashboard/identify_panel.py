"""The Identify folder: fit the model to measured logs, look at the fit, make it the twin.

The user picks logs (the shipped authors' logs, the project's recordings
directory, or any paths typed, ``;``-separated), *Fit* runs the same fit as
``rwp-twin identify`` (:func:`rwp_twin.identify.fit.fit`) in a worker process
(:mod:`rwp_twin.dashboard.worker`), never in the serve process, whose E-STOP
the fit's compiled simulator would otherwise hold up, nor in the loop. A new
*Fit* or *Cancel fit* kills a fit in progress; a fit
has a time and a memory budget. The folder
shows the constants with their standard errors ("not identifiable" where the
fit says so) and measured against predicted θ and wheel angle per file. With
*cross-validate* ticked, the worker also runs ``identify --cross-validate``'s
leave-one-log-out refits (:func:`rwp_twin.identify.crossval.cross_validate`) and
the folder shows the same table (one refit per log: the fit takes that many times
longer).
*Use for the twin* restarts the simulated loop on the identified parameter set
(:func:`rwp_twin.identify.physical.params_of`) with the Coulomb friction and
current lag the file format cannot hold as plant options: the same path as the
Plant folder's preset change, so the loop rebuilds the plant, the LQR and the
estimators' model parts from them.

What was fitted survives the dashboard's rebuild after a loop restart: it is
kept in an :class:`IdentifyState` the dashboard owns, and each rebuilt folder
shows it.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from rwp_twin.dashboard.axes import PADDING_PX, layout_for, time_axis_from_zero
from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.session import Session
from rwp_twin.dashboard.telemetry import decimation_indices
from rwp_twin.dashboard.worker import GIB, Budget, CancelledError, Worker
from rwp_twin.errors import UserError
from rwp_twin.identify.logs import expand_paths, read_logs
from rwp_twin.identify.model import LUMPED_NAMES, LUMPED_UNITS, Lumped
from rwp_twin.identify.physical import coulomb_torques, lumped_of, params_of
from rwp_twin.params import PRESETS, Params, preset

if TYPE_CHECKING:
    from rwp_twin.identify.fit import FitResult

SHIPPED_LOGS = Path(__file__).resolve().parents[2] / "tests" / "data" / "rig-2018"
"""The authors' logs shipped with the repository (a checkout; absent from a wheel)."""
TWIN_BASE = "the twin's parameters"
"""Base-parameters choice: the parameters the loop runs now."""
MAX_POINTS = 600
"""Most samples sent per plotted series."""
FIT_BUDGET = Budget(seconds=600.0, memory=3 * GIB)
"""What one fit may use: the five shipped logs (96 000 rows) fit in about 12 s on a loaded
2-core machine; 3 GiB of address space holds a fit of them (about 0.65 GB) several times."""
CYCLE_BUDGET = Budget(seconds=600.0, memory=3 * GIB)
"""What the limit-cycle check after *Use for the twin* may use: five 20 s closed-loop runs
took 163 s, compiling included, on a 2-core machine at load 13 (dashboard/limit_cycle.py)."""

UseParams = Callable[[Params, dict[str, float], str], str]
"""Restart the simulated loop on (parameters, plant options, what they are); a report."""


@dataclass(frozen=True)
class FileFit:
    """Measured against predicted traces of one fitted log."""

    file: str
    kind: str
    t: np.ndarray
    """Time since the log's first sample [s]."""
    theta: np.ndarray
    """Measured θ [rad]."""
    theta_predicted: np.ndarray
    wheel: np.ndarray
    """Measured wheel angle relative to its start [rad]."""
    wheel_predicted: np.ndarray
    theta_rms: float
    wheel_rms: float


@dataclass(frozen=True)
class Identified:
    """One dashboard fit: the constants, the parameter set written, traces per file."""

    result: FitResult
    params: Params
    coulomb: tuple[float, float]
    """(pivot, bearing) Coulomb friction torques [N·m]."""
    files: tuple[FileFit, ...]
    sources: tuple[str, ...]
    cross_validation: tuple[dict[str, Any], ...] = ()
    """Rows of :func:`rwp_twin.identify.crossval.cross_validate`, when asked for."""

    @property
    def lumped(self) -> Lumped:
        """The fitted lumped constants."""
        return self.result.lumped

    def plant_options(self) -> dict[str, float]:
        """What the parameter file cannot hold, as options of the simulated plant."""
        options = {"coulomb_pendulum": self.coulomb[0], "coulomb_wheel": self.coulomb[1]}
        if self.result.current_lag is not None:
            options["current_lag"] = self.result.current_lag
        return options

    def uncertain_params(self) -> Params | None:
        """``params`` with the fit's [uncertainty] table (None without a free constant)."""
        from rwp_twin.identify.uncertainty import uncertainty_of

        table = uncertainty_of(self.result)
        return None if table is None else dataclasses.replace(self.params, uncertainty=table)

    def label(self) -> str:
        """What the twin runs once these are used, for status lines."""
        return f"identified from {len(self.sources)} log(s)"


def split_paths(text: str) -> list[str]:
    """The ``;``-separated paths typed (blank entries dropped)."""
    return [part.strip() for part in text.split(";") if part.strip()]


def _check_readable(paths: list[str]) -> list[str]:
    """The logs ``paths`` stand for; FIFOs and devices are refused without being opened
    (reading one would block the fit's thread for good)."""
    out = []
    for path in expand_paths(paths):
        p = Path(path)
        if not p.exists():
            raise UserError(f"identify: {path}: no such file or directory")
        if not (p.is_file() or p.is_dir()):
            raise UserError(f"identify: {path}: not a regular file (a FIFO or a device?)")
        out.append(path)
    return out


def identify_logs(paths: list[str], base: Params, cross_validate: bool = False) -> Identified:
    """Fit the logs at ``paths`` jointly from ``base`` (as ``rwp-twin identify`` does), and
    with ``cross_validate`` refit without each log and predict it (``--cross-validate``).

    ``base`` supplies the prior of what the logs do not determine and the weighed
    masses the written parameter set keeps. UserError when a log cannot serve or
    the constants describe no rig.
    """
    # Here, not at import: scipy.signal takes seconds to import on a loaded machine, and
    # every `rwp-twin` start builds the parser that imports the dashboard (bench dashboard).
    from rwp_twin.identify.fit import fit
    from rwp_twin.identify.validate import predict

    if not paths:
        raise UserError("identify: choose logs or type their paths")
    logs = read_logs(_check_readable(paths))
    result = fit(logs, lumped_of(base))
    params = params_of(result.lumped, base)
    coulomb = coulomb_torques(result.lumped, params.motor.torque_constant)
    files = []
    for log in logs:
        row = predict(log, result.lumped)
        files.append(FileFit(log.file, log.kind, log.t - log.t[0], log.theta, row["theta"],
                             log.wheel - log.wheel[0], row["wheel_angle"],
                             row["theta_rms"], row["wheel_rms"]))
    rows: tuple[dict[str, Any], ...] = ()
    if cross_validate:
        from rwp_twin.identify.crossval import cross_validate as run_folds

        rows = tuple(run_folds(logs, lumped_of(base), full=result.lumped))
    return Identified(result, params, coulomb, tuple(files), tuple(log.file for log in logs),
                      rows)


def _fmt(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.5g}".replace("-", "−")


def constants_markdown(found: Identified, base: Params) -> str:
    """The constants with standard errors, notes, and the base's values, as a markdown table."""
    result = found.result
    prior = lumped_of(base).as_dict()
    rows = ["| constant | fitted ± s.e. | unit | base |", "|---|---|---|---|"]
    for name in LUMPED_NAMES:
        value, error = getattr(result.lumped, name), result.stderr.get(name)
        if name in result.not_identifiable:
            shown = f"{_fmt(value)} (**not identifiable**)"
        elif name in result.fixed:
            shown = f"{_fmt(value)} (fixed)"
        else:
            shown = _fmt(value) + (f" ± {error:.2g}" if error is not None else "")
            if name in result.at_bound:
                shown += " (at its bound)"
        rows.append(f"| {name} | {shown} | {LUMPED_UNITS[name]} | {_fmt(prior.get(name))} |")
    if result.current_lag is not None:
        lag_error = result.current_lag_stderr
        rows.append(f"| current lag | {_fmt(result.current_lag * 1e3)}"
                    + (f" ± {lag_error * 1e3:.2g}" if lag_error is not None else "")
                    + " | ms | — |")
    p = found.params
    fits = "  \n".join(f"{Path(f.file).name} ({f.kind}): θ RMS {f.theta_rms:.4f} rad, wheel "
                       f"RMS {f.wheel_rms:.3f} rad" for f in found.files)
    return ("\n".join(rows) + f"\n\nJ = {p.J:.5g} kg·m², J_r = {p.rotor_inertia:.5g} kg·m², "
            f"ml = {p.ml:.5g} kg·m (k = {p.motor.torque_constant:g} N·m/A); Coulomb torques "
            f"pivot {found.coulomb[0]:.3g} N·m, bearing {found.coulomb[1]:.3g} N·m.  \n"
            f"Open-loop fit: {fits}"
            + (f"\n\n{cross_validation_markdown(found.cross_validation)}"
               if found.cross_validation else ""))


def cross_validation_markdown(rows: tuple[dict[str, Any], ...]) -> str:
    """The rows of ``identify --cross-validate`` as a markdown table ('' without rows)."""
    if not rows:
        return ""
    lines = ["**Cross-validation** (each log held out, the rest refitted, the log predicted "
             "open loop):", "",
             "| held out | kind | status | θ RMS [rad] | wheel RMS [rad] | a1 | b1 | b2 |",
             "|---|---|---|---|---|---|---|---|"]
    notes = []
    for row in rows:
        lumped = row["lumped"] or {}
        theta = "—" if row["theta_rms"] is None else f"{row['theta_rms']:.4f}"
        wheel = "—" if row["wheel_rms"] is None else f"{row['wheel_rms']:.3f}"
        lines.append(f"| {Path(row['held_out']).name} | {row['kind']} | {row['status']} | "
                     f"{theta} | {wheel} | {_fmt(lumped.get('a1'))} | {_fmt(lumped.get('b1'))}"
                     f" | {_fmt(lumped.get('b2'))} |")
        if row["reason"]:
            notes.append(f"{Path(row['held_out']).name}: {row['reason']}")
    return "\n".join(lines) + ("\n\n" + "  \n".join(notes) if notes else "")


def twin_line(params: Params, identified: Identified | None) -> str:
    """The model the twin runs now: a1, b1, b2 and where they come from."""
    source = "identified" if identified is not None and identified.params == params else \
        "its start parameters"
    return (f"The twin runs a1 = {_fmt(params.a1)} 1/s², b1 = {_fmt(params.b1)} rad/(s²·A), "
            f"b2 = {_fmt(params.b2)} rad/(s²·A) ({source}).")


@dataclass
class IdentifyState:
    """What the Identify folder found and used; outlives the folder's rebuilds."""

    found: Identified | None = None
    """The last successful fit."""
    base: Params | None = None
    """The base parameters of that fit."""
    used: Identified | None = None
    """The fit the twin was last restarted on."""
    running: bool = False
    generation: int = 0
    """Serial number of the newest fit asked for (an older one's outcome is dropped)."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    worker: Worker = field(default_factory=lambda: Worker("identify", FIT_BUDGET))
    """The process fits run in (kept across the folder's rebuilds)."""
    panel: IdentifyPanel | None = None
    """The folder shown now (the dashboard rebuilds it after a loop restart)."""
    carried: str = ""
    """What *Use for the twin* kept of the user's edits and what it discarded."""
    verdict: str = ""
    """Whether the twin settles or sits in a limit cycle, why, and the cures
    (dashboard/limit_cycle.py; '' before a *Use for the twin*)."""
    cycle_worker: Worker = field(default_factory=lambda: Worker("limit-cycle check",
                                                                CYCLE_BUDGET))
    """The process the limit-cycle check runs in."""
    cycle_generation: int = 0
    """Serial number of the newest limit-cycle check (an older one's verdict is dropped)."""


def default_choices(recordings: Callable[[], list[str]] | None) -> tuple[str, ...]:
    """Offered log sets: the shipped authors' logs (all, then each), then the recordings."""
    found: list[str] = []
    if SHIPPED_LOGS.is_dir():
        found.append(str(SHIPPED_LOGS))
        found += sorted(str(p) for p in SHIPPED_LOGS.glob("*.csv"))
    if recordings is not None:
        found += recordings()
    return tuple(found) or ("(none found)",)


def _x_axis(end: float) -> dict[str, Any]:
    return time_axis_from_zero(end)  # round steps: 2.5 s steps read "0 2 5 8 10"


class IdentifyPanel:
    """The Identify folder (see the module docstring)."""

    def __init__(self, gui: viser.GuiApi, session: Session, state: IdentifyState,
                 recordings: Callable[[], list[str]] | None, use_params: UseParams | None,
                 lock: threading.RLock | None = None) -> None:
        self._gui, self._session, self._state = gui, session, state
        self._use_params = use_params
        # Open when rebuilt after a fit (the loop restart of Use for the twin rebuilds it).
        folder = gui.add_folder("Identify", expand_by_default=state.found is not None)
        with folder:
            self.twin = gui.add_markdown("")
            choices = default_choices(recordings)
            self.logs = gui.add_dropdown("logs", choices, initial_value=choices[0])
            self.paths = gui.add_text("or paths (;-separated)", "")
            names = (*PRESETS, TWIN_BASE)
            self.base = gui.add_dropdown("base (masses kept)", names,
                                         initial_value="rig" if "rig" in PRESETS else names[0])
            self.cross_validate = gui.add_checkbox("cross-validate (a refit per log)", False)
            self.fit_button = gui.add_button("Fit", icon=viser.Icon.CHART_DOTS)
            self.cancel_button = gui.add_button("Cancel fit", icon=viser.Icon.X,
                                                disabled=not state.running)
            self.use_button = gui.add_button("Use for the twin", icon=viser.Icon.CHECK,
                                             disabled=True)
            self.constants = gui.add_markdown("")
            self.file = gui.add_dropdown("show file", ("(fit first)",), visible=False)
            self.theta_plot = self._plot("θ measured vs predicted [rad]")
            self.wheel_plot = self._plot("wheel angle measured vs predicted [rad]")
            self.guard = Guard(StatusLine(gui, order=1000.0), lock)
        self.guard.bind_button(self.fit_button, self.start_fit)
        self.guard.bind_button(self.cancel_button, self.cancel_fit)
        self.guard.bind_button(self.use_button, self.use_for_twin)
        self.guard.bind(self.file, self._show_file)
        state.panel = self
        self.show()

    def _plot(self, title: str) -> viser.GuiUplotHandle:
        empty = np.zeros(2)
        return self._gui.add_uplot(
            data=(np.array([0.0, 1.0]), empty, empty),
            series=({"label": "t [s]"},
                    {"label": "measured", "stroke": "#ff7f0e", "width": 1.5},
                    {"label": "predicted", "stroke": "#1f77b4", "width": 1.5, "dash": [6, 4]}),
            title=title, scales={"x": {"time": False}}, legend={"live": False},
            aspect=2.0, padding=PADDING_PX, visible=False)

    # --- actions ----------------------------------------------------------------------------

    def _chosen_paths(self) -> list[str]:
        typed = split_paths(self.paths.value)
        if typed:
            return typed
        if self.logs.value == "(none found)":
            raise UserError("identify: no logs found; type the path of a log or a directory")
        return [self.logs.value]

    def _base(self) -> Params:
        name = self.base.value
        if name == TWIN_BASE:
            return self._session.link.params
        if name not in PRESETS:
            raise UserError(f"base: {name!r} is not one of {', '.join((*PRESETS, TWIN_BASE))}")
        return preset(name)

    def start_fit(self) -> str:
        """Fit the chosen logs in the worker process; the outcome appears in the folder.

        A fit still running is killed first: the newest request is the one wanted."""
        paths, base = self._chosen_paths(), self._base()
        folds = bool(self.cross_validate.value)
        state = self._state
        with state.lock:
            superseded = state.running
            state.generation += 1
            generation = state.generation
            state.running = True
        if superseded:
            state.worker.supersede()
        self.cancel_button.disabled = False
        threading.Thread(target=self._fit, args=(paths, base, generation, folds), daemon=True,
                         name="identify-fit").start()
        names = ", ".join(Path(p).name or p for p in paths)
        return f"fitting {names}…" + (" (the fit before it was cancelled)" if superseded else "")

    def cancel_fit(self) -> str:
        """Kill the fit in progress."""
        state = self._state
        with state.lock:
            if not state.running:
                raise UserError("cancel fit: no fit is running")
            state.generation += 1
            state.running = False
        state.worker.cancel()
        self.cancel_button.disabled = True
        return "identify: fit cancelled"

    def _fit(self, paths: list[str], base: Params, generation: int,
             cross_validate: bool = False) -> None:
        state = self._state
        try:
            found = state.worker.run(identify_logs, paths, base, cross_validate)
            with state.lock:
                if generation != state.generation:
                    return  # cancelled or superseded while its outcome came back
                state.found, state.base = found, base
            (state.panel or self).show()  # the folder may have been rebuilt meanwhile
            self._report(f"fitted {len(found.files)} log(s): a1 = {_fmt(found.lumped.a1)}, "
                         f"b1 = {_fmt(found.lumped.b1)}, b2 = {_fmt(found.lumped.b2)}")
        except CancelledError:
            return  # whoever cancelled it said so
        except UserError as exc:
            if generation == state.generation:
                self._report(str(exc), rejected=True)
        except Exception as exc:  # a bug must not vanish with the thread
            self._report(f"identify: failed ({type(exc).__name__}: {exc})", rejected=True)
        finally:
            # Only now: whoever waits for the fit to end finds the folder redrawn.
            with state.lock:
                if generation == state.generation:
                    state.running = False
                    (state.panel or self).cancel_button.disabled = True

    def _report(self, message: str, rejected: bool = False) -> None:
        status = (self._state.panel or self).guard.status
        if rejected:
            status.reject(message)
        else:
            status.accepted(message)

    def use_for_twin(self) -> str:
        """Restart the simulated loop on the identified parameters and plant options."""
        found = self._state.found
        if found is None:
            raise UserError("use for the twin: fit first")
        if self._use_params is None:
            raise UserError("use for the twin: this dashboard cannot restart the loop "
                            "(write the parameters with `rwp-twin identify --out` and serve them)")
        report = self._use_params(found.params, found.plant_options(), found.label())
        self._state.used = found
        return report

    def _show_file(self, name: Any) -> str:
        found = self._state.found
        if found is None:
            raise UserError("identify: fit first")
        match = [f for f in found.files if Path(f.file).name == name]
        if not match:
            raise UserError(f"show file: {name!r} was not fitted")
        self._draw(match[0])
        return f"showing {name}"

    # --- drawing ----------------------------------------------------------------------------

    def show(self) -> None:
        """Redraw from the state: the twin's model, the constants, the first file's traces."""
        state, params = self._state, self._session.params
        extra = [text for text in (state.carried and f"Use for the twin {state.carried}.",
                                   state.verdict) if text]
        self.twin.content = "\n\n".join([twin_line(params, state.used), *extra])
        found = state.found
        if found is None:
            self.constants.content = ("Fit the seed's current-input model (with friction) to "
                                      "measured logs, as `rwp-twin identify` does.")
            return
        assert state.base is not None
        self.constants.content = constants_markdown(found, state.base)
        names = tuple(Path(f.file).name for f in found.files)
        self.file.options = names
        self.guard.set(self.file, names[0])
        self.file.visible = True
        self.use_button.disabled = self._session.link.backend != "sim"
        self._draw(found.files[0])

    def _draw(self, item: FileFit) -> None:
        keep = decimation_indices(np.arange(len(item.t)), MAX_POINTS)
        x = item.t[keep]
        for plot, measured, predicted in ((self.theta_plot, item.theta, item.theta_predicted),
                                          (self.wheel_plot, item.wheel, item.wheel_predicted)):
            m, p = measured[keep], np.nan_to_num(predicted[keep], nan=0.0, posinf=0.0,
                                                 neginf=0.0)
            both = np.concatenate([m, p])
            layout = layout_for(float(both.min()), float(both.max()), 0.002)
            plot.scales = {"x": {"time": False, "range": (0.0, float(x[-1]))},
                           "y": {"auto": False, "range": (layout.low, layout.high)}}
            plot.axes = (_x_axis(float(x[-1])), layout.axis(scale="y"))
            plot.data = (x, m, p)
            plot.visible = True
