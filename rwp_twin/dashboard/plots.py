"""Live uPlot charts of the loop: a 10 s window scrolling right to left.

Six charts: θ with θ̂; velocity-estimation errors; bias estimate against the
injected δ; wheel speed with −δ·k1/k3; current; loop lateness and overruns.
The x axis is time relative to the newest sample [s]. On the simulated plant
the errors are against the true state; on the CAN rig, against a centred
finite difference of the encoder angles (:func:`centred_difference`).

Each update sends whole arrays (uPlot has no append), decimated to
:data:`MAX_POINTS` per series: more points than a panel has pixels buy nothing.
The y axes (range, ticks, labels, width) come from :mod:`rwp_twin.dashboard.axes`,
resent only when the data leaves its range; the x axis follows the data and uPlot
picks its round ticks (:func:`uplot_scales` says why). Hovering a chart reads every
series out in its legend; a drag zooms in time, a double-click zooms back out. The zoom
is kept while the data scrolls, until that chart's y axis changes: the chart is then
drawn anew (zoomed out, see :meth:`LivePlots.update` for why). The Scope folder's *hold
y axes* (:meth:`LivePlots.set_axes_held`) keeps every y axis, and so the zoom.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from rwp_twin.control.layout import MODE_NAMES
from rwp_twin.dashboard.angles import wrapped_series
from rwp_twin.dashboard.axes import (
    GAP_PX,
    PADDING_PX,
    SLACK_PX,
    TICK_PX,
    AxisLayout,
    label_width,
    updated_layout,
    x_axis,
)
from rwp_twin.dashboard.scope import History
from rwp_twin.dashboard.telemetry import (
    TelemetryWindow,
    bucket_max,
    centred_difference,
    decimation_indices,
)

SIMULATED_CHANNELS = ("theta", "theta_dot", "wheel_angle", "wheel_speed", "bias_injected")
"""Optional channels a simulated plant's window carries; the initial layout."""
WINDOW_SECONDS = 10.0
"""Length of the scrolling window [s]."""
MAX_POINTS = 500
"""Most samples sent per series per update."""
CHART_HEIGHT_PX = 160
"""Height of a live chart, its time axis included [px]. Fixed, not a width/height ratio:
in a panel narrowed to 290 px (a user's drag, or a page that keeps a narrower panel) a
ratio of 2.8 left a plot 22 px tall with its y labels on top of each other."""
PENDULUM_FD_BASELINE = 0.010
"""Finite-difference baseline for θ̇ on the rig [s]: 10000 cpr gives 0.06 rad/s resolution."""
WHEEL_FD_BASELINE = 0.050
"""Finite-difference baseline for θ̇_r on the rig [s]: 48 cpr gives 2.6 rad/s resolution."""

_BLUE, _ORANGE, _GREEN, _RED, _GREY, _PURPLE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#7f7f7f", "#9467bd"
)


@dataclass(frozen=True)
class Curve:
    """One series of a chart: its legend label, colour and how to compute it."""

    label: str
    color: str
    values: Callable[[TelemetryWindow, np.ndarray, float], np.ndarray]
    """(window, decimation indices, −k1/k3) → y values at those indices."""
    dash: bool = False
    scale: str = "y"


@dataclass(frozen=True)
class Chart:
    """A chart: title, y unit and its curves."""

    key: str
    title: str
    curves: tuple[Curve, ...]
    min_span: float
    """Smallest y range shown [chart unit]: a flat series is drawn centred in it."""
    right_axis: str | None = None
    """Label of a second y axis (scale 'right') if any curve uses it; it counts (whole steps)."""
    right_names: tuple[str, ...] = ()
    """Tick labels of the right axis at 0, 1, 2 … (the controller's modes), if it names them."""


def _channel(name: str, factor: float = 1.0) -> Callable[..., np.ndarray]:
    return lambda w, i, _ratio: factor * getattr(w, name)[i]


def _angle(name: str) -> Callable[..., np.ndarray]:
    """A tilt channel wrapped into (−π, π] (dashboard/angles.py): the loop's θ counts turns."""
    return lambda w, i, _ratio: wrapped_series(getattr(w, name)[i])


def _reference(w: TelemetryWindow, true_name: str, angle_name: str, baseline: float) -> np.ndarray:
    """True velocity if known, else the centred finite difference of the measured angle."""
    truth = getattr(w, true_name)
    if truth is not None:
        return truth
    return centred_difference(w.t, getattr(w, angle_name), baseline)


def _theta_dot_error(w: TelemetryWindow, i: np.ndarray, _ratio: float) -> np.ndarray:
    ref = _reference(w, "theta_dot", "theta_measured", PENDULUM_FD_BASELINE)
    return w.theta_dot_hat[i] - ref[i]


def _wheel_speed_error(w: TelemetryWindow, i: np.ndarray, _ratio: float) -> np.ndarray:
    ref = _reference(w, "wheel_speed", "wheel_angle_measured", WHEEL_FD_BASELINE)
    return w.wheel_speed_hat[i] - ref[i]


def _wheel_speed_reference(w: TelemetryWindow, i: np.ndarray, _ratio: float) -> np.ndarray:
    return _reference(w, "wheel_speed", "wheel_angle_measured", WHEEL_FD_BASELINE)[i]


def _bias_speed(w: TelemetryWindow, i: np.ndarray, ratio: float) -> np.ndarray:
    """−δ·k1/k3 with the injected δ, or with d̂ where δ is unknown (the rig)."""
    bias = w.bias_injected if w.bias_injected is not None else w.bias_hat
    return ratio * bias[i]


def _lateness_ms(w: TelemetryWindow, i: np.ndarray, _ratio: float) -> np.ndarray:
    return 1e3 * bucket_max(w.lateness, i)


def charts(optional: frozenset[str]) -> tuple[Chart, ...]:
    """The chart set for a window whose optional channels present are ``optional``.

    The simulated plant brings the true state and δ; the rig brings a measured current.
    """
    has_truth = {"theta", "theta_dot", "wheel_speed"} <= optional
    ref = "true" if has_truth else "finite diff."
    theta_curves = (Curve("θ true", _GREY, _angle("theta")),) if "theta" in optional else ()
    if "theta_accelerometers" in optional:
        # The pendulum on the boards: their own tilt beside the encoder and the estimate.
        theta_curves += (Curve("θ accelerometers", _GREEN, _angle("theta_accelerometers")),)
    bias_curves = (
        (Curve("δ injected", _GREY, _channel("bias_injected"), dash=True),)
        if "bias_injected" in optional else ()
    )
    current_curves = (
        (Curve("I measured", _ORANGE, _channel("current_measured")),)
        if "current_measured" in optional else ()
    )
    return (
        Chart("theta", "θ and θ̂ [rad]", (
            *theta_curves,
            Curve("y measured", _ORANGE, _angle("theta_measured")),
            Curve("θ̂", _BLUE, _angle("theta_hat")),
        ), min_span=0.002),
        Chart("velocity_error", f"velocity-estimation error vs {ref} [rad/s]", (
            Curve("θ̇̂ − θ̇", _BLUE, _theta_dot_error),
            Curve("θ̇̂r − θ̇r", _GREEN, _wheel_speed_error),
        ), min_span=0.02),
        Chart("bias", "bias: d̂ vs δ [rad]", (
            *bias_curves,
            Curve("d̂", _PURPLE, _channel("bias_hat")),
        ), min_span=0.002),
        Chart("wheel_speed", "wheel speed θ̇r [rad/s]", (
            Curve(f"θ̇r {ref}", _GREY, _wheel_speed_reference),
            Curve("θ̇̂r", _GREEN, _channel("wheel_speed_hat")),
            Curve("−δ·k1/k3" if bias_curves else "−d̂·k1/k3", _RED, _bias_speed, dash=True),
        ), min_span=1.0),
        Chart("current", "current [A]", (
            Curve("I command", _BLUE, _channel("current_command")),
            *current_curves,
        ), min_span=0.1),
        *_energy_charts(optional),
        Chart("timing", "loop lateness [ms] and overruns", (
            Curve("lateness (max)", _BLUE, _lateness_ms),
            Curve("overruns", _RED, _channel("overruns"), scale="right"),
        ), min_span=0.1, right_axis="overruns"),
    )


def _energy_charts(optional: frozenset[str]) -> tuple[Chart, ...]:
    """The swing-up's chart: the pendulum's energy (0: the orbit through upright) and the
    controller's mode on the right axis; none for a window without them (old recordings)."""
    if "energy" not in optional:
        return ()
    modes = (
        (Curve("mode", _GREY, _channel("controller_mode"), scale="right"),)
        if "controller_mode" in optional else ()
    )
    # The modes are named on the right axis's ticks, horizontally: a rotated axis label
    # listing them ran past the chart's height and was cut.
    return (Chart("energy", "pendulum energy E/J [rad²/s²] and controller mode", (
        Curve("E", _BLUE, _channel("energy")), *modes,
    ), min_span=1.0, right_axis="mode" if modes else None,
        right_names=MODE_NAMES if modes else ()),)


def _series(chart: Chart) -> tuple[dict, ...]:
    out: list[dict] = [{"label": "t [s]"}]
    for curve in chart.curves:
        series: dict = {"label": curve.label, "stroke": curve.color, "width": 1.5,
                        "scale": curve.scale}
        if curve.dash:
            series["dash"] = [6, 4]
        out.append(series)
    return tuple(out)


RIGHT_MIN_SPAN = 1.0
"""Smallest range of a right-hand (count) axis."""


@dataclass(frozen=True)
class ChartLayout:
    """The y axes of one chart as last sent: left, and right if the chart has one."""

    left: AxisLayout
    right: AxisLayout | None = None


def chart_layout(chart: Chart, ys: tuple[np.ndarray, ...],
                 previous: ChartLayout | None = None) -> ChartLayout:
    """Axes that hold the ``ys`` of ``chart``'s curves, kept from ``previous`` where they do."""
    def gathered(scale: str) -> np.ndarray:
        chosen = [y for c, y in zip(chart.curves, ys, strict=True) if c.scale == scale]
        return np.concatenate(chosen) if chosen else np.zeros(0)

    left = updated_layout(previous.left if previous else None, gathered("y"), chart.min_span)
    right = None
    if chart.right_names:
        right = named_layout(chart.right_names)
    elif chart.right_axis is not None:
        right = updated_layout(previous.right if previous else None, gathered("right"),
                               RIGHT_MIN_SPAN, integer=True)
    return ChartLayout(left, right)


def named_layout(names: tuple[str, ...]) -> AxisLayout:
    """A fixed axis with ``names`` at 0, 1, 2 …, a quarter step of room at each end."""
    splits = tuple(float(k) for k in range(len(names)))
    size = math.ceil(max(label_width(n) for n in names) + TICK_PX + GAP_PX + SLACK_PX)
    return AxisLayout(-0.25, len(names) - 0.75, splits, tuple(names), float(size))


def uplot_axes(chart: Chart, layout: ChartLayout) -> tuple[dict, ...]:
    """uPlot ``axes``: the labelled time axis, then the y axes sized to their labels."""
    axes: list[dict] = [x_axis(), layout.left.axis(scale="y")]
    if layout.right is not None:
        axes.append(layout.right.axis(scale="right", side=1, label=chart.right_axis,
                                      labelSize=18, grid={"show": False}))
    return tuple(axes)


def uplot_scales(layout: ChartLayout) -> dict:
    """uPlot ``scales``: x following the data, each y scale locked to its layout's range.

    Why x is not a fixed range: uplot-react (inside viser's client) resizes a chart with
    ``setSize`` and then, for the data that arrives in the same render, calls
    ``redraw()``, which clears uPlot's "recompute the axes" flag that ``setSize`` had set.
    A live chart gets data 30 times a second, so a chart created at width 0 (every chart
    is, before its panel is measured) or resized (a tab switch, a narrower panel) kept
    axes computed for the old size: no tick labels, or labels piled on each other. uPlot
    recomputes the axes whenever a scale's range changes; an x range that follows the
    data changes with every new sample, so the next frame puts the axes right.
    """
    scales: dict = {"x": {"time": False},
                    "y": {"auto": False, "range": (layout.left.low, layout.left.high)}}
    if layout.right is not None:
        scales["right"] = {"auto": False, "range": (layout.right.low, layout.right.high)}
    return scales


class LivePlots:
    """The six charts in a GUI folder; :meth:`update` pushes a window."""

    def __init__(self, gui: viser.GuiApi, order: float = 100.0) -> None:
        self._gui = gui
        self._order = order
        self._handles: dict[str, viser.GuiUplotHandle] = {}
        self._charts: tuple[Chart, ...] = ()
        self._layouts: dict[str, ChartLayout] = {}
        self.window_seconds = WINDOW_SECONDS
        """Length of the window shown [s] (the Scope folder sets 10, 30 or 60)."""
        self.frozen = False
        """Whether updates are held (the Scope folder's *freeze plots*)."""
        self.axes_held = False
        """Whether the y axes are kept as they are (the Scope folder's *hold y axes*)."""
        self.history = History()
        self._shown: dict[str, tuple[str, tuple[str, ...], tuple[np.ndarray, ...]]] = {}
        # The charts go into the container current at construction (a tab, a folder).
        self._container = gui.add_folder(None, order=order)
        self.configure(frozenset(SIMULATED_CHANNELS))

    @property
    def optional_channels(self) -> frozenset[str]:
        """The optional channels the charts are laid out for."""
        return self._optional

    @property
    def handles(self) -> dict[str, viser.GuiUplotHandle]:
        """Chart key → uPlot handle (for tests and the browser test)."""
        return dict(self._handles)

    @property
    def shown(self) -> dict[str, tuple[str, tuple[str, ...], tuple[np.ndarray, ...]]]:
        """Chart key → (title, series labels, (x, y1 …)) as last pushed (the export)."""
        return dict(self._shown)

    def set_frozen(self, frozen: bool) -> None:
        """Hold (True) or resume the updates."""
        self.frozen = bool(frozen)

    def set_axes_held(self, held: bool) -> None:
        """Keep every chart's y axes as they are (True: a trace that leaves them is
        clipped, and a zoom is never lost to a redrawn chart) or let them follow the data."""
        self.axes_held = bool(held)

    def set_window(self, seconds: float) -> None:
        """Show the last ``seconds`` (at most the history's length)."""
        self.window_seconds = min(float(seconds), self.history.seconds)

    @property
    def layouts(self) -> dict[str, ChartLayout]:
        """Chart key → the axes last sent."""
        return dict(self._layouts)

    def configure(self, optional: frozenset[str]) -> None:
        """(Re)build the charts for windows with the ``optional`` channels present."""
        for handle in self._handles.values():
            handle.remove()
        self._handles.clear()
        self._layouts.clear()
        self._shown.clear()
        self._optional = optional
        self._charts = charts(optional)
        empty = np.zeros(2)
        for k, chart in enumerate(self._charts):
            layout = chart_layout(chart, (empty,) * len(chart.curves))
            self._layouts[chart.key] = layout
            self._handles[chart.key] = self._add_chart(
                chart, layout, (np.array([-WINDOW_SECONDS, 0.0]),) + (empty,) * len(chart.curves),
                self._order + k)

    def _add_chart(self, chart: Chart, layout: ChartLayout, data: tuple[np.ndarray, ...],
                   order: float) -> viser.GuiUplotHandle:
        with self._container:
            return self._gui.add_uplot(
                data=data,
                series=_series(chart),
                title=chart.title,
                scales=uplot_scales(layout),
                axes=uplot_axes(chart, layout),
                # Hovering reads every series out in the legend (a scope's cursor).
                legend={"live": True},
                height=CHART_HEIGHT_PX,
                padding=PADDING_PX,
                order=order,
            )

    def update(self, window: TelemetryWindow, wheel_speed_per_bias: float) -> None:
        """Push the newest :attr:`window_seconds` of ``window`` (longer: of the history),
        unless frozen.

        ``wheel_speed_per_bias`` is −k1/k3 of the gains in use [(rad/s)/rad].
        """
        if len(window) < 2:
            return
        self.history.add(window)  # frozen too: a thaw to 60 s shows the last 60 s
        if self.frozen:
            return
        if window.optional_channels != self._optional:
            self.configure(window.optional_channels)
        if self.window_seconds > WINDOW_SECONDS:
            window = self.history.window() or window
        recent = window.since(window.t[-1] - self.window_seconds)
        indices = decimation_indices(recent.tick, MAX_POINTS)
        x = recent.t[indices] - recent.t[-1]
        for chart in self._charts:
            ys = tuple(
                _drawable(c.values(recent, indices, wheel_speed_per_bias)) for c in chart.curves
            )
            handle = self._handles[chart.key]
            layout = self._layouts[chart.key]
            if not self.axes_held:
                layout = chart_layout(chart, ys, layout)
            if layout != self._layouts[chart.key]:
                # A new chart, not new scales and axes on the old one: viser's client
                # rebuilds the uPlot on changed options and carries the old x range over
                # from the destroyed chart, whose scale is then empty: every later frame
                # was drawn at x ∈ [0, 1] s, off the data's [−10, 0] (an empty chart).
                # Either way the client's zoom is lost with the old chart (it is the
                # client's alone): *hold y axes* is the way to keep it.
                self._layouts[chart.key] = layout
                order = handle.order
                handle.remove()
                handle = self._add_chart(chart, layout, (x, *ys), order)
                self._handles[chart.key] = handle
            else:
                handle.data = (x, *ys)
            self._shown[chart.key] = (chart.title, tuple(c.label for c in chart.curves),
                                      (x, *ys))


def _drawable(values: np.ndarray) -> np.ndarray:
    """float64 with undefined samples (an estimate right after a reset, NaN) drawn as 0.

    uPlot takes a NaN into its autoscaled y range and then draws nothing, and a
    Float64Array cannot carry uPlot's null gaps.
    """
    return np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
