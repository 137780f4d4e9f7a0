"""In Chromium at 390 × 844: the phone view (issue 22, item 10).

At a phone's size viser puts the control panel and every panel into one bottom sheet (at
most 60 % of the height), so the live plots sit at the end of a long scroll. What the page
must show there without scrolling: the twin (the canvas above the sheet), the badge, E-STOP
and one live chart whose tick labels do not overlap; the chart is chosen in the *chart*
dropdown beside it. On a desktop-wide page the phone chart and its dropdown are not shown.
Waits poll with deadlines and say what they waited for: software WebGL is slow here.
"""

from __future__ import annotations

import itertools

import pytest
from browser import artifact_path, poll

from rwp_twin.dashboard.plots import charts
from tests.runtime_helpers import rig_dashboard

# Serial (docs/testing.md): Chromium under software WebGL and a real-time loop.
pytestmark = pytest.mark.serial

PHONE = {"width": 390, "height": 844}
DESKTOP = {"width": 1400, "height": 900}

_LAYOUT = """(uuid) => {
  const box = e => e ? e.getBoundingClientRect().toJSON() : null;
  const shown = e => !!e && e.getClientRects().length > 0
                     && getComputedStyle(e).display !== 'none';
  const chart = document.querySelector('[data-rwp="phone-chart"]');
  const label = document.querySelector(`label[for='${uuid.choice}']`);
  const texts = axis => chart ? Array.from(chart.querySelectorAll(`text[data-axis=${axis}]`))
      .map(t => ({text: t.textContent, box: t.getBoundingClientRect().toJSON()})) : [];
  const line = chart ? chart.querySelector('polyline') : null;
  const parts = chart ? Array.from(chart.querySelectorAll('text[data-part]'))
      .map(t => ({text: t.textContent, box: t.getBoundingClientRect().toJSON()})) : [];
  return {estop: box(document.getElementById(uuid.estop)),
          badge: box(document.querySelector('[data-rwp="badge"]')),
          canvas: box(document.querySelector('canvas')),
          chart: shown(chart) ? box(chart) : null, choiceShown: shown(label),
          title: chart ? (chart.querySelector('svg')?.getAttribute('aria-label') ?? '') : '',
          x: texts('x'), y: texts('y'), parts,
          points: line ? line.getAttribute('points').trim().split(/\\s+/).length : 0,
          scrollY: window.scrollY};
}"""


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-phone") as board:
        yield board


def _layout(page, board) -> dict:
    return page.evaluate(_LAYOUT, {"estop": board.panels.inputs["button_estop"]._impl.uuid,
                                   "choice": board.phone.choice._impl.uuid})


def _inside(box: dict | None, height: float) -> bool:
    return box is not None and box["height"] > 0 and box["top"] >= 0 and box["bottom"] <= height


def _overlaps(labels: list[dict]) -> list[str]:
    boxes = sorted(labels, key=lambda t: (t["box"]["left"], t["box"]["top"]))
    found = []
    for a, b in itertools.combinations(boxes, 2):
        ra, rb = a["box"], b["box"]
        if (ra["left"] < rb["right"] and rb["left"] < ra["right"]
                and ra["top"] < rb["bottom"] and rb["top"] < ra["bottom"]):
            found.append(f"{a['text']!r} and {b['text']!r}")
    return found


def _open(page, board) -> None:
    page.goto(board.url, timeout=300_000, wait_until="commit")  # a loaded machine
    page.get_by_text("E-STOP", exact=True).first.wait_for(timeout=300_000)


def test_a_phone_sees_the_twin_the_badge_e_stop_and_one_readable_chart(dashboard,
                                                                       chromium_browser):
    context = chromium_browser.new_context(viewport=PHONE, is_mobile=True, has_touch=True)
    context.set_default_timeout(120_000)
    try:
        page = context.new_page()
        _open(page, dashboard)
        layout = poll(page, lambda: (d := _layout(page, dashboard))["chart"] and d["points"] > 10
                       and len(d["x"]) >= 2 and d, 120, "the phone chart with data",
                       lambda: _layout(page, dashboard))
        height = PHONE["height"]
        assert layout["scrollY"] == 0
        # Without scrolling: the badge, E-STOP and the chart are on the screen.
        for what in ("badge", "estop", "chart"):
            assert _inside(layout[what], height), f"{what} not on the screen: {layout[what]}"
        assert layout["choiceShown"], "the chart dropdown is not shown on the phone"
        # The twin: the canvas shows above the sheet, whose top is the badge's.
        assert layout["canvas"]["width"] >= 0.9 * PHONE["width"]
        assert layout["badge"]["top"] >= 0.3 * height, "the sheet covers the twin"
        # Readable: two labels at least on each axis, none over another.
        assert len(layout["y"]) >= 2 and len(layout["x"]) >= 2, layout
        labels = layout["x"] + layout["y"] + layout["parts"]
        assert len(layout["parts"]) == 2 and not _overlaps(labels), _overlaps(labels)
        right = layout["chart"]["right"] + 1.0
        assert all(t["box"]["right"] <= right for t in labels if t["text"] != layout["title"]), (
            "a label runs past the chart's right edge")
        # One chart at a time: choosing another redraws the block with it.
        titles = [chart.title for chart in charts(dashboard.plots.optional_channels)]
        assert layout["title"] == dashboard.phone.title == titles[0]
        dashboard.phone.choice.value = titles[1]
        poll(page, lambda: _layout(page, dashboard)["title"] == titles[1], 60,
              f"the phone chart to show {titles[1]!r}", lambda: _layout(page, dashboard)["title"])
        page.screenshot(path=str(artifact_path("dashboard-phone.png")))
        dashboard.phone.choice.value = titles[0]
    finally:
        context.close()


def test_a_desktop_page_shows_no_phone_chart(dashboard, chromium_browser):
    context = chromium_browser.new_context(viewport=DESKTOP)
    context.set_default_timeout(120_000)
    try:
        page = context.new_page()
        _open(page, dashboard)
        page.get_by_text("Live plots", exact=True).first.wait_for(timeout=300_000)
        layout = poll(page, lambda: (d := _layout(page, dashboard))["estop"] and d, 60,
                       "E-STOP in the page")
        assert _inside(layout["estop"], DESKTOP["height"])  # at the top of the panel here too
        assert layout["chart"] is None and not layout["choiceShown"], layout
    finally:
        context.close()

