"""Axis layouts of the live charts: nice ranges, signed labels, widths that hold them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.dashboard.axes import (
    GAP_PX,
    KEEP_FILL,
    MINUS,
    TICK_PX,
    TIME_INCRS,
    format_tick,
    label_width,
    layout_for,
    nice_step,
    step_decimals,
    time_axis_from_zero,
    updated_layout,
    x_axis,
)
from rwp_twin.dashboard.plots import chart_layout, charts, uplot_axes, uplot_scales

# Advance widths Chromium measured for uPlot's 12 px system-ui axis font here (DejaVu Sans):
# digits 7.63 px, '.' 3.81 px, '−' 10.06 px. The estimate must never be below them.
MEASURED_PX = {"0": 7.63, ".": 3.81, MINUS: 10.06}


def test_labels_keep_a_true_minus_sign_and_no_negative_zero():
    assert format_tick(-0.005, 3) == f"{MINUS}0.005"
    assert format_tick(-0.0000001, 3) == "0.000"
    assert format_tick(2.5, 1) == "2.5"


@pytest.mark.parametrize(("span", "step"), [(0.004, 0.001), (0.01, 0.0025), (7.0, 2.0),
                                            (1.0, 0.25), (3.9, 1.0), (40.0, 10.0)])
def test_nice_steps_cover_the_span_in_five_ticks(span, step):
    assert nice_step(span) == pytest.approx(step)
    assert 4 * nice_step(span) >= span


def test_decimals_show_every_multiple_of_the_step():
    assert [step_decimals(s) for s in (1.0, 0.5, 0.25, 0.001, 0.0025, 20.0)] == [0, 1, 2, 3, 4, 0]


def test_label_width_is_not_below_what_the_browser_draws():
    for text in (f"{MINUS}0.005", "0.000", f"{MINUS}10"):
        measured = sum(MEASURED_PX.get(ch, MEASURED_PX["0"]) for ch in text)
        assert label_width(text) >= measured


def test_a_layout_holds_the_data_and_every_label_fits_its_axis():
    layout = layout_for(-0.0051, 0.0012, min_span=0.002)
    assert layout.low <= -0.0051 and layout.high >= 0.0012
    assert layout.labels[0] == f"{MINUS}0.006"
    assert len(layout.splits) == len(layout.labels) <= 6
    assert all(label_width(t) + TICK_PX + GAP_PX <= layout.size for t in layout.labels)
    np.testing.assert_allclose(np.diff(layout.splits), layout.splits[1] - layout.splits[0])


def test_a_flat_series_gets_its_charts_span_not_0_to_100():
    flat = layout_for(0.3, 0.3, min_span=0.1)
    assert flat.low < 0.3 < flat.high and flat.high - flat.low <= 0.2
    zero = layout_for(0.0, 0.0, min_span=0.002)
    assert zero.low == pytest.approx(-0.001) and zero.high == pytest.approx(0.001)


def test_non_negative_data_keeps_a_non_negative_axis_and_counts_step_by_whole_numbers():
    counts = layout_for(0.0, 3.0, min_span=1.0, integer=True)
    assert counts.low == 0.0 and counts.labels == ("0", "1", "2", "3")


def test_a_range_is_kept_while_the_data_fills_it_and_rebuilt_when_it_leaves_or_shrinks():
    first = updated_layout(None, np.array([-0.004, 0.004]), 0.002)
    assert updated_layout(first, np.array([-0.003, 0.003]), 0.002) is first
    assert updated_layout(first, np.array([-0.009, 0.003]), 0.002).low <= -0.009
    small = 0.5 * KEEP_FILL * (first.high - first.low)
    shrunk = updated_layout(first, np.array([0.0, small]), 0.0001)
    assert shrunk.high - shrunk.low < first.high - first.low


def test_the_live_time_axis_leaves_round_ticks_to_uplot_and_is_labelled():
    axis = x_axis()
    assert "splits" not in axis and "values" not in axis  # fixed splits: off a moving range
    assert all(round(s / 10 ** math.floor(math.log10(s)), 9) in (1, 2, 3, 5, 6)
               for s in axis["incrs"])
    assert "[s]" in axis["label"]


def _uplot_time_ticks(span: float, plot_px: float, space: float) -> int:
    """How many ticks uPlot draws on a live time axis of ``span`` [s] ending at 0 in a plot
    ``plot_px`` wide: the smallest step of the axis's ``incrs`` at least ``space`` px
    apart (uPlot's ``findIncr``), its multiples in [−span, 0]."""
    step = next((s for s in TIME_INCRS if s * plot_px / span >= space), 0.0)
    return 0 if step == 0.0 else math.floor(span / step + 1e-9) + 1


@pytest.mark.parametrize("window", [10.0, 30.0, 60.0])
def test_a_live_time_axis_keeps_two_labels_in_the_narrowest_plot(window):
    # The energy chart's plot in a 290 px panel is 92 px wide; a window shows a little
    # less than its length (9.988 s of a 10 s one). uPlot's default 50 px showed "0" alone.
    space = x_axis()["space"]
    assert _uplot_time_ticks(9.988, 92.0, 50.0) == 1  # the model reproduces what was seen
    assert _uplot_time_ticks(9.988, 92.0, space) == 2
    for plot_px in np.arange(2.5 * space, 600.0, 1.0):
        for span in (0.9988 * window, window, 1.0, 2.5):
            assert _uplot_time_ticks(span, plot_px, space) >= 2, (span, plot_px)


@pytest.mark.parametrize(("end", "values"), [
    (10.0, ["0", "2", "4", "6", "8", "10"]),  # not "0 2 5 8 10" (2.5 s steps, 0 decimals)
    (3.0, ["0", "1", "2", "3"]),
    (2.0, ["0.0", "0.5", "1.0", "1.5", "2.0"]),
    (120.0, ["0", "30", "60", "90", "120"]),
])
def test_a_logs_time_axis_has_round_steps_with_the_decimals_they_need(end, values):
    assert time_axis_from_zero(end)["values"] == values


def test_the_energy_charts_modes_are_named_on_horizontal_ticks_that_fit():
    chart = next(c for c in charts(frozenset({"energy", "controller_mode"})) if c.key == "energy")
    layout = chart_layout(chart, tuple(np.zeros(5) for _ in chart.curves))
    right = uplot_axes(chart, layout)[2]
    assert right["values"] == ["idle", "swing-up", "catch", "balance"]
    assert right["splits"] == [0.0, 1.0, 2.0, 3.0]
    assert layout.right.low < 0 and layout.right.high > 3
    assert all(label_width(v) + TICK_PX + GAP_PX <= right["size"] for v in right["values"])
    assert len(right["label"]) <= 6  # a rotated label longer than the chart is cut


def test_every_chart_sends_sized_axes_and_a_locked_y_range():
    for chart in charts(frozenset({"theta", "theta_dot", "wheel_speed", "bias_injected"})):
        ys = tuple(np.linspace(-0.05, 0.01, 50) for _ in chart.curves)
        layout = chart_layout(chart, ys)
        axes, scales = uplot_axes(chart, layout), uplot_scales(layout)
        assert axes[0]["label"] and axes[1]["size"] == layout.left.size
        assert scales["y"]["range"] == (layout.left.low, layout.left.high)
        assert (len(axes) == 3) == (chart.right_axis is not None)
