"""The dashboard's pendulum-sensor switch: the Sensors folder's dropdown reaches the tunables
the loop swaps in, a rig without boards refuses it (one with them takes it), and the θ chart
shows the boards' tilt."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.plots import charts
from rwp_twin.dashboard.session import Session
from rwp_twin.dashboard.telemetry import window_from_columns
from rwp_twin.params import design_study
from tests.test_dashboard_panels import FakeLink, make_panels


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_the_dropdown_switches_the_pendulum_sensor(server):
    link, _, panels = make_panels(server)
    dropdown = panels.inputs["pendulum_sensor"]
    assert dropdown.value == "encoder"
    dropdown.value = "accelerometers"
    assert link.tunables.tunables.pendulum_sensor == "accelerometers"
    assert "model-based observer" in panels.guards["sensors"].status.text
    dropdown.value = "encoder"
    assert link.tunables.tunables.pendulum_sensor == "encoder"


def test_the_rig_refuses_the_accelerometers(server):
    link, _, panels = make_panels(server, backend="can")
    panels.inputs["pendulum_sensor"].value = "accelerometers"
    assert link.tunables.tunables.pendulum_sensor == "encoder"
    assert panels.inputs["pendulum_sensor"].value == "encoder"
    assert "reports no accelerometer readings" in panels.guards["sensors"].status.text


def _columns(n: int, boards: bool) -> dict[str, np.ndarray]:
    t = np.arange(n) * 1e-3
    names = ("tick", "t", "theta_measured", "wheel_angle_measured", "theta_hat",
             "theta_dot_hat", "wheel_speed_hat", "bias_hat", "current_command", "lateness",
             "overruns", "armed")
    columns = {name: np.zeros(n) for name in names}
    columns["tick"], columns["t"] = np.arange(n, dtype=float), t
    columns["theta_accelerometers"] = np.full(n, 0.01 if boards else np.nan)
    return columns


def test_the_theta_chart_shows_the_boards_beside_the_encoder_and_the_estimate():
    on_boards = window_from_columns(_columns(20, boards=True))
    on_encoder = window_from_columns(_columns(20, boards=False))
    assert on_boards is not None and on_encoder is not None
    theta = {c.label for c in charts(on_boards.optional_channels)[0].curves}
    assert {"θ accelerometers", "y measured", "θ̂"} <= theta
    assert "θ accelerometers" not in {c.label
                                      for c in charts(on_encoder.optional_channels)[0].curves}


def test_the_dropdown_is_read_only_on_the_rig(server):
    _, _, panels = make_panels(server, backend="can")
    assert panels.inputs["pendulum_sensor"].disabled


def test_a_rig_whose_boards_report_switches_to_them(server):
    # A rig file with [accelerometers] (docs/can.md): the link says its loop has them.
    link = FakeLink(design_study(), backend="can")
    link.reports_accelerometers = True
    panels = Panels(server.gui, Session(link), lambda name: f"now {name}")
    dropdown = panels.inputs["pendulum_sensor"]
    assert not dropdown.disabled
    dropdown.value = "accelerometers"
    assert link.tunables.tunables.pendulum_sensor == "accelerometers"
    assert not panels.guards["sensors"].status.rejected
