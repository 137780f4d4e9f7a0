"""The dashboard's live catching-region map: the picture, the dot, the warning, and in
Chromium the map is there and is redrawn when a slider is dragged."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.dashboard.region_map import (
    CAUGHT,
    DOT,
    LOST,
    PIXELS,
    SLAB,
    MapRequest,
    render,
    steady_state_warning,
    with_dot,
)
from rwp_twin.params import rig
from rwp_twin.region.map import catching_map
from tests.runtime_helpers import rig_dashboard

MAP_TIMEOUT = 120.0
"""Seconds a map may take to appear: the first one loads the compiled batch (a few s alone;
much longer on a loaded 2-core machine)."""


@pytest.fixture(scope="module")
def small_map():
    return catching_map(rig(), np.linspace(-0.3, 0.3, 8), np.linspace(-2.0, 2.0, 8),
                        estimator="true", horizon=2.0)


def test_the_picture_shows_caught_cells_the_slab_and_the_dot(small_map):
    image = render(small_map, pixels=80)
    assert image.shape == (80, 80, 3) and image.dtype == np.uint8
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert tuple(CAUGHT) in colours and tuple(LOST) in colours and tuple(SLAB) in colours
    # Upright at rest is caught: the centre pixel (off the axis lines) is the caught colour.
    assert tuple(image[36, 36]) == tuple(CAUGHT)
    # θ̇0 grows upwards: the top-left corner (θ0 < 0, θ̇0 > 0) is caught (a slab along the
    # anti-diagonal), the top-right corner (both positive) is not.
    assert tuple(image[2, 2]) == tuple(CAUGHT) and tuple(image[2, 77]) == tuple(LOST)
    dotted = with_dot(image, small_map, 0.3, -2.0)  # the bottom-right cell's centre
    assert tuple(dotted[75, 75]) == tuple(DOT)
    assert (with_dot(image, small_map, math.nan, 0.0) == image).all()
    outside = with_dot(image, small_map, 5.0, 0.0)  # held at the right border
    assert tuple(outside[40, 79]) == tuple(DOT)


def test_a_bias_beyond_the_wheel_limit_is_said(small_map):
    params = rig()
    config = ControllerConfig.from_params(params, dt=1e-3)
    request = MapRequest(params, config, "true", 1000.0, -600.0, 0.3, 2.0, 500.0)
    warning = steady_state_warning(request, small_map)
    assert "−δ·k1/k3 = -600 rad/s" in warning and "500 rad/s" in warning
    calm = dataclasses.replace(request, wheel_speed=-3.0)
    assert steady_state_warning(calm, small_map) == ""
    upright_lost = dataclasses.replace(small_map, caught=np.zeros_like(small_map.caught))
    assert "upright at rest" in steady_state_warning(calm, upright_lost)


@pytest.fixture(scope="module")
def dashboard():
    with rig_dashboard("test-region") as board:
        yield board


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.serial  # a real-time loop process (docs/testing.md)
def test_the_map_follows_the_configuration_and_the_estimate(dashboard):
    panel = dashboard.region_map
    _wait(lambda: panel.maps_drawn >= 2, MAP_TIMEOUT, "the draft and the fine map")
    assert panel.result is not None and panel.result.caught.shape == (40, 40)
    assert "cells caught" in panel.text.content
    before = panel.maps_drawn
    dashboard.session.set_current_limit(3.0)
    try:
        _wait(lambda: panel.maps_drawn >= before + 2
              and panel.result.rule is not None and panel.result.caught.shape == (40, 40)
              and math.isclose(panel.result.bound.reach,
                               abs(dashboard.session.params.b1) * 3.0 / dashboard.session.params.a1,
                               rel_tol=1e-9),
              30, "the map of the 3 A clamp (draft then fine)")
    finally:
        dashboard.session.set_current_limit(dashboard.link.max_current)
    dashboard.session.command("reset", 0.05)
    _wait(lambda: _arm(dashboard), 30, "the loop to arm after the reset (needs a reading)")
    theta, _ = _wait(lambda: dashboard._estimate()[0] == dashboard._estimate()[0]
                     and dashboard._estimate(), 30, "an estimate to draw as the dot")
    assert abs(theta) < 0.3


def _arm(dashboard) -> bool:
    from rwp_twin.runtime.channel import CommandRejectedError

    try:
        dashboard.session.command("arm")
    except CommandRejectedError:
        return False
    return True


# The map is the page's one image of PIXELS × PIXELS (viser shows it from a blob URL that
# changes with every new picture).
_IMAGE_SRC = f"""() => {{
  const img = [...document.querySelectorAll('img')].find(
    i => i.naturalWidth === {PIXELS} && i.naturalHeight === {PIXELS});
  return img ? img.src : null;
}}"""


@pytest.mark.serial  # Chromium and a real-time loop (docs/testing.md)
def test_the_map_is_in_the_page_and_redrawn_when_a_slider_moves(dashboard, browser_page):
    page = browser_page
    page.set_default_timeout(120_000)  # software WebGL on a loaded 2-core machine is slow
    panel = dashboard.region_map
    page.goto(dashboard.url)
    page.get_by_text("Catching region", exact=True).first.wait_for(timeout=120_000)
    _wait(lambda: panel.maps_drawn >= 2, MAP_TIMEOUT, "the first maps")
    first = _wait(lambda: page.evaluate(_IMAGE_SRC), 60, "the map's image in the page")
    drawn = panel.maps_drawn
    handle = dashboard.panels.inputs["diameter"]
    thumb = page.locator(f"[id='{handle._impl.uuid}'] [role=slider]")
    track = page.locator(f"[id='{handle._impl.uuid}'] .mantine-Slider-track")
    # Scrolled by the page itself: Playwright's own scrolling waits for the element to be
    # still, and software WebGL keeps the page busy.
    thumb.evaluate("e => e.scrollIntoView({block: 'center'})")
    box, start_box = track.bounding_box(), thumb.bounding_box()
    target = handle.min + 0.8 * (handle.max - handle.min)
    x = box["x"] + box["width"] * (target - handle.min) / (handle.max - handle.min)
    y = start_box["y"] + 0.5 * start_box["height"]
    page.mouse.move(start_box["x"] + 0.5 * start_box["width"], y)
    page.mouse.down()
    page.mouse.move(x, y, steps=5)
    page.mouse.up()
    diameter = _wait(lambda: abs(dashboard.session.params.flywheel.display_diameter
                                 - handle.value) < 1e-9 and abs(handle.value - target) < 0.05
                     and handle.value, 30, "the dragged diameter to reach the loop")
    def drawn_for_the_new_wheel() -> bool:
        # The drag passes through several diameters; wait for the fine map of the last one.
        params, limit = dashboard.session.params, dashboard.session.prepared.controller.max_current
        result = panel.result
        return (panel.maps_drawn >= drawn + 2 and result is not None
                and result.caught.shape == (40, 40)
                and math.isclose(result.bound.reach, abs(params.b1) * limit / params.a1,
                                 rel_tol=1e-9))

    _wait(drawn_for_the_new_wheel, 60, f"the fine map of D = {diameter:.3f} m")
    _wait(lambda: page.evaluate(_IMAGE_SRC) not in (None, first), 30,
          "the page's image to change")
