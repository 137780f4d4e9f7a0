"""Axis layouts for the live charts, computed here because uPlot's own cut labels off.

viser passes uPlot options as data, so no JavaScript formatter or size function
can be given, and uPlot's fixed 50 px y axis (minus 10 px ticks and 5 px gap)
clips the leading character of a label wider than 35 px: −0.005 reads as 0.005.
So each chart's y range, tick positions, tick labels and axis width are chosen
here from the data and sent as static uPlot options:

- the range is a "nice" one (steps of 1, 2, 2.5 or 5 × 10ᵏ) holding the data;
  a flat series gets a span of its chart's ``min_span`` around its value
  instead of uPlot's 0–100;
- the labels carry a true minus sign (U+2212) and as many decimals as the step;
- the axis is as wide as the widest label in uPlot's 12 px axis font, measured
  with conservative glyph widths (:func:`label_width`), plus ticks and gap.

A range is kept while the data stays inside it and fills at least
:data:`KEEP_FILL` of it, because a changed layout makes uPlot rebuild the chart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

MINUS = "\u2212"
"""The minus sign drawn in tick labels (wider and clearer than a hyphen)."""
FONT_PX = 12.0
"""uPlot's default axis font size [CSS px] (viser does not change it)."""
TICK_PX = 10.0
"""uPlot's default tick length [CSS px]."""
GAP_PX = 5.0
"""uPlot's default gap between ticks and labels [CSS px]."""
SLACK_PX = 4.0
"""Margin kept beyond the widest label [CSS px]."""
# Advance widths in em, at or above those of the wide sans fonts a browser may pick
# for system-ui (DejaVu Sans digits are 0.636 em, its minus 0.838 em).
_GLYPH_EM = {".": 0.35, ",": 0.35, MINUS: 0.85, "-": 0.45, " ": 0.35}
_DIGIT_EM = 0.66
MAX_TICKS = 5
"""Most tick labels on a y axis (the charts are about 110 px tall)."""
KEEP_FILL = 0.3
"""Smallest share of the range the data may fill before the range shrinks to it."""
PAD = 0.0
"""Share of the data span added above and below before rounding to nice steps (none: the
rounding leaves room, and a padded ±5 A clamp would round out to ±7.5)."""
PADDING_PX = (10, 24, 0, 0)
"""uPlot padding (top, right, bottom, left) [CSS px]: the top tick label sits on the plot's
top edge, so half a line of room keeps it from running under the title."""
X_LABEL = "time [s] (0 = newest sample)"
"""Label of every live chart's x axis."""


def label_width(text: str, font_px: float = FONT_PX) -> float:
    """Width of ``text`` in uPlot's axis font [CSS px], never below the rendered one."""
    return font_px * sum(_GLYPH_EM.get(ch, _DIGIT_EM) for ch in text)


def format_tick(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals and a true minus sign (no '−0')."""
    text = f"{value:.{decimals}f}"
    if float(text) == 0.0:
        text = text.lstrip("-")
    return text.replace("-", MINUS)


def nice_step(span: float, max_ticks: int = MAX_TICKS) -> float:
    """The smallest step of 1, 2, 2.5 or 5 × 10ᵏ that covers ``span`` in ``max_ticks`` − 1."""
    raw = span / max(max_ticks - 1, 1)
    exponent = math.floor(math.log10(raw))
    for mantissa in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = mantissa * 10.0**exponent
        if step >= raw * (1 - 1e-12):
            return step
    return 10.0 ** (exponent + 1)  # pragma: no cover  (the loop always returns)


def step_decimals(step: float) -> int:
    """Decimals that show every multiple of ``step`` exactly (2.5e-3 → 4)."""
    for decimals in range(0, 16):
        if abs(round(step, decimals) - step) <= 1e-9 * step:
            return decimals
    return 15


@dataclass(frozen=True)
class AxisLayout:
    """A y axis: its range, ticks, labels and width, as uPlot takes them."""

    low: float
    """Bottom of the range [chart unit]."""
    high: float
    """Top of the range [chart unit]."""
    splits: tuple[float, ...]
    """Tick positions, ascending."""
    labels: tuple[str, ...]
    """Tick labels, one per split."""
    size: float
    """Axis width for the labels, gap and ticks [CSS px]."""

    def holds(self, low: float, high: float) -> bool:
        """Whether data spanning [low, high] fits and fills enough of this range to keep it."""
        inside = self.low <= low and high <= self.high
        return inside and (high - low) >= KEEP_FILL * (self.high - self.low)

    def axis(self, **options: Any) -> dict[str, Any]:
        """The uPlot axis options (``options`` adds scale, side, label …)."""
        return {"splits": list(self.splits), "values": list(self.labels), "size": self.size,
                **options}


def layout_for(low: float, high: float, min_span: float, integer: bool = False) -> AxisLayout:
    """A nice range holding data in [low, high]; at least ``min_span`` wide.

    ``integer`` keeps steps whole (a count). Non-finite bounds are treated as 0.
    """
    low = low if math.isfinite(low) else 0.0
    high = high if math.isfinite(high) else 0.0
    low, high = min(low, high), max(low, high)
    data_low, data_high = low, high
    span = high - low
    if span < min_span:
        middle = 0.5 * (low + high)
        low, high = middle - 0.5 * min_span, middle + 0.5 * min_span
    else:
        low, high = low - PAD * span, high + PAD * span
    # Padding must not invent a sign the data never has (a count or a lateness below 0).
    if data_low >= 0.0 > low and data_high > 0.0:
        low, high = 0.0, high - low
    elif data_high <= 0.0 < high and data_low < 0.0:
        low, high = low - high, 0.0
    step = nice_step(high - low)
    if integer:
        step = max(step, 1.0)
    first, last = math.floor(low / step + 1e-9), math.ceil(high / step - 1e-9)
    splits = tuple(k * step for k in range(first, last + 1))
    decimals = 0 if integer else step_decimals(step)
    labels = tuple(format_tick(v, decimals) for v in splits)
    size = math.ceil(max(label_width(t) for t in labels) + TICK_PX + GAP_PX + SLACK_PX)
    return AxisLayout(splits[0], splits[-1], splits, labels, float(size))


def updated_layout(previous: AxisLayout | None, values: np.ndarray, min_span: float,
                   integer: bool = False) -> AxisLayout:
    """``previous`` if it still suits ``values``, else a new :func:`layout_for` them."""
    finite = values[np.isfinite(values)] if values.size else values
    low = float(finite.min()) if finite.size else 0.0
    high = float(finite.max()) if finite.size else 0.0
    if previous is not None and (previous.holds(low, high)
                                 or (previous.low <= low and high <= previous.high
                                     and previous.high - previous.low <= 2 * min_span)):
        return previous
    return layout_for(low, high, min_span, integer)


TIME_INCRS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0)
"""Tick steps uPlot may pick for a time axis [s]: 1, 2, 5 × 10ᵏ (no 2.5: "0 2 5 8 10")."""
X_TICK_SPACE_PX = 30.0
"""Least distance between time ticks uPlot may choose [CSS px] (its default is 50). uPlot
takes the smallest step of :data:`TIME_INCRS` at least this far apart; consecutive steps
differ by at most 2.5×, so a plot at least 2.5 × this wide shows two time labels. With 50
px the energy chart in a 290 px panel (its plot 92 px wide, between the y axis and the
named modes) showed the single label "0"."""


def time_step(span: float, max_ticks: int = 6) -> float:
    """The smallest step of :data:`TIME_INCRS` (or a larger power-of-ten multiple) that
    covers ``span`` [s] in ``max_ticks`` − 1 steps."""
    raw = span / max(max_ticks - 1, 1)
    for step in TIME_INCRS:
        if step >= raw * (1 - 1e-12):
            return step
    return 10.0 ** math.ceil(math.log10(raw))


def time_axis_from_zero(end: float, label: str = "t [s]") -> dict[str, Any]:
    """A static time axis from 0 to ``end`` [s] (a fitted log, not a live window): round
    steps of 1, 2 or 5 × 10ᵏ with the decimals they need."""
    step = time_step(end)
    splits = [float(v) for v in np.arange(0.0, end + step / 2, step)]
    decimals = step_decimals(step)
    return {"splits": splits, "values": [format_tick(v, decimals) for v in splits],
            "label": label, "labelSize": 18}


def x_axis() -> dict[str, Any]:
    """The time axis of a live chart: uPlot picks round ticks (:data:`TIME_INCRS`) for the
    range shown, so a zoom, a longer window or the first seconds keep readable ticks.

    No static splits: a live chart's x range follows its data (see
    :func:`rwp_twin.dashboard.plots.uplot_scales` for why), and fixed splits would fall
    outside a range that is not exactly theirs.
    """
    return {"incrs": list(TIME_INCRS), "space": X_TICK_SPACE_PX, "label": X_LABEL,
            "labelSize": 18, "labelFont": f"{FONT_PX:g}px sans-serif"}
