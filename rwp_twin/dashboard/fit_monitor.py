"""Live model-fit monitor: a shadow model that predicts the loop half a second ahead.

Every :data:`HORIZON` seconds of loop time a shadow copy of the lumped model
(:mod:`rwp_twin.identify.model`, the same compiled simulator as ``identify``)
is restarted from the loop's *estimated* state (θ̂, θ̇̂, θ̇̂_r and the measured
wheel angle) and simulated open loop over the next :data:`HORIZON` seconds with
the current that flowed: the driver's measured current where the backend has
one (the CAN rig), else the command the supervisor let through, held over each
tick as the loop holds it. The prediction is compared with the measured angle
corrected by the bias estimate at the restart, y − d̂(t0). A model that matches
the rig predicts within the estimator's noise, amplified by the upright
pendulum's instability (e^(√a1·0.5) ≈ 34 on the `rig` preset); a wrong model
drifts off within each segment.

It runs in the dashboard process on the telemetry windows the publisher
already reads at 30 Hz, never in the loop's tick, and unlike the dashboard's
other heavy work (:mod:`rwp_twin.dashboard.worker`) it stays there: one
segment (500 samples at 1 kHz, 1000 held intervals) took 0.7–1.2 ms of
compiled simulation on a loaded 2-core machine, with the rig preset or a model
identified from chirp-a and vise-constant-0.5a (one RK4 step per interval),
i.e. the interpreter lock is held for about a millisecond twice a second. What
a stiff model (a large Coulomb friction) would cost is bounded: a segment that
needs more than :data:`MAX_STEPS` RK4 steps is not predicted, and the tab says
why.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
import viser

from rwp_twin.dashboard.axes import PADDING_PX, layout_for, x_axis
from rwp_twin.dashboard.telemetry import TelemetryWindow, decimation_indices
from rwp_twin.identify import model
from rwp_twin.identify.model import Lumped

HORIZON = 0.5
"""Length of each prediction, and the restart period [s] (issue 9)."""
HISTORY = 10.0
"""Loop time over which predictions are kept, plotted and the running RMS is taken [s]."""
MAX_POINTS = 500
"""Most samples sent per plotted series."""
MAX_STEPS = 10_000
"""Most RK4 steps one segment may take in the serve process (about 10 ms under load: ten
sub-steps per held interval at 1 kHz, ten times what the identified rig needs)."""


class TooStiffError(ValueError):
    """The model needs more sub-steps than the live monitor may take."""


@dataclass(frozen=True)
class Segment:
    """One prediction: from the restart at ``t[0]`` over :data:`HORIZON` seconds."""

    t: np.ndarray
    """Loop times of the samples [s]."""
    measured: np.ndarray
    """Measured θ corrected by the bias estimate at the restart, y − d̂(t0) [rad]."""
    predicted: np.ndarray
    """θ of the shadow model [rad]."""

    @property
    def squared_error(self) -> float:
        """Sum of squared prediction errors [rad²] (the restart sample itself excluded)."""
        return float(np.sum((self.predicted[1:] - self.measured[1:]) ** 2))

    @property
    def rms(self) -> float:
        """RMS prediction error of θ over the segment [rad]."""
        return math.sqrt(self.squared_error / max(len(self.t) - 1, 1))


def _held(t: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times and currents that make the simulator's linear interpolation a zero-order hold.

    Each tick's command holds until the next tick: every time stamp after the
    first appears twice, the current jumping over the zero-length interval.
    """
    times = np.repeat(t, 2)[1:]
    held = np.repeat(current, 2)[:-1]
    return times, held


def predict_segment(lumped: Lumped, t: np.ndarray, current: np.ndarray, x0: np.ndarray,
                    hold: bool) -> np.ndarray:
    """θ [rad] at the times ``t`` [s] of the model started in state ``x0`` = (θ, θ̇, θ_r, θ̇_r).

    ``current`` [A] at each sample is held until the next when ``hold`` (a
    command), else taken as linear between samples (a measured current).
    """
    p = lumped.vector()
    if len(t) < 2:
        return np.array([x0[0]])
    times, amps = _held(t, current) if hold else (t, current)
    substeps = model.substeps_for(p, float(np.max(np.diff(times))))
    steps = substeps * (len(times) - 1)
    if steps > MAX_STEPS:
        raise TooStiffError(f"this model needs {steps} RK4 steps per {t[-1] - t[0]:.2g} s "
                            f"segment, more than the {MAX_STEPS} the live monitor takes")
    x = model.simulate(p, model.FREE, times, amps, x0.astype(float), substeps)
    return x[::2, 0] if hold else x[:, 0]


def segment_of(window: TelemetryWindow, lumped: Lumped, start: int, stop: int) -> Segment:
    """The prediction of samples ``start:stop`` of ``window``, restarted at ``start``."""
    part = window.slice(start, stop)
    bias = float(part.bias_hat[0])
    bias = bias if math.isfinite(bias) else 0.0
    measured = part.theta_measured - bias
    x0 = np.array([part.theta_hat[0], part.theta_dot_hat[0], part.wheel_angle_measured[0],
                   part.wheel_speed_hat[0]])
    if not np.all(np.isfinite(x0)):  # an estimator just reset: no state to start from
        x0[0] = measured[0]
        x0[1:] = np.nan_to_num(x0[1:])
        x0[2] = part.wheel_angle_measured[0]
    if part.current_measured is not None:
        predicted = predict_segment(lumped, part.t, part.current_measured, x0, hold=False)
    else:
        predicted = predict_segment(lumped, part.t, part.current_command, x0, hold=True)
    return Segment(part.t, measured, predicted)


class FitMonitor:
    """Restarts the shadow model every :data:`HORIZON` s of loop time; keeps :data:`HISTORY`.

    Thread-safe: the publisher feeds it, the GUI may replace its model.
    """

    def __init__(self, lumped: Lumped, horizon: float = HORIZON, history: float = HISTORY) -> None:
        self._lock = threading.Lock()
        self._lumped = lumped
        self.horizon = horizon
        self.history = history
        self.segments: deque[Segment] = deque()
        self._next_start: float | None = None
        self.paused = ""
        """Why the monitor predicts nothing ('' while it does): a model too stiff to run live."""

    @property
    def lumped(self) -> Lumped:
        """The model the shadow runs."""
        return self._lumped

    def set_model(self, lumped: Lumped) -> None:
        """Predict with ``lumped`` from the next restart on; earlier predictions are dropped."""
        with self._lock:
            self._lumped = lumped
            self.segments.clear()
            self._next_start = None
            self.paused = ""

    def update(self, window: TelemetryWindow) -> int:
        """Predict every segment ``window`` now holds completely; the number added."""
        with self._lock:
            t = window.t
            if len(t) < 2:
                return 0
            if self._next_start is None or self._next_start < t[0] or self._next_start > t[-1]:
                # First call, a restarted loop (time went back), or a gap longer than the window.
                self.segments.clear()
                self._next_start = float(t[0])
            added = 0
            while self._next_start + self.horizon <= t[-1]:
                start = int(np.searchsorted(t, self._next_start, side="left"))
                stop = int(np.searchsorted(t, self._next_start + self.horizon, side="right"))
                if stop - start >= 2 and not self.paused:
                    try:
                        self.segments.append(segment_of(window, self._lumped, start, stop))
                        added += 1
                    except TooStiffError as exc:
                        self.paused = str(exc)
                self._next_start += self.horizon
            while self.segments and self.segments[0].t[-1] < t[-1] - self.history:
                self.segments.popleft()
            return added

    def rms(self) -> float:
        """Running RMS of the θ prediction error over the kept segments [rad] (NaN: none)."""
        with self._lock:
            count = sum(len(s.t) - 1 for s in self.segments)
            if count == 0:
                return math.nan
            return math.sqrt(sum(s.squared_error for s in self.segments) / count)

    def baseline_rms(self) -> float:
        """RMS [rad] of what holding each segment's first reading would miss: the scale the
        prediction error is read against (NaN: none yet)."""
        with self._lock:
            count = sum(len(s.t) - 1 for s in self.segments)
            if count == 0:
                return math.nan
            held = sum(float(np.nansum((s.measured[1:] - s.measured[0]) ** 2))
                       for s in self.segments)
            return math.sqrt(held / count)

    def last_rms(self) -> float:
        """RMS of the newest segment [rad] (NaN: none yet)."""
        with self._lock:
            return self.segments[-1].rms if self.segments else math.nan

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, measured, predicted) of the kept segments, concatenated, oldest first."""
        with self._lock:
            if not self.segments:
                return np.zeros(0), np.zeros(0), np.zeros(0)
            return (np.concatenate([s.t for s in self.segments]),
                    np.concatenate([s.measured for s in self.segments]),
                    np.concatenate([s.predicted for s in self.segments]))


MATCHED_RMS = 0.0038
"""Prediction-error RMS [rad] of a model that matches the plant, `rig` preset, five resets
(the table in docs/dashboard.md, measured by tests/test_dashboard_fit_monitor.py)."""


def explained(rms: float, last: float, baseline: float, a1: float, horizon: float,
              history: float) -> str:
    """The monitor's figure with what it is measured against and how to read it (markdown).

    ``rms``/``last``/``baseline`` [rad]: the running and newest prediction-error RMS, and
    what holding each segment's first reading would miss; ``a1`` [1/s²]; ``horizon`` and
    ``history`` [s]."""
    growth = math.exp(math.sqrt(max(a1, 0.0)) * horizon)
    share = (f"; holding each segment's first reading would miss by "
             f"{1e3 * baseline:.3g} mrad, so the model's error is {rms / baseline:.0%} of that"
             if math.isfinite(baseline) and baseline > 0 else "")
    return (
        f"prediction-error RMS over the last {history:g} s: **{1e3 * rms:.3g} mrad** (newest "
        f"{horizon:g} s: {1e3 * last:.3g} mrad){share}.  \n"
        f"How to read it: each prediction starts from the *estimated* state, and the upright "
        f"pendulum's instability grows the estimate's small error ×{growth:.0f} "
        f"(e^(√a1·{horizon:g} s)) by the segment's end, so even a model that matches the plant "
        f"leaves a few mrad ({1e3 * MATCHED_RMS:.2g} mrad on the rig preset over five resets); a "
        "reset, kick or swing-up in the window is a disturbance no model knows, and its "
        "segment adds its miss. A model with a1 20 % off leaves 3–4× the matching one's figure.")


class FitMonitorPlot:
    """The Model fit tab: predicted against measured θ over 10 s, and the running RMS."""

    def __init__(self, gui: viser.GuiApi, monitor: FitMonitor) -> None:
        self._monitor = monitor
        self.text = gui.add_markdown(
            f"A shadow model restarted every {monitor.horizon:g} s from the estimated state "
            f"predicts the next {monitor.horizon:g} s with the measured current.")
        self.rms_text = gui.add_markdown("prediction-error RMS: waiting for data")
        empty = np.zeros(2)
        self._layout = layout_for(-0.01, 0.01, 0.002)
        self.chart = gui.add_uplot(
            data=(np.array([-monitor.history, 0.0]), empty, empty),
            series=({"label": "t [s]"},
                    {"label": "θ measured (y − d̂)", "stroke": "#ff7f0e", "width": 1.5},
                    {"label": "θ predicted", "stroke": "#1f77b4", "width": 1.5}),
            title="model fit: predicted vs measured θ [rad]",
            scales=self._scales(), axes=(x_axis(), self._layout.axis(scale="y")),
            legend={"live": False}, aspect=2.2, padding=PADDING_PX)

    def _scales(self) -> dict:
        # x follows the data (no fixed range): see plots.uplot_scales for why.
        return {"x": {"time": False},
                "y": {"auto": False, "range": (self._layout.low, self._layout.high)}}

    def update(self, now: float) -> None:
        """Redraw up to loop time ``now`` [s]."""
        if self._monitor.paused:
            self.rms_text.content = f"**monitor paused:** {self._monitor.paused}"
            return
        t, measured, predicted = self._monitor.series()
        rms, last = self._monitor.rms(), self._monitor.last_rms()
        if len(t) < 2:
            return
        keep = decimation_indices(np.arange(len(t)), MAX_POINTS)
        x, m, p = t[keep] - now, measured[keep], predicted[keep]
        finite = np.concatenate([m, p])
        finite = finite[np.isfinite(finite)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
        if not self._layout.holds(low, high):
            self._layout = layout_for(low, high, 0.002)
            self.chart.scales = self._scales()
            self.chart.axes = (x_axis(), self._layout.axis(scale="y"))
        self.chart.data = (x, np.nan_to_num(m), np.nan_to_num(p, nan=0.0, posinf=0.0,
                                                               neginf=0.0))
        self.rms_text.content = explained(rms, last, self._monitor.baseline_rms(),
                                          self._monitor.lumped.a1, self._monitor.horizon,
                                          self._monitor.history)
