"""Whether every live chart is readable as uPlot drew it in a page (issue 22 item 3).

Readable, for every live chart (read from the uPlot instance the page registers; the tick
labels are drawn on a canvas): uPlot sized to its container (not the width-0 size it is
created at, not a 20 px sliver), at least two labels on every axis, no two labels
overlapping (x: their measured widths; y: the font's height), time ticks at round steps
(1, 2 or 5 × 10ᵏ s: not "0 2 5 8 10"), the energy chart's modes named on horizontal ticks,
and the time shown the data's own. Used by the scope and rig-picker browser tests.
"""

from __future__ import annotations

import itertools
import math
import time

from browser import artifact_path

from rwp_twin.dashboard.axes import TIME_INCRS
from rwp_twin.dashboard.plots import charts

# Each live chart as drawn: its size against its container's, and per axis the split
# values, the labels, their measured widths and their positions on the canvas [CSS px].
_DRAWN = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => ({
  title: chart.root.querySelector('.u-title')?.textContent ?? '',
  width: chart.width, container: chart.root.closest('.uplot-container')?.clientWidth ?? 0,
  plotHeight: chart.bbox.height / devicePixelRatio,
  shown: [chart.scales.x.min, chart.scales.x.max],
  data: chart.data[0].length ? [chart.data[0][0], chart.data[0][chart.data[0].length - 1]] : [],
  axes: chart.axes.map(a => {
    chart.ctx.save();
    chart.ctx.font = a.font[0];
    const values = (a._values ?? []).map(String);
    const widths = values.map(v => chart.ctx.measureText(v).width / devicePixelRatio);
    chart.ctx.restore();
    const splits = a._splits ?? [];
    return {side: a.side, scale: a.scale, fontPx: a.font[1] / devicePixelRatio, values, widths,
            splits, positions: splits.map(s => chart.valToPos(s, a.scale))};
  }),
}))"""



def problems_of(drawn: list[dict], live: set[str]) -> list[str]:
    """Why the live charts are not readable (empty: they are)."""
    found = {c["title"]: c for c in drawn}
    problems = [f"{t!r}: not drawn" for t in sorted(live - set(found))]
    for title in sorted(live & set(found)):
        chart = found[title]
        if chart["width"] < 0.8 * chart["container"] or chart["plotHeight"] < 40:
            problems.append(f"{title!r}: uPlot {chart['width']:.0f} px wide in a "
                            f"{chart['container']:.0f} px container, plot "
                            f"{chart['plotHeight']:.0f} px tall")
            continue
        (low, high), data = chart["shown"], chart["data"]
        if len(data) == 2 and data[1] > data[0]:
            span = data[1] - data[0]  # the time shown must be the data's, not beside it
            if low is None or high is None or abs(low - data[0]) > 0.1 * span \
                    or abs(high - data[1]) > 0.1 * span:
                problems.append(f"{title!r}: x shown [{low}, {high}] s, data [{data[0]:.3g}, "
                                f"{data[1]:.3g}] s")
                continue
        for axis in chart["axes"]:
            where = f"{title!r} axis on side {axis['side']}"
            values, pos, widths = axis["values"], axis["positions"], axis["widths"]
            if len(values) < 2:
                problems.append(f"{where}: {len(values)} tick labels")
                continue
            order = sorted(range(len(pos)), key=lambda i: pos[i])
            for a, b in itertools.pairwise(order):
                gap = abs(pos[b] - pos[a])
                need = (0.5 * (widths[a] + widths[b]) if axis["side"] in (0, 2)
                        else axis["fontPx"])
                if gap < need:
                    problems.append(f"{where}: labels {values[a]!r} and {values[b]!r} "
                                    f"{gap:.1f} px apart, {need:.1f} px needed")
            if axis["side"] == 2:  # time: a round step, every label its split
                step = abs(axis["splits"][1] - axis["splits"][0])
                if not any(math.isclose(step, s, rel_tol=1e-6) for s in TIME_INCRS):
                    problems.append(f"{where}: time step {step:g} s is not round")
                for split, label in zip(axis["splits"], values, strict=True):
                    if not math.isclose(float(label.replace("−", "-").replace(",", "")),
                                        split, abs_tol=1e-9 + 1e-6 * step):
                        problems.append(f"{where}: tick {split:g} labelled {label!r}")
        if title.startswith("pendulum energy"):
            right = [a for a in chart["axes"] if a["side"] == 1]
            if right and right[0]["values"] != ["idle", "swing-up", "catch", "balance"]:
                problems.append(f"{where}: modes labelled {right[0]['values']}")
    return problems


def wait_readable(page, dashboard, event: str, timeout: float = 90.0) -> list[dict]:
    """Poll until every live chart of ``dashboard`` (a ``Dashboard``) is readable in ``page``;
    after ``timeout`` [s] a screenshot and an AssertionError naming ``event`` and why not.

    The live charts are read again on every poll: after a switch of backend the plots are
    laid out for the new telemetry's channels only at its first window (the CAN rig has no
    true state, so no "vs true" chart), and the dashboard may have rebuilt its plots.
    """
    deadline, problems = time.monotonic() + timeout, ["nothing read yet"]
    while time.monotonic() < deadline:
        live = {chart.title for chart in charts(dashboard.plots.optional_channels)}
        drawn = page.evaluate(_DRAWN)
        problems = problems_of(drawn, live)
        if not problems:
            return drawn
        page.wait_for_timeout(250)
    page.screenshot(path=str(artifact_path(f"scope-axes-{event.replace(' ', '-')}.png")))
    raise AssertionError(f"{timeout:g} s after {event}, the charts are not readable: "
                         + "; ".join(problems[:8]))


def wait_charts_wide(page, at_least: float, event: str, timeout: float = 90.0) -> list[float]:
    """Poll until every live chart's container is at least ``at_least`` px wide (the plots
    panel is back at its width, not left at viser's default ~300 px); else an AssertionError
    naming ``event`` after ``timeout`` [s]."""
    deadline, widths = time.monotonic() + timeout, []
    while time.monotonic() < deadline:
        widths = page.evaluate("() => Array.from(document.querySelectorAll('.uplot-container'))"
                               ".map(e => e.clientWidth).filter(w => w > 0)")
        if widths and min(widths) >= at_least:
            return widths
        page.wait_for_timeout(250)
    page.screenshot(path=str(artifact_path(f"charts-narrow-{event.replace(' ', '-')}.png")))
    raise AssertionError(f"{timeout:g} s after {event}, the charts are {widths} px wide, "
                         f"not at least {at_least:g} px: the plots panel kept a narrower width")
