"""The Replay tab's estimator: any estimator run over a log's measurements and current.

On the recording loaded in the replay, or on any log typed (the authors' CSV, a
mapped CSV is for the CLI), the chosen estimator is stepped sample by sample
with the measured angles, the current and the measured time steps
(:func:`rwp_twin.identify.offline.run_estimator`, what ``rwp-twin estimate``
runs), and its θ̇ and θ̇_r estimates are drawn against the smoothed centred
finite differences (:func:`rwp_twin.identify.offline.compare`). Its model part
uses the parameters the twin runs now (identified ones after the Identify
folder's *Use for the twin*). Every gain change is checked at once (an
unstable differentiator is refused with the estimator's reason and the input
reverted) and re-runs the estimator in a worker process
(:mod:`rwp_twin.dashboard.worker`: nothing heavy runs beside the serve
process's E-STOP), driven by a thread of its own; a change arriving while it
runs kills that run and starts one with the newest gains.
"""

from __future__ import annotations

import inspect
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from rwp_twin.dashboard.axes import PADDING_PX, layout_for, time_axis_from_zero
from rwp_twin.dashboard.identify_panel import SHIPPED_LOGS
from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.telemetry import decimation_indices
from rwp_twin.dashboard.worker import GIB, Budget, CancelledError, Worker
from rwp_twin.errors import UserError
from rwp_twin.estimators import ESTIMATOR_CLASSES, ESTIMATOR_NAMES, make_estimator
from rwp_twin.identify.logs import Log, read_log
from rwp_twin.params import Params

SETTLE = 1.0
"""Seconds left out of the RMS: rwp_twin.identify.offline.DEFAULT_SETTLE (repeated so that
importing the dashboard does not import scipy.signal; a test checks they agree)."""
SHIPPED_EXAMPLE = SHIPPED_LOGS / "chirp-b.csv"
"""A free-swing log of the authors' rig shipped with the repository (a checkout only)."""
REPLAY_ESTIMATORS = tuple(name for name in ESTIMATOR_NAMES if name != "true")
"""Estimators that run on measurements alone ("true" needs the simulated state)."""
TUNABLE_OPTIONS = {
    "alpha": "α",
    "gains": "k (k1, k2)",
    "wheel_alpha": "wheel α",
    "wheel_gains": "wheel k (k1, k2)",
    "bias_gain": "bias gain L",
    "observer_gains": "observer L (l1, l2, l3)",
    "poles": "poles",
    "cos_guard": "cos guard",
    "pendulum_cutoff_hz": "pendulum cut-off [Hz]",
    "wheel_cutoff_hz": "wheel cut-off [Hz]",
}
"""Estimator options offered as inputs, with their labels (numbers or 2/3-vectors)."""
MAX_POINTS = 600
"""Most samples sent per plotted series."""
RUN_BUDGET = Budget(seconds=300.0, memory=3 * GIB)
"""What reading a log and one estimator run over it may use (chirp-b: well under a second)."""


def option_defaults(name: str) -> dict[str, Any]:
    """The tunable options of estimator ``name`` and their defaults (from its constructor)."""
    signature = inspect.signature(ESTIMATOR_CLASSES[name].__init__)
    out: dict[str, Any] = {}
    for key, parameter in signature.parameters.items():
        if key in TUNABLE_OPTIONS and parameter.default is not inspect.Parameter.empty:
            default = parameter.default
            out[key] = tuple(float(v) for v in default) if isinstance(default, Sequence) \
                else float(default)
    return out


def estimate_log(log: Log, params: Params, name: str, options: dict[str, Any],
                 settle: float = SETTLE) -> dict[str, Any]:
    """Estimator ``name`` with ``options`` over ``log`` against the smoothed references.

    The keys of :func:`rwp_twin.identify.offline.compare` (series and RMS after
    ``settle`` seconds); UserError when the options make no valid estimator.
    """
    from rwp_twin.identify.offline import compare, run_estimator  # scipy.signal: see SETTLE

    dt = float(np.median(np.diff(log.t)))
    estimator = make_estimator(name, params, dt, **options)
    return compare(log, run_estimator(log, estimator), settle)


def read_and_estimate(path: str | None, log: Log | None, params: Params, name: str,
                      options: dict[str, Any]) -> tuple[Log, dict[str, Any]]:
    """The log (``log`` unless ``path`` names another, then read) and
    :func:`estimate_log` on it: one job of the replay estimator's worker process."""
    if log is None or (path is not None and log.file != path):
        if path is None:
            raise UserError("replay estimator: load a recording or type the path of a log")
        log = read_log(path)
    return log, estimate_log(log, params, name, options)


def _x_axis(end: float) -> dict[str, Any]:
    return time_axis_from_zero(end)  # round steps: 2.5 s steps read "0 2 5 8 10"


def _rms(value: float | None, unit: str) -> str:
    return "n/a" if value is None else f"{value:.4g} {unit}"


class ReplayEstimator:
    """The estimator section of the Replay tab (see the module docstring).

    ``params`` gives the parameters in force, ``loaded`` the path of the
    recording the replay shows (None when live).
    """

    def __init__(self, gui: viser.GuiApi, params: Callable[[], Params],
                 loaded: Callable[[], str | None]) -> None:
        self._gui, self._params, self._loaded = gui, params, loaded
        self._lock = threading.RLock()
        self.log: Log | None = None
        self.result: dict[str, Any] | None = None
        self.runs = 0
        """Estimator runs finished (tests wait on it)."""
        self._path: str | None = None
        """The log asked for last (read by the worker into :attr:`log`)."""
        self._wanted: tuple[str | None, str, dict[str, Any]] | None = None
        self._worker: threading.Thread | None = None
        self.process = Worker("replay estimator", RUN_BUDGET)
        """Where the runs happen (:meth:`close` ends it)."""
        self._options: dict[str, Any] = {}
        self._build()

    def _build(self) -> None:
        gui = self._gui
        self.heading = gui.add_markdown(
            "**Estimator on a log**: the loaded recording, or a log typed below "
            "(the authors' CSV or a recording); gains apply as you change them.")
        example = str(SHIPPED_EXAMPLE) if SHIPPED_EXAMPLE.is_file() else ""
        self.path = gui.add_text("log (empty: the loaded recording)", example)
        self.run_button = gui.add_button("Run estimator on log", icon=viser.Icon.PLAYER_PLAY)
        self.name = gui.add_dropdown("replay estimator", REPLAY_ESTIMATORS,
                                     initial_value="homd")
        self.inputs: dict[str, Any] = {}
        self.guard = Guard(StatusLine(gui), self._lock)
        for key, label in TUNABLE_OPTIONS.items():
            handle = self._input(key, label)
            self.inputs[key] = handle
            self.guard.bind(handle, lambda value, key=key: self.set_option(key, value))
        self.summary = gui.add_markdown("")
        self.theta_dot_plot = self._plot("replay θ̇: estimate vs smoothed reference [rad/s]")
        self.wheel_plot = self._plot("replay θ̇r: estimate vs smoothed reference [rad/s]")
        self.guard.bind_button(self.run_button, self.load_and_run)
        self.guard.bind(self.name, self.set_estimator)
        self._show_options(self.name.value, option_defaults(self.name.value))

    def _input(self, key: str, label: str) -> Any:
        sample = next((option_defaults(n)[key] for n in REPLAY_ESTIMATORS
                       if key in option_defaults(n)), 0.0)
        if isinstance(sample, tuple) and len(sample) == 2:
            return self._gui.add_vector2(label, sample, step=0.1, visible=False)
        if isinstance(sample, tuple):
            return self._gui.add_vector3(label, sample, step=1.0, visible=False)
        return self._gui.add_number(label, sample, step=0.001, visible=False)

    def _plot(self, title: str) -> viser.GuiUplotHandle:
        empty = np.zeros(2)
        return self._gui.add_uplot(
            data=(np.array([0.0, 1.0]), empty, empty),
            series=({"label": "t [s]"},
                    {"label": "smoothed finite difference", "stroke": "#7f7f7f", "width": 1.5},
                    {"label": "estimate", "stroke": "#2ca02c", "width": 1.5}),
            title=title, scales={"x": {"time": False}}, legend={"live": False},
            aspect=2.0, padding=PADDING_PX, visible=False)

    # --- inputs -----------------------------------------------------------------------------

    @property
    def options(self) -> dict[str, Any]:
        """The options in force for the chosen estimator."""
        return dict(self._options)

    def _show_options(self, name: str, options: dict[str, Any]) -> None:
        self._options = dict(options)
        for key, handle in self.inputs.items():
            handle.visible = key in options
            if key in options:
                self.guard.set(handle, options[key])

    def _check(self, name: str, options: dict[str, Any]) -> None:
        """Build the estimator once so that bad gains are refused with its own reason."""
        dt = 1e-3 if self.log is None else float(np.median(np.diff(self.log.t)))
        make_estimator(name, self._params(), dt, **options)

    def set_option(self, key: str, value: Any) -> str:
        """Change one gain; refused (UserError) when it makes no valid estimator."""
        if key not in self._options:
            raise UserError(f"{self.name.value}: has no option {key!r}")
        value = tuple(float(v) for v in value) if isinstance(value, (tuple, list)) \
            else float(value)
        options = {**self._options, key: value}
        self._check(self.name.value, options)
        self._options = options
        return f"{TUNABLE_OPTIONS[key]} = {value}: " + self._rerun()

    def set_estimator(self, name: Any) -> str:
        """Switch estimator (its default gains come with it)."""
        if name not in REPLAY_ESTIMATORS:
            raise UserError(f"replay estimator: {name!r} is not one of "
                            f"{', '.join(REPLAY_ESTIMATORS)}")
        options = option_defaults(name)
        self._check(name, options)
        self._show_options(name, options)
        return f"{name}: " + self._rerun()

    # --- running ----------------------------------------------------------------------------

    def load_and_run(self) -> str:
        """Read the log (typed, else the loaded recording) on the worker and run on it.

        The read happens on the worker thread, never on viser's pool of callback
        threads: a hung network path must not hold the inputs of every browser."""
        path = self.path.value.strip() or self._loaded()
        if not path:
            raise UserError("replay estimator: load a recording or type the path of a log")
        p = Path(path)
        if p.exists() and not (p.is_file() or p.is_dir()):
            raise UserError(f"replay estimator: {path}: not a regular file (a FIFO?)")
        self._queue(path)
        return f"reading {p.name}…"

    def _rerun(self) -> str:
        """Queue a run with the gains in force; the worker takes the newest request."""
        if self.log is None and self._path is None:
            return "run it on a log to see it"
        self._queue(None)
        return "re-running…"

    def _queue(self, path: str | None) -> None:
        with self._lock:
            if path is not None:
                self._path = path
            self._wanted = (self._path, self.name.value, dict(self._options))
            if self.process.busy:
                self.process.supersede()  # the run in progress is of gains no longer wanted
            if self._worker is None or not self._worker.is_alive():
                self._worker = threading.Thread(target=self._work, daemon=True,
                                                name="replay-estimator")
                self._worker.start()

    def _work(self) -> None:
        while True:
            with self._lock:
                wanted, self._wanted = self._wanted, None
                if wanted is None:
                    self._worker = None
                    return
            path, name, options = wanted
            try:
                log, result = self.process.run(read_and_estimate, path, self.log,
                                               self._params(), name, options)
                self.log = log
            except CancelledError:
                continue  # a newer request is queued, or the page closed
            except UserError as exc:
                self.guard.status.reject(str(exc))
                continue
            except Exception as exc:  # a bug must not vanish with the thread
                self.guard.status.reject(f"replay estimator: failed ({type(exc).__name__}: "
                                         f"{exc})")
                continue
            self._draw(result, name)
            with self._lock:
                self.result = result
                self.runs += 1
            self.guard.status.accepted(f"{name} on {Path(log.file).name} ({len(log.t)} samples, "
                                       f"{log.kind})")

    def cancel(self) -> bool:
        """Kill the run in progress (the page closed); True if one ran."""
        with self._lock:
            self._wanted = None
        return self.process.cancel()

    def close(self) -> None:
        """End the worker process (the dashboard stops or rebuilds)."""
        with self._lock:
            self._wanted = None
        self.process.close()

    def _draw(self, result: dict[str, Any], name: str) -> None:
        t = result["t"] - result["t"][0]
        keep = decimation_indices(np.arange(len(t)), MAX_POINTS)
        x = t[keep]
        for plot, ref, est in ((self.theta_dot_plot, "theta_dot_reference", "theta_dot_hat"),
                               (self.wheel_plot, "wheel_speed_reference", "wheel_speed_hat")):
            r = result[ref][keep]
            e = np.nan_to_num(result[est][keep], nan=0.0, posinf=0.0, neginf=0.0)
            both = np.concatenate([r, e])
            layout = layout_for(float(both.min()), float(both.max()), 0.02)
            plot.scales = {"x": {"time": False, "range": (0.0, float(x[-1]))},
                           "y": {"auto": False, "range": (layout.low, layout.high)}}
            plot.axes = (_x_axis(float(x[-1])), layout.axis(scale="y"))
            plot.data = (x, r, e)
            plot.visible = True
        bias = result["bias_final"]
        self.summary.content = (
            f"{name} on {Path(result['file']).name} ({result['kind']}), after "
            f"{SETTLE:g} s: θ̇ RMS **{_rms(result['theta_dot_rms'], 'rad/s')}**, "
            f"θ̇r RMS **{_rms(result['wheel_speed_rms'], 'rad/s')}**, θ RMS "
            f"{_rms(result['theta_rms'], 'rad')}, final d̂ "
            f"{'n/a' if bias is None else f'{bias:.3g} rad'}")
