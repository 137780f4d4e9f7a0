"""The phone chart's SVG without a browser (issue 22 item 10; Chromium: the _browser test)."""

from __future__ import annotations

import re

import numpy as np

from rwp_twin.dashboard.phone import MAX_POINTS, svg_chart


def _labels(svg: str, axis: str) -> list[str]:
    return re.findall(rf'<text data-axis="{axis}"[^>]*>([^<]*)</text>', svg)


def test_the_chart_has_round_ticks_at_most_four_per_axis_and_its_curves():
    t = np.linspace(-10.0, 0.0, 5001)
    svg = svg_chart("θ [rad]", ("θ", "θ̂"), ("#f00", "#00f"),
                    (t, 0.03 * np.sin(t), 0.03 * np.cos(t)), min_span=0.01)
    y, x = _labels(svg, "y"), _labels(svg, "x")
    assert 2 <= len(y) <= 4 and y == sorted(y, key=lambda v: float(v.replace("−", "-")))
    assert x == ["−10", "−5", "0"]  # a 10 s window in steps of 5 s
    lines = re.findall(r'<polyline[^>]*points="([^"]*)"', svg)
    assert len(lines) == 2 and all(len(p.split()) == MAX_POINTS for p in lines)
    assert 'stroke="#f00"' in svg and 'aria-label="θ [rad]"' in svg


def test_a_flat_or_undefined_series_is_drawn_inside_its_range_and_no_data_says_so():
    t = np.linspace(-2.0, 0.0, 50)
    svg = svg_chart("bias [rad]", ("d̂",), ("#000",), (t, np.full(50, np.nan)), min_span=0.02)
    points = re.findall(r'points="([^"]*)"', svg)[0].split()
    ys = [float(p.split(",")[1]) for p in points]
    assert all(34.0 <= v <= 150.0 - 20.0 for v in ys)  # clipped into the plot box
    assert len(_labels(svg, "y")) >= 2
    assert "waiting for data" in svg_chart("x", ("a",), ("#000",), (np.zeros(1), np.zeros(1)),
                                           min_span=1.0)
    # A title with markup is text, not markup.
    assert "<b>" not in svg_chart("<b>", ("a",), ("#000",), (t, t), min_span=1.0)
