"""In Chromium: the Swing-up button, clicked with the mouse on a hanging pendulum, swings it up
and it balances; the energy chart and the catching-region map are in the page. Then a bias
dragged past what the configuration is known to ride out is applied with a warning in the
page, and the map is redrawn for it.

A dashboard on a live simulated loop (the `rig` preset, as `make serve` opens it). The plant
is reset to hanging through the loop's channel, then the button in the page is clicked.
Waits poll the loop's state and the page with deadlines: software WebGL makes the page slow
on this machine, and the rig needs about 6 s of real time from the click to balance.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from browser import drag_slider, slider_value

from rwp_twin.control.layout import MODE_BALANCE
from tests.runtime_helpers import rig_dashboard
from tests.runtime_helpers import wait_for as _wait

# Serial (docs/testing.md): Chromium under software WebGL and a real-time loop.
pytestmark = pytest.mark.serial


ENERGY_CHART = "pendulum energy E/J [rad²/s²] and controller mode"

_CHART_TITLES = """() => Object.values(window.__viserTestpoints?.uplots ?? {})
  .map(c => c.chart.root.querySelector('.u-title')?.textContent ?? '')"""


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-swing-browser") as board:
        yield board


def _wrapped(theta: np.ndarray) -> np.ndarray:
    return np.remainder(theta + np.pi, 2 * np.pi) - np.pi


def test_the_swing_up_button_in_the_page_swings_a_hanging_pendulum_up(dashboard, browser_page):
    page, link = browser_page, dashboard.link
    page.goto(dashboard.url)
    button = page.get_by_role("button", name="Swing-up")
    button.first.wait_for(timeout=120_000)
    _wait(lambda: link.window(0.05) is not None, 120, "the loop ticking (a first run compiles)")
    link.client.request("reset", theta0=3.14159)
    _wait(lambda: (w := link.window(0.05)) is not None and abs(w.theta[-1]) > 3.0, 30,
          "the reset plant hanging")
    clicked = time.monotonic()
    button.first.scroll_into_view_if_needed(timeout=30_000)
    button.first.click(timeout=60_000)

    def balanced():
        status = link.status()
        if status.fault:
            pytest.fail(f"the loop tripped while swinging up: {status.fault}")
        w = link.window(0.5)
        return (w is not None and w.controller_mode is not None
                and w.controller_mode[-1] == MODE_BALANCE
                and np.abs(_wrapped(w.theta)).max() < 0.05)

    _wait(balanced, 60, "balance within 60 s of the click (about 6 s on a quiet machine)")
    print(f"\nswing-up: balanced {time.monotonic() - clicked:.1f} s after the click")
    assert link.tunables.tunables.after_fall == "swing-up", "the button makes falls pump again"
    titles = _wait(lambda: page.evaluate(_CHART_TITLES), 60, "the page's charts")
    assert ENERGY_CHART in titles
    assert page.get_by_text("Catching region", exact=True).count() >= 1


def _balanced_upright(link) -> bool:
    w = link.window(0.5)
    return (w is not None and w.controller_mode is not None
            and w.controller_mode[-1] == MODE_BALANCE and np.abs(_wrapped(w.theta)).max() < 0.05)


def test_a_bias_dragged_past_the_envelope_warns_in_the_page_and_the_map_redraws(
    dashboard, browser_page
):
    """δ dragged with the mouse beyond what the configuration is known to ride out: it is
    applied, the page warns at once (toast and status line), and the map is recomputed for
    the new δ with its text in the page following. (Whether such a δ topples is the
    envelope's question, answered against the closed loop in test_dashboard_envelope.py:
    this one may not, homd-bias learning it in time.)"""
    page, link, panels = browser_page, dashboard.link, dashboard.panels
    region = dashboard.region_map
    page.goto(dashboard.url)
    page.get_by_text("Catching region", exact=True).first.wait_for(timeout=120_000)
    _wait(lambda: _balanced_upright(link), 60, "the loop balancing upright (the module's "
          "first test leaves it there; a fresh dashboard catches its opening tilt)")
    bound = dashboard.session.envelope().bias
    handle = panels.inputs["bias"]
    target = handle.max  # 0.1 rad, past the rig's 0.047
    assert target > 1.5 * bound, (target, bound)
    drawn = _wait(lambda: region.maps_drawn, 60, "a first catching-region map")
    drag_slider(page, handle._impl.uuid, target, handle.min, handle.max)
    final = slider_value(page, handle._impl.uuid)  # not one of the drag's steps on the way
    assert final > 1.5 * bound, (final, bound)
    bias = _wait(lambda: (b := link.tunables.tunables.sensor_bias) == final and b, 30,
                 f"the dragged δ = {final:g} (the page's slider) to reach the loop")
    # The warning, in the page, at once.
    page.get_by_text("Applied, with a warning").first.wait_for(timeout=30_000)
    assert page.get_by_text("may topple the pendulum").count() >= 1
    assert panels.guards["sensors"].status.warning.startswith(f"bias δ: {bias:g} rad may topple")
    # The map: a draft and a fine one for the new δ, and the page shows the newest text.
    _wait(lambda: region.maps_drawn >= drawn + 2, 60, "the map redrawn for the new δ")
    caught = region.text.content.split(": ", 1)[1].split(")", 1)[0] + ")"  # "N of M cells … ms)"
    page.get_by_text(caught).first.wait_for(timeout=30_000)
    panels.inputs["bias"].value = 0.0
