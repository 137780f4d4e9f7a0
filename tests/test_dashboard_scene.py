"""The 3D twin: geometry from parameters, pose quaternions, wheel resizing, status marker."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser
import viser.transforms as vtf

from rwp_twin.dashboard.scene import TwinGeometry, TwinScene, y_rotation
from rwp_twin.params import design_study, rig


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.mark.parametrize("angle", [0.0, 0.3, -1.2, math.pi, 7.0])
def test_y_rotation_matches_viser_and_tilts_toward_plus_x(angle):
    np.testing.assert_allclose(y_rotation(angle), vtf.SO3.from_y_radians(angle).wxyz, atol=1e-15)
    up = vtf.SO3(np.array(y_rotation(angle))).as_matrix() @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(up, [math.sin(angle), 0.0, math.cos(angle)], atol=1e-12)


def test_geometry_of_presets():
    disk = TwinGeometry.from_params(design_study())
    assert disk.wheel_diameter == pytest.approx(0.113)
    assert disk.wheel_thickness == pytest.approx(0.020)
    assert disk.wheel_distance == pytest.approx(0.5)
    # The rig gives only m_r and J_r: the drawing is the solid disk with both,
    # J_r = m_r·r²/2, so r = sqrt(2·J_r/m_r).
    assembled = TwinGeometry.from_params(rig())
    assert assembled.wheel_diameter == pytest.approx(2 * math.sqrt(2 * 0.001248 / 0.35))


def test_pose_sets_pendulum_wheel_and_ghost(server):
    twin = TwinScene(server.scene, TwinGeometry.from_params(design_study()), "simulated plant")
    twin.show_pose(0.2, 1.5, 0.25)
    np.testing.assert_allclose(twin._pendulum.wxyz, y_rotation(0.2))
    np.testing.assert_allclose(twin._spin.wxyz, y_rotation(1.5))
    np.testing.assert_allclose(twin._ghost.wxyz, y_rotation(0.25))
    assert twin._ghost.visible
    twin.show_pose(0.2, 1.5, None)
    assert not twin._ghost.visible


def test_wheel_follows_diameter(server):
    params = design_study()
    twin = TwinScene(server.scene, TwinGeometry.from_params(params), "simulated plant")
    twin.set_geometry(TwinGeometry.from_params(params.with_diameter(0.2)))
    assert twin._disk.radius == pytest.approx(0.1)
    assert twin._ghost_disk.radius == pytest.approx(0.1)
    # Spokes stay inside the disk and the marker sits near the rim.
    for spoke in twin._spokes:
        tip = math.hypot(spoke.position[0], spoke.position[2]) + 0.5 * spoke.dimensions[2]
        assert tip < 0.1
    assert 0.08 < twin._marker.position[2] < 0.1


def test_status_marker(server):
    twin = TwinScene(server.scene, TwinGeometry.from_params(rig()), "CAN rig")
    twin.show_status(armed=False, fault=None)
    assert (twin.lamp_state, twin.status_text) == ("disarmed", "DISARMED")
    twin.show_status(armed=True, fault=None)
    assert (twin.lamp_state, twin.status_text) == ("armed", "")
    assert not twin._status_label.visible
    twin.show_status(armed=False, fault="tilt 0.31 rad > 0.3 rad")
    assert twin.lamp_state == "fault"
    assert twin.status_text == "CUT-OFF: tilt 0.31 rad > 0.3 rad"
    assert twin._status_label.visible


def test_the_twin_is_lit_without_an_hdri(server, monkeypatch):
    """No environment map (its prefiltering stalls a software-WebGL page for seconds at every
    load, docs/dashboard.md *Lighting*), and a hemisphere light for the fill it gave."""
    from viser import _messages

    sent: list[object] = []
    interface = server.scene._websock_interface
    queue = interface.queue_message
    monkeypatch.setattr(interface, "queue_message", lambda m: (sent.append(m), queue(m))[1])
    TwinScene(server.scene, TwinGeometry.from_params(rig()), "simulated plant")
    maps = [m for m in sent if isinstance(m, _messages.EnvironmentMapMessage)]
    assert maps and maps[-1].hdri_data is None, "the twin must switch viser's HDRI off"
    fills = [m for m in sent if isinstance(m, _messages.HemisphereLightMessage)]
    assert len(fills) == 1 and fills[0].props.intensity > 1.0
