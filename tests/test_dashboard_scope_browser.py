"""In Chromium: every chart keeps readable axes through the events that resize it, and the
Live plots tab does what a scope does (issue 22, items 3 and 8).

Readable as :mod:`chart_readability` checks it. Checked after the page loads (flat series:
the pendulum rests upright), after a tab switch, after a bias change and a kick (new y
ranges), after the GUI is rebuilt (what a loop restart or a backend switch does; the
rebuilt plots panel had been left at ~300 px) and in a 290 px panel (where the rebuild
had left it: charts were 22 px tall, their y labels on top of each other).
"""

from __future__ import annotations

import csv
import io
import shlex
import time

import pytest
from browser import artifact_path, dispatch_click, poll
from chart_readability import wait_charts_wide, wait_readable

from rwp_twin.cli import build_parser
from rwp_twin.dashboard.app import PLOTS_WIDTH
from tests.runtime_helpers import rig_dashboard

# Serial (docs/testing.md): Chromium under software WebGL and a real-time loop.
pytestmark = pytest.mark.serial

NARROW = 290
"""A narrow plots panel [px]: what a rebuild had left the page with."""

_CHART_WIDTHS = ("() => Array.from(document.querySelectorAll('.uplot-container'))"
                 ".map(e => e.clientWidth).filter(w => w > 0)")

SMALL_VIEWPORT = {"width": 1000, "height": 760}
"""Fewer software-WebGL pixels than the suite's 1400 × 900: on a loaded 2-core machine the
page's main thread, not the code under test, was what a page.evaluate waited minutes for."""


@pytest.fixture
def page(chromium_browser):
    context = chromium_browser.new_context(viewport=SMALL_VIEWPORT)
    context.set_default_timeout(120_000)  # a click waits on the same busy main thread
    try:
        yield context.new_page()
    finally:
        context.close()


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-scope") as board:
        yield board


def _open(page, dashboard) -> None:
    page.goto(dashboard.url, timeout=300_000, wait_until="commit")  # a loaded machine
    page.get_by_text("Live plots", exact=True).first.wait_for(timeout=300_000)


@pytest.mark.timeout(1800)  # four events, each waited for on a page a loaded machine slows
def test_every_chart_stays_readable_through_load_tab_switch_rebuild_and_a_narrow_panel(
        dashboard, page):
    _open(page, dashboard)
    wait_readable(page, dashboard, "the page loaded")
    # dispatch_event: viser's notices may lie over the tabs; the click is the tab's own.
    page.get_by_text("Model fit", exact=True).first.dispatch_event("click")
    page.wait_for_timeout(500)
    page.get_by_text("Live plots", exact=True).first.dispatch_event("click")
    wait_readable(page, dashboard, "a tab switch")
    # A bias change moves the y ranges (new axes: the charts are rebuilt in the page; they
    # were left at x ∈ [0, 1] s, beside the data); a kick does it again.
    dashboard.panels.inputs["bias"].value = 0.01
    poll(page, lambda: dashboard.panels.guards["sensors"].status.text, 30, "the bias applied")
    page.wait_for_timeout(3000)  # the estimate moves: the ranges follow
    wait_readable(page, dashboard, "a bias change")
    dashboard.session.command("kick", 0.01)
    page.wait_for_timeout(2000)
    wait_readable(page, dashboard, "a kick")
    dashboard.panels.inputs["bias"].value = 0.0
    dashboard.attach(dashboard.link)  # what a loop restart and a backend switch do
    wait_readable(page, dashboard, "the GUI was rebuilt")
    wait_charts_wide(page, 0.85 * PLOTS_WIDTH, "the GUI was rebuilt")
    page.screenshot(path=str(artifact_path("scope-axes-rebuilt.png")))
    dashboard.set_plots_width(NARROW)
    poll(page, lambda: max(page.evaluate(_CHART_WIDTHS) or [1e9]) <= NARROW, 90,
         f"the panel to narrow to {NARROW} px")
    wait_readable(page, dashboard, f"the panel narrowed to {NARROW} px")
    page.screenshot(path=str(artifact_path("scope-axes-narrow.png")))
    dashboard.set_plots_width(PLOTS_WIDTH)


# --- item 8: what a scope does ------------------------------------------------------------

_CHART = """title => {
  const found = Object.values(window.__viserTestpoints?.uplots ?? {})
    .find(({chart}) => chart.root.querySelector('.u-title')?.textContent === title);
  if (!found) return null;
  const c = found.chart;
  return {x: Array.from(c.data[0]), min: c.scales.x.min, max: c.scales.x.max,
          legend: Array.from(c.root.querySelectorAll('.u-legend .u-value')).map(e => e.textContent),
          box: c.over.getBoundingClientRect().toJSON()};
}"""
THETA = "θ and θ̂ [rad]"


def _chart(page) -> dict:
    return page.evaluate(_CHART, THETA)


def _scope_folder(page) -> None:
    """Open the Scope folder: a click the busy page dropped is clicked again, but only while
    the folder is still shut (a second click on an open folder would close it)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    header = page.get_by_text("Scope: freeze, window, export, command", exact=True).first
    inside = page.get_by_text("freeze plots", exact=True).first
    deadline = time.monotonic() + 180.0
    while not inside.is_visible():
        assert time.monotonic() < deadline, "the Scope folder did not open in 180 s"
        header.click()
        try:
            inside.wait_for(timeout=20_000)
        except PlaywrightTimeout:
            pass


def test_freeze_hover_zoom_and_a_60_s_window(dashboard, page):
    _open(page, dashboard)
    poll(page, lambda: _chart(page) and len(_chart(page)["x"]) > 10, 90, "θ chart data")
    _scope_folder(page)
    scope = dashboard.scope
    # Freeze: the page's data stops changing while the loop runs on.
    page.get_by_label("freeze plots").first.check()
    poll(page, lambda: dashboard.plots.frozen, 10, "the freeze to reach the server")
    page.wait_for_timeout(500)  # frames already sent
    before, ticks = _chart(page)["x"], dashboard.link.window(0.1).tick[-1]
    page.wait_for_timeout(2000)
    assert _chart(page)["x"] == before, "frozen charts changed"
    assert dashboard.link.window(0.1).tick[-1] > ticks + 1000, "the loop stopped with the plots"
    # Hover: the legend reads the series out at the cursor.
    box = _chart(page)["box"]
    page.mouse.move(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
    legend = poll(page, lambda: [v for v in _chart(page)["legend"] if v not in ("", "--")],
                   10, "hover values in the legend")
    assert len(legend) >= 3, legend  # t and at least two series
    # Zoom: a drag across the chart narrows the time range, and with the y axes held it
    # stays narrowed (free axes redraw a chart whose data leaves them, zoomed out).
    page.get_by_label("hold y axes").first.check()
    poll(page, lambda: dashboard.plots.axes_held, 10, "the hold to reach the server")
    full = _chart(page)
    page.mouse.move(box["x"] + 0.3 * box["width"], box["y"] + 0.5 * box["height"])
    page.mouse.down()
    page.mouse.move(box["x"] + 0.6 * box["width"], box["y"] + 0.5 * box["height"], steps=5)
    page.mouse.up()
    zoomed = poll(page, lambda: (c := _chart(page)) and c["max"] - c["min"]
                   < 0.5 * (full["max"] - full["min"]) and c, 10, "the drag to zoom in")
    scope.freeze.value = False
    page.wait_for_timeout(1500)
    after = _chart(page)
    assert after["max"] - after["min"] < 0.5 * (full["max"] - full["min"]), (
        f"the zoom was lost when the data moved on: {zoomed} then {after}")
    scope.hold_axes.value = False
    # 60 s: the history outgrows the loop's 20 s ring.
    page.mouse.dblclick(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
    scope.window.value = "60 s"
    span = poll(page, lambda: (c := _chart(page)) and c["x"][-1] - c["x"][0] > 22.0
                 and c["x"][-1] - c["x"][0], 90, "more than the ring's 20 s in the θ chart")
    assert span <= 60.0 + 1e-6
    scope.window.value = "10 s"


def test_export_csv_and_png_and_copy_as_command(dashboard, page, tmp_path):
    _open(page, dashboard)
    poll(page, lambda: _chart(page) and len(_chart(page)["x"]) > 10, 90, "θ chart data")
    _scope_folder(page)
    dashboard.scope.freeze.value = True  # so the file holds what the page shows
    page.wait_for_timeout(1000)
    shown = _chart(page)["x"]
    with page.expect_download(timeout=60_000) as download:
        page.get_by_role("button", name="export CSV").first.click()
    path = tmp_path / download.value.suggested_filename
    download.value.save_as(path)
    rows = list(csv.reader(io.StringIO(path.read_text())))
    assert rows[0][0] == "t [s]" and f"{THETA}: θ̂" in rows[0]
    assert len(rows) - 1 == len(shown)
    assert [float(r[0]) for r in rows[1:]] == pytest.approx(shown, abs=1e-8)
    with page.expect_download(timeout=60_000) as download:
        page.get_by_role("button", name="export PNG").first.click()
    png = tmp_path / download.value.suggested_filename
    download.value.save_as(png)
    assert png.suffix == ".png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    dashboard.scope.freeze.value = False
    # Copy as command: the shown line parses with the CLI's own parser.
    page.get_by_role("button", name="copy as command").first.click()
    code = page.locator("pre, code", has_text="rwp-twin serve").first  # a fenced block: <pre>
    code.wait_for(timeout=30_000)
    words = shlex.split(code.inner_text())
    assert words[:2] == ["rwp-twin", "serve"]
    args = build_parser(words[1:]).parse_args(words[1:])
    assert args.backend == "sim" and args.preset == "rig"
    assert args.name == dashboard.link.client.name


def test_the_record_button_makes_a_new_complete_recording(dashboard, page, tmp_path,
                                                          monkeypatch):
    """Item 8's record button, through the page: *record* starts a recording in a new
    folder (the name taken by a folder of the user's is skipped, its file left alone), the
    page names the folder, *stop recording* ends it with the recorder's end event."""
    from rwp_twin.dashboard import record
    from rwp_twin.runtime.recorder import load_recording

    panel = dashboard.record
    monkeypatch.setattr(panel, "folder", tmp_path)
    monkeypatch.setattr(record, "stamp", lambda: "T")  # so that the name collides
    taken = tmp_path / "rec-T"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine", encoding="utf-8")
    _open(page, dashboard)
    dispatch_click(page.get_by_role("button", name="record", exact=True))
    poll(page, lambda: panel.recording, 60, "the recorder to start",
         lambda: panel.guard.status.text)
    made = tmp_path / "rec-T-2"
    assert panel.path == made
    poll(page, lambda: f"recording into {made}" in page.evaluate(
        "() => document.body.innerText"), 60, "the page to name the recording's folder")
    csv_file = made / "telemetry.csv"
    poll(page, lambda: csv_file.is_file() and len(csv_file.read_text().splitlines()) > 200,
         60, "200 rows written by the recorder")
    dispatch_click(page.get_by_role("button", name="stop recording", exact=True))
    poll(page, lambda: not panel.recording and "recorded into" in panel.guard.status.text,
         60, "the recording to end", lambda: panel.guard.status.text)
    recording = load_recording(made)
    assert recording.complete, "no end event: the recorder was killed, not stopped"
    assert len(recording["tick"]) > 200
    assert sorted(p.name for p in taken.iterdir()) == ["notes.txt"]  # the user's, untouched
    assert (taken / "notes.txt").read_text(encoding="utf-8") == "mine"
