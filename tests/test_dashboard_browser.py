"""End to end in a real browser: Debian's Chromium (Playwright) on a dashboard on a live loop.

The page loads, every folder is there, the bias slider is dragged with the mouse the
way a user would, and the wheel-speed chart in the page follows the loop to
−δ·k1/k3 (seed §3.3, with the ideal-velocity estimator so the target is exact).
A screenshot goes to test-artifacts/dashboard.png (and, with DASHBOARD_SCREENSHOT=PATH,
to PATH too: that is how docs/dashboard.png is made). The time from the drag to the
server and on to the first loop tick running with the new δ is printed: a figure,
not a gate (software WebGL makes the page slow on a machine without a GPU).
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import pytest
from browser import artifact_path, browser_page, chromium_browser  # noqa: F401  (fixtures)

from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.session import MAX_BIAS
from rwp_twin.params import design_study
from rwp_twin.runtime.telemetry import COLUMN_INDEX

FOLDERS = ("Plant", "Flywheel", "Controller", "Sensors (simulated)", "Estimators", "Sizing")
WHEEL_CHART = "wheel speed θ̇r [rad/s]"
BIAS = 0.01

# The chart's data as the page holds it (viser registers each uPlot instance for tests).
_CHART_DATA = """title => {
  const charts = Object.values(window.__viserTestpoints?.uplots ?? {});
  const found = charts.find(c => c.chart.root.querySelector('.u-title')?.textContent === title);
  return found ? found.chart.data.map(series => Array.from(series)) : null;
}"""


@pytest.fixture(scope="module")
def dashboard():
    link = start(LoopRequest(name=f"test-browser-{os.getpid()}", params=design_study()), "sim")
    board = Dashboard(link, port=0)
    board.panels.inputs["estimator"].value = "true"  # as if chosen in the Estimators folder
    yield board
    board.stop()
    stop_owned(link)


def _wait(page, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        page.wait_for_timeout(100)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _first_tick_with_bias(link, bias: float) -> float | None:
    """Wall-clock time of the first loop tick that ran with encoder bias ``bias`` (or None)."""
    reader = link.client.telemetry
    rows = reader.latest(reader.capacity - 1)
    t, injected = rows[:, COLUMN_INDEX["t"]], rows[:, COLUMN_INDEX["bias_injected"]]
    hits = t[injected == bias]
    if len(hits) == 0:
        return None
    origin = reader.heartbeat - t[-1]  # loop time 0 on CLOCK_MONOTONIC
    return origin + hits[0] + (time.time() - time.monotonic())


# Wall-clock times [ms] of the page's pointer moves, stamped by the page itself.
_STAMP_MOVES = """() => {
  window.__moves = [];
  document.addEventListener('pointermove', () => window.__moves.push(Date.now()), true);
}"""


def _drag_slider(page, uuid: str, value: float, low: float, high: float) -> float:
    """Drag the slider's thumb to ``value`` with the mouse; wall time [s] of the page's last
    pointer event (the one that set the final value)."""
    thumb = page.locator(f"[id='{uuid}'] [role=slider]")
    track = page.locator(f"[id='{uuid}'] .mantine-Slider-track")
    thumb.scroll_into_view_if_needed()
    box, start = track.bounding_box(), thumb.bounding_box()
    x = box["x"] + box["width"] * (value - low) / (high - low)
    y = start["y"] + 0.5 * start["height"]
    page.evaluate(_STAMP_MOVES)
    page.mouse.move(start["x"] + 0.5 * start["width"], y)
    page.mouse.down()
    page.mouse.move(x, y, steps=5)
    page.mouse.up()
    return page.evaluate("() => window.__moves[window.__moves.length - 1]") / 1e3


def test_move_the_bias_slider_and_watch_the_wheel(dashboard, browser_page):  # noqa: F811
    page = browser_page
    page.goto(f"http://127.0.0.1:{dashboard.port}")
    for folder in (*FOLDERS, "Live plots", "Replay"):
        page.get_by_text(folder, exact=True).first.wait_for(timeout=120_000)
    _wait(page, lambda: page.evaluate(_CHART_DATA, WHEEL_CHART), 60, "the wheel-speed chart")

    handle = dashboard.panels.inputs["bias"]
    moved = _drag_slider(page, handle._impl.uuid, BIAS, -MAX_BIAS, MAX_BIAS)
    bias = _wait(page, lambda: handle.value == dashboard.link.tunables.tunables.sensor_bias
                 and handle.value, 30, "the dragged δ to reach the loop")
    assert 0.5 * BIAS < bias < 1.5 * BIAS
    ticked = _wait(page, lambda: _first_tick_with_bias(dashboard.link, bias), 10,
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
    _screenshot(page, artifact_path("dashboard.png"))
    if os.environ.get("DASHBOARD_SCREENSHOT"):  # e.g. docs/dashboard.png for the README
        _screenshot(page, Path(os.environ["DASHBOARD_SCREENSHOT"]))


def _screenshot(page, path: Path) -> None:
    """The page with viser's software-WebGL notice closed and the panels scrolled to the top."""
    from playwright.sync_api import Error as PlaywrightError  # present: the fixture checked

    for close in page.locator(".mantine-Notification-closeButton").all():
        with contextlib.suppress(PlaywrightError):  # it may have closed itself meanwhile
            close.click(timeout=2000)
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
