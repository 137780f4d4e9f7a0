"""The phone view: one live chart under the badge and E-STOP, shown only on a narrow screen.

On a screen narrower than viser's mobile breakpoint (Mantine's ``xs``, 36 em = 576 px) viser
puts the whole control panel and every panel into one bottom sheet: the plots panel is a
collapsed section at the end of a long scroll. So the top of the control panel carries,
after the badge and E-STOP, a *chart* dropdown and that one chart, drawn here as SVG.

Why SVG and CSS rather than a second uPlot: viser's GUI is shared by every browser and the
server does not know a page's width (a phone's canvas and a desktop's canvas between two
docked panels are both ~150–400 px wide), so what only a phone must see is hidden
elsewhere by a CSS media query; CSS can find an HTML block of ours (a ``data-rwp``
attribute) and the dropdown's row (its label names the input's id), but not a uPlot.
The tick labels are laid out here (nice steps, at most four on each axis) so they cannot
overlap on a 20 em sheet.
"""

from __future__ import annotations

import html
import math
import time

import numpy as np
import viser

from rwp_twin.dashboard.axes import format_tick, layout_for, step_decimals, time_step
from rwp_twin.dashboard.plots import LivePlots, charts

PHONE_MAX_WIDTH_EM = 36.0
"""viser's mobile breakpoint (Mantine ``xs``) [em]: at or below it the sheet layout is used."""
WIDTH, HEIGHT = 300.0, 150.0
"""The SVG's coordinate box [px]; it is drawn at the sheet's width (aspect kept)."""
LEFT, RIGHT, TOP, BOTTOM = 44.0, 6.0, 34.0, 20.0
"""Margins for the y labels, the title and legend (a line each) and the x labels [px]."""
FONT_PX = 10.0
MAX_POINTS = 300
"""Points per curve drawn (decimated evenly: a phone shows ~300 px)."""
REDRAW_PERIOD = 0.2
"""Shortest time between two redraws [s]: each is a few kB to every page."""


def svg_chart(title: str, labels: tuple[str, ...], colors: tuple[str, ...],
              data: tuple[np.ndarray, ...], min_span: float) -> str:
    """One chart as an SVG string: x = data[0] [s, ≤ 0], each y in data[1:]."""
    x = np.asarray(data[0], dtype=float)
    ys = [np.asarray(y, dtype=float) for y in data[1:]]
    if len(x) < 2 or not ys:
        body = (f'<text x="{WIDTH / 2}" y="{HEIGHT / 2}" text-anchor="middle" '
                f'font-size="{FONT_PX}">waiting for data…</text>')
        return _svg(title, body)
    # Evenly spaced samples that keep the first and the newest (the right edge is "now").
    keep = np.unique(np.linspace(0, len(x) - 1, min(len(x), MAX_POINTS)).round().astype(int))
    x, ys = x[keep], [y[keep] for y in ys]
    finite = np.concatenate([y[np.isfinite(y)] for y in ys] or [np.zeros(1)])
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    layout = layout_for(low, high, min_span)
    splits = layout.splits
    while len(splits) > 4:  # four labels at most on a ~100 px tall plot
        splits = splits[::2]
    x0, x1 = float(x[0]), float(x[-1])
    if x1 - x0 <= 0:
        x0 = x1 - 1.0
    plot_w, plot_h = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def px(t: float) -> float:
        return LEFT + (t - x0) / (x1 - x0) * plot_w

    def py(v: float) -> float:
        return TOP + (layout.high - v) / (layout.high - layout.low) * plot_h

    parts = [f'<rect x="{LEFT}" y="{TOP}" width="{plot_w}" height="{plot_h}" fill="none" '
             'stroke="#bbb" stroke-width="0.5"/>']
    decimals = step_decimals(splits[1] - splits[0]) if len(splits) > 1 else 0
    for v in splits:
        y = py(v)
        parts.append(f'<line x1="{LEFT}" x2="{LEFT + plot_w}" y1="{y:.1f}" y2="{y:.1f}" '
                     'stroke="#ddd" stroke-width="0.5"/>')
        parts.append(f'<text data-axis="y" x="{LEFT - 3}" y="{y + 3:.1f}" text-anchor="end" '
                     f'font-size="{FONT_PX}">{format_tick(v, decimals)}</text>')
    step = time_step(x1 - x0, max_ticks=4)
    t_decimals = step_decimals(step)
    first = math.ceil(x0 / step - 1e-9)
    for k in range(first, math.floor(x1 / step + 1e-9) + 1):
        t = k * step
        parts.append(f'<text data-axis="x" x="{px(t):.1f}" y="{HEIGHT - 6}" '
                     f'text-anchor="middle" font-size="{FONT_PX}">'
                     f"{format_tick(t, t_decimals)}</text>")
    for y, color in zip(ys, colors, strict=True):
        clipped = np.clip(np.nan_to_num(y, nan=layout.low), layout.low, layout.high)
        points = " ".join(f"{px(t):.1f},{py(v):.1f}" for t, v in zip(x, clipped, strict=True))
        parts.append(f'<polyline fill="none" stroke="{html.escape(color)}" stroke-width="1.2" '
                     f'points="{points}"/>')
    legend = " · ".join(f'<tspan fill="{html.escape(c)}">{html.escape(label)}</tspan>'
                        for label, c in zip(labels, colors, strict=True))
    parts.append(f'<text data-part="legend" x="2" y="{TOP - 10}" '
                 f'font-size="{FONT_PX - 1}">{legend}</text>')
    return _svg(title, "".join(parts))


def _svg(title: str, body: str) -> str:
    return (f'<svg viewBox="0 0 {WIDTH:g} {HEIGHT:g}" width="100%" role="img" '
            f'aria-label="{html.escape(title)}" style="display:block">'
            f'<text data-part="title" x="2" y="12" font-size="{FONT_PX + 1}" '
            'font-weight="600">'
            f"{html.escape(title)}</text>{body}</svg>")


class PhoneChart:
    """The *chart* dropdown and its chart at the top of the control panel (phones only)."""

    def __init__(self, gui: viser.GuiApi, plots: LivePlots, order: float) -> None:
        self._plots = plots
        titles = tuple(chart.title for chart in charts(plots.optional_channels))
        self.choice = gui.add_dropdown("chart", titles, initial_value=titles[0], order=order,
                                       hint="the one chart a phone shows here")
        self.block = gui.add_html(self._html(""), order=order + 0.01)
        self._drawn_at = -math.inf

    @property
    def title(self) -> str:
        """The chart chosen."""
        return str(self.choice.value)

    def _style(self) -> str:
        # Wider than the breakpoint: the block and the dropdown's row are not shown.
        uuid = self.choice._impl.uuid
        return (f"<style>@media (min-width: {PHONE_MAX_WIDTH_EM + 0.0625:g}em) {{"
                '[data-rwp="phone-chart"], '
                f'.mantine-Flex-root:has(> div > p > label[for="{uuid}"]) '
                "{ display: none !important; } }</style>")

    def _html(self, svg: str) -> str:
        return f'{self._style()}<div data-rwp="phone-chart">{svg}</div>'

    def update(self, force: bool = False) -> None:
        """Redraw from what the live charts last showed, at most every :data:`REDRAW_PERIOD`
        unless ``force`` (nothing new: nothing sent)."""
        now = time.monotonic()
        if not force and now - self._drawn_at < REDRAW_PERIOD:
            return
        self._drawn_at = now
        found = {chart.title: chart for chart in charts(self._plots.optional_channels)}
        chart = found.get(self.title)
        if chart is None:  # the charts were re-laid out (a CAN rig has other channels)
            titles = tuple(found)
            self.choice.options = titles
            self.choice.value = titles[0]
            chart = found[titles[0]]
        shown = self._plots.shown.get(chart.key)
        if shown is None:
            return
        title, labels, data = shown
        # The left axis's curves only: a right-hand count (modes, overruns) has its own scale.
        left = [k for k, curve in enumerate(chart.curves) if curve.scale != "right"]
        content = self._html(svg_chart(
            title, tuple(labels[k] for k in left), tuple(chart.curves[k].color for k in left),
            (data[0], *(data[k + 1] for k in left)), chart.min_span))
        if content != self.block.content:
            self.block.content = content
