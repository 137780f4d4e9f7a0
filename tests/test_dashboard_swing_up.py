"""The dashboard's swing-up: the button, the mode on the scene, the energy chart."""

from __future__ import annotations

import os

import numpy as np
import pytest
import viser

from rwp_twin.control.layout import MODE_BALANCE, MODE_SWING_UP
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.plots import charts
from rwp_twin.dashboard.publisher import mode_of
from rwp_twin.dashboard.scene import TwinGeometry, TwinScene
from rwp_twin.dashboard.session import Session
from rwp_twin.params import design_study, rig
from tests.runtime_helpers import wait_for
from tests.test_dashboard_panels import FakeLink
from tests.test_dashboard_plots import synthetic_window


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _click(button) -> None:
    for callback in button._impl.update_cb:  # what a browser's click runs
        callback(type("Event", (), {"client": None, "client_id": None, "target": button})())


def test_the_swing_up_button_makes_falls_pump_again_and_asks_the_loop_to_swing_up(server):
    link = FakeLink(design_study())
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    assert link.tunables.tunables.after_fall == "stay"
    _click(panels.inputs["button_swing_up"])
    assert link.tunables.tunables.after_fall == "swing-up"
    assert link.commands[-1] == ("swing_up", 0.0)
    assert not panels.guards["plant"].status.rejected


def test_the_scene_shows_the_controllers_mode(server):
    scene = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "simulated plant")
    window = synthetic_window(50)
    assert mode_of(window) is None, "an old recording has no mode"
    scene.show_mode(mode_of(window))
    assert scene.mode_text == ""
    modes = np.full(50, float(MODE_SWING_UP))
    modes[-1] = MODE_BALANCE
    window = type(window)(**{**window.__dict__, "controller_mode": modes})
    scene.show_mode(mode_of(window))
    assert scene.mode_text == "controller: balance"


def test_the_energy_chart_is_drawn_when_the_telemetry_has_it():
    without = {c.key for c in charts(frozenset({"theta"}))}
    assert "energy" not in without
    chosen = charts(frozenset({"theta", "energy", "controller_mode"}))
    energy = next(c for c in chosen if c.key == "energy")
    assert [c.label for c in energy.curves] == ["E", "mode"]
    assert energy.right_axis is not None


@pytest.mark.serial  # a real-time loop process (docs/testing.md)
def test_the_button_swings_a_hanging_loop_up_and_it_balances():
    link = start(LoopRequest(name=f"test-swing-{os.getpid()}", params=rig()), "sim")
    try:
        session = Session(link)
        # A first run after a code change compiles the loop's kernels: wait until it ticks.
        wait_for(lambda: link.window(0.05) is not None, timeout=120.0, what="the loop ticking")
        link.client.request("reset", theta0=3.14159)
        wait_for(lambda: (w := link.window(0.05)) is not None and abs(w.theta[-1]) > 3.0,
                 timeout=10.0, what="the reset plant hanging")
        assert "swing-up: acknowledged, supervisor armed" in session.swing_up()

        def balanced():
            w = link.window(0.5)
            status = link.status()
            if status.fault:  # a trip; the rows before the arm say disarmed without one
                pytest.fail(f"the loop tripped while swinging up: {status.fault}")
            theta = np.remainder(w.theta + np.pi, 2 * np.pi) - np.pi
            return w.controller_mode[-1] == MODE_BALANCE and np.abs(theta).max() < 0.05

        # Real time: the rig preset balances about 6.5 s after the click on a quiet machine.
        wait_for(balanced, timeout=40.0, what="balance within 40 s of the Swing-up click")
        window = link.window(10.0)
        assert window.energy is not None and np.abs(window.energy[-50:]).max() < 0.5
    finally:
        stop_owned(link)


def test_the_swing_up_tunables_reach_the_loop_and_bad_ones_are_reverted(server):
    link = FakeLink(design_study())
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    deadbeat = link.tunables.controller.law.gain
    assert panels.inputs["swing_gain"].value == pytest.approx(deadbeat)
    panels.inputs["swing_gain"].value = 0.02
    panels.inputs["swing_target"].value = 1.01
    panels.inputs["catch_margin"].value = 0.4
    tunables = link.tunables.tunables
    assert (tunables.swing_gain, tunables.swing_target, tunables.catch_margin) == (0.02, 1.01, 0.4)
    assert link.tunables.controller.law.target_factor == 1.01
    panels.inputs["catch_margin"].value = 0.99  # viser does not clamp
    assert panels.inputs["catch_margin"].value == 0.4
    status = panels.guards["plant"].status
    assert status.rejected and "catch_margin" in status.text
