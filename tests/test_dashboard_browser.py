"""End to end in a real browser: Debian's Chromium (Playwright) on a dashboard on a live loop.

The page loads, every folder is there, and the bias slider is dragged with the mouse the
way a user would. With the dashboard's own estimator (the HOMD with bias estimation) the
bias chart in the page shows d̂ converging to δ while the wheel, after spinning up, stops
again (docs/design.md §4); a screenshot then goes to test-artifacts/dashboard.png (and, with
DASHBOARD_SCREENSHOT=PATH, to PATH too: that is how docs/dashboard.png is made). With the
ideal-velocity estimator the wheel-speed chart follows the loop to −δ·k1/k3 exactly
(seed §3.3), and the time from the drag to the server and on to the first loop tick running
with the new δ is printed: a figure, not a gate (software WebGL makes the page slow on a
machine without a GPU). After a kick, the tick labels of every chart are read from uPlot
(it draws them on its canvas; the ``.u-axis`` elements it creates hold no text): negative
values keep their sign and every label fits the width of its axis in the page's own font.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path

import pytest
from browser import artifact_path, drag_slider, slider_value

from rwp_twin.dashboard.plots import charts
from rwp_twin.dashboard.session import MAX_BIAS
from rwp_twin.runtime.telemetry import COLUMN_INDEX
from tests.runtime_helpers import rig_dashboard

# Serial (docs/testing.md): Chromium under software WebGL and a real-time loop.
pytestmark = pytest.mark.serial


FOLDERS = ("Plant", "Flywheel", "Controller", "Sensors (simulated)", "Estimators", "Sizing")
WHEEL_CHART = "wheel speed θ̇r [rad/s]"
BIAS_CHART = "bias: d̂ vs δ [rad]"
BIAS = 0.01
CONVERGED = 0.05
"""|d̂ − δ| / δ at which the bias estimate counts as converged (about 5 s, docs/design.md §4)."""

# The chart's data as the page holds it (viser registers each uPlot instance for tests).
_CHART_DATA = """title => {
  const charts = Object.values(window.__viserTestpoints?.uplots ?? {});
  const found = charts.find(c => c.chart.root.querySelector('.u-title')?.textContent === title);
  return found ? found.chart.data.map(series => Array.from(series)) : null;
}"""


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-browser") as board:
        yield board


# Every chart's axes as drawn: side, allotted size, tick and gap, the split values and the
# labels with their widths measured in the axis font on the chart's own canvas.
_AXES = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(({chart}) => ({
  title: chart.root.querySelector('.u-title')?.textContent ?? '',
  axisText: Array.from(chart.root.querySelectorAll('.u-axis')).map(e => e.textContent).join(''),
  axes: chart.axes.map(a => {
    chart.ctx.save();
    chart.ctx.font = a.font[0];
    const widths = (a._values ?? []).map(v => chart.ctx.measureText(String(v)).width);
    chart.ctx.restore();
    return {side: a.side, size: a._size, tick: a.ticks.show ? a.ticks.size : 0, gap: a.gap,
            splits: a._splits ?? [], values: (a._values ?? []).map(String), widths};
  }),
}))"""


def _wait(page, predicate, timeout: float, what: str, state=None):
    """Poll ``predicate`` in the page's time; on the deadline, say what ``state()`` shows."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        page.wait_for_timeout(100)
    seen = f" ({state()})" if state is not None else ""
    raise AssertionError(f"timed out after {timeout} s waiting for {what}{seen}")


def _first_tick_with_bias(link, bias: float, since: float) -> float | None:
    """Wall-clock time of the first loop tick after wall time ``since`` [s] that ran with
    encoder bias ``bias`` (or None)."""
    reader = link.client.telemetry
    rows = reader.latest(reader.capacity - 1)
    t, injected = rows[:, COLUMN_INDEX["t"]], rows[:, COLUMN_INDEX["bias_injected"]]
    origin = reader.heartbeat - t[-1]  # loop time 0 on CLOCK_MONOTONIC
    wall = origin + t + (time.time() - time.monotonic())
    hits = wall[(injected == bias) & (wall > since)]
    return float(hits[0]) if len(hits) else None


def _open(page, dashboard) -> None:
    """Load the page and wait for every folder and the live charts."""
    page.goto(dashboard.url)
    for folder in (*FOLDERS, "Live plots", "Replay"):
        page.get_by_text(folder, exact=True).first.wait_for(timeout=120_000)
    for chart in (WHEEL_CHART, BIAS_CHART):
        _wait(page, lambda chart=chart: page.evaluate(_CHART_DATA, chart), 60, f"chart {chart}")
    _close_notifications(page)


def _drag_bias(page, dashboard, value: float) -> tuple[float, float]:
    """Drag the bias slider to ``value``; (δ the loop took, wall time of the last move)."""
    handle = dashboard.panels.inputs["bias"]
    assert -MAX_BIAS <= handle.min < value < handle.max <= MAX_BIAS
    moved = drag_slider(page, handle._impl.uuid, value, handle.min, handle.max)
    final = slider_value(page, handle._impl.uuid)  # not one of the drag's steps on the way
    bias = _wait(page, lambda: handle.value == final
                 and dashboard.link.tunables.tunables.sensor_bias == final and final, 30,
                 f"the dragged δ = {final:g} (the page's slider) to reach the loop",
                 lambda: f"the slider (server) at {handle.value!r}, the loop's δ at "
                         f"{dashboard.link.tunables.tunables.sensor_bias!r}, the Sensors "
                         f"status {dashboard.panels.guards['sensors'].status.text!r}")
    assert 0.5 * value < bias < 1.5 * value
    return bias, moved


def test_the_bias_estimate_converges_in_the_page(dashboard, browser_page):
    """The dashboard's estimator: d̂ → δ in the bias chart, the wheel spins up and stops."""
    page = browser_page
    dashboard.panels.inputs["estimator"].value = "homd-bias"  # a fresh dashboard's own
    _open(page, dashboard)
    bias, _ = _drag_bias(page, dashboard, BIAS)
    started = time.monotonic()

    seen: list[float] = []

    def converged():
        data = page.evaluate(_CHART_DATA, BIAS_CHART)
        if not data or abs(data[1][-1] - bias) > 1e-12:
            return None
        t, estimate = data[0], data[2]
        recent = [d for t_i, d in zip(t, estimate, strict=True) if t_i > t[-1] - 0.5]
        seen[:] = [min(recent), max(recent)] if recent else []
        return all(abs(d - bias) < CONVERGED * bias for d in recent)

    try:
        _wait(page, converged, 60, f"d̂ in the page to converge to δ = {bias:g} rad")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; d̂ over the last 0.5 s in the page: {seen} "
                             f"(loop: {dashboard.link.status().detail})") from None
    print(f"\nbias chart: d̂ within {100 * CONVERGED:g}% of δ = {bias:g} rad "
          f"{time.monotonic() - started:.1f} s after the drag")
    # Without bias estimation the wheel would settle at −δ·k1/k3; with it the wheel spins
    # up while d̂ is small, then stops (the window still shows the spin-up).
    target = bias * dashboard.session.wheel_speed_per_bias
    wheel = page.evaluate(_CHART_DATA, WHEEL_CHART)
    true_speed = wheel[1]
    # On the rig preset d̂ converges within about a second, so the wheel gets only part of
    # the way (≈ 10 % measured); the sign and a visible start are what the window must show.
    assert max(true_speed, key=lambda v: v * target) * target > 0.03 * target**2  # spun up
    recent = true_speed[-len(true_speed) // 20:]
    assert abs(sum(recent) / len(recent)) < 0.3 * abs(target)  # and stopped again
    picture = artifact_path("dashboard.png")
    _screenshot(page, picture)  # at once, while the window still shows the injection
    print(f"screenshot {time.monotonic() - started:.1f} s after the drag")
    if os.environ.get("DASHBOARD_SCREENSHOT"):  # e.g. docs/dashboard.png for the README
        shutil.copyfile(picture, os.environ["DASHBOARD_SCREENSHOT"])
    dashboard.panels.inputs["bias"].value = 0.0  # through the folder, so the slider shows it


def test_move_the_bias_slider_and_watch_the_wheel(dashboard, browser_page):
    """The ideal-velocity estimator: the wheel settles at −δ·k1/k3 exactly (seed §3.3)."""
    page = browser_page
    dashboard.panels.inputs["estimator"].value = "true"  # as if chosen in the Estimators folder
    dashboard.panels.inputs["bias"].value = 0.0
    _open(page, dashboard)
    handle = dashboard.panels.inputs["bias"]
    bias, moved = _drag_bias(page, dashboard, BIAS)
    ticked = _wait(page, lambda: _first_tick_with_bias(dashboard.link, bias, moved - 0.1), 10,
                   "the loop to run with the new δ")
    received = handle._impl.update_timestamp  # when viser got the browser's last update
    print(f"\nslider: browser pointer event → server {1e3 * (received - moved):.0f} ms → "
          f"first loop tick with δ = {bias:g} rad: {1e3 * (ticked - moved):.0f} ms in all")

    target = bias * dashboard.session.wheel_speed_per_bias

    def wheel_follows():
        data = page.evaluate(_CHART_DATA, WHEEL_CHART)
        if not data:
            return None
        wheel, predicted = data[1][-1], data[3][-1]
        return abs(predicted - target) < 1e-9 and abs(wheel - target) < 0.05 * abs(target)

    _wait(page, wheel_follows, 60, f"the wheel-speed trace to reach −δ·k1/k3 = {target:.2f} rad/s")
    _screenshot(page, artifact_path("dashboard-ideal-velocity.png"))


def _kicked_charts(page, dashboard, *, every_live_chart_labelled: bool) -> list[dict]:
    """Kick, then the charts as drawn once three show negative values (and, if asked, once
    every live chart has tick labels on each axis)."""
    _open(page, dashboard)
    dashboard.session.command("kick", 0.01)
    live = {chart.title for chart in charts(dashboard.plots.optional_channels)}

    def kicked():
        drawn = page.evaluate(_AXES)  # the live charts, and the sizing chart once expanded
        negative = [c for c in drawn if any(v < 0 for a in c["axes"][1:] for v in a["splits"])]
        labelled = all(len(a["values"]) >= 2 for c in drawn if c["title"] in live
                       for a in c["axes"])
        ready = live <= {c["title"] for c in drawn} and len(negative) >= 3
        return drawn if ready and (labelled or not every_live_chart_labelled) else None

    what = "the kick to show negative values on three charts"
    if every_live_chart_labelled:
        what += ", every live chart with tick labels"
    drawn = _wait(page, kicked, 60, what)
    _screenshot(page, artifact_path("dashboard-kick.png"))
    return [c for c in drawn if c["title"] in live]


def test_tick_labels_keep_their_sign_and_fit_their_axes_after_a_kick(dashboard,
                                                                     browser_page):
    """The probe's finding: −0.005 read as 0.005 because uPlot's 50 px axis cut the minus.
    Every label drawn keeps its sign and fits its axis."""
    drawn = _kicked_charts(browser_page, dashboard, every_live_chart_labelled=False)
    checked = 0
    for chart in drawn:
        assert chart["axisText"] == "", "uPlot now puts axis text in the DOM: read it there"
        for axis in chart["axes"]:
            where = f"{chart['title']!r} axis on side {axis['side']}"
            for split, label, width in zip(axis["splits"], axis["values"], axis["widths"],
                                           strict=True):
                checked += 1
                if split < 0:
                    assert label[0] in "−-", f"{where}: {split} drawn as {label!r}"
                if axis["side"] in (1, 3):  # y axes: the label must fit beside the ticks
                    room = axis["size"] - axis["tick"] - axis["gap"]
                    assert width <= room, (f"{where}: label {label!r} is {width:.1f} px wide, "
                                           f"the axis leaves {room:.1f} px: it is clipped")
    negative = sum(1 for c in drawn for a in c["axes"] for s in a["splits"] if s < 0)
    assert checked >= 20 and negative >= 3, f"only {checked} labels ({negative} negative)"


def test_every_live_chart_has_tick_labels_after_a_kick(dashboard, browser_page):
    """Was a strict xfail: a chart whose axes never changed after it was created at width 0
    kept no tick labels (plots.uplot_scales explains why)."""
    _kicked_charts(browser_page, dashboard, every_live_chart_labelled=True)


def _close_notifications(page) -> None:
    """Close viser's notices (the software-WebGL one) so that they hide no chart."""
    from playwright.sync_api import Error as PlaywrightError  # present: the fixture checked

    for close in page.locator(".mantine-Notification-closeButton").all():
        with contextlib.suppress(PlaywrightError):  # it may have closed itself meanwhile
            close.click(timeout=2000)


def _screenshot(page, path: Path) -> None:
    """The page with viser's notices closed and the panels scrolled to the top."""
    _close_notifications(page)
    page.evaluate("() => document.querySelectorAll('*').forEach(e => { e.scrollTop = 0; })")
    page.wait_for_timeout(1500)  # a software-rendered frame or two
    page.screenshot(path=str(path))


def test_a_missing_browser_fails_under_ci_and_skips_elsewhere(monkeypatch):
    from browser import unavailable

    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true: the browser test must run"):
        unavailable("Chromium not found")
    monkeypatch.setenv("CI", "false")
    with pytest.raises(pytest.skip.Exception, match="Chromium not found"):
        unavailable("Chromium not found")
