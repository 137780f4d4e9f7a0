"""The 3D twin in the viser scene: stand, pivot, pendulum, motor, flywheel, ghost, status.

World frame: viser's default, z up. The pivot axis is the world y axis and a
positive θ tilts the pendulum toward +x, so the pendulum's orientation is the
rotation R_y(θ). The flywheel turns about the same axis by θ_r relative to the
pendulum (docs/design.md §1), so it is a child node of the pendulum rotated by
R_y(θ_r). All lengths are metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import viser

from rwp_twin.params import Params

PIVOT_HEIGHT = 0.10
"""Height of the pivot axis above the floor [m] (a drawing choice, not a parameter)."""
ROD_WIDTH = 0.025
"""Width of the drawn pendulum bar along x [m]."""
ROD_DEPTH = 0.010
"""Depth of the drawn pendulum bar along the pivot axis y [m]."""
DEFAULT_WHEEL_THICKNESS = 0.015
"""Drawn wheel thickness [m] when the parameters give only mass and inertia."""
SPOKES = 5
"""Spokes drawn on each face of the wheel; an odd count so no two look alike under rotation."""

_STEEL = (150, 155, 165)
_ALUMINIUM = (196, 200, 206)
_DARK = (45, 48, 55)
_MARKER = (220, 40, 40)
_GHOST = (80, 150, 255)
_GHOST_OPACITY = 0.35
_LAMP_COLORS = {"armed": (40, 190, 80), "disarmed": (230, 170, 30), "fault": (220, 40, 40)}
_SKY, _GROUND, _HEMISPHERE_INTENSITY = (255, 255, 255), (150, 150, 160), 3.0


def light(scene: viser.SceneApi) -> None:
    """Light the twin with viser's default lights and a hemisphere light, not an HDRI.

    viser's default environment map ("city") is prefiltered in the page (PMREM) when the
    page opens: under software WebGL (a machine without a GPU, a VM, CI) that stalled the
    page for 8 s at every load, in one trace (docs/dashboard.md, *Lighting*). The twin is
    a drawing of bars and a disk with nothing to reflect; a hemisphere light gives the same
    even fill.
    """
    scene.configure_environment_map(None)
    scene.add_light_hemisphere("/lights/fill", sky_color=_SKY, ground_color=_GROUND,
                               intensity=_HEMISPHERE_INTENSITY)


def y_rotation(angle: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` [rad] about +y."""
    half = 0.5 * angle
    return (math.cos(half), 0.0, math.sin(half), 0.0)


def _x_rotation(angle: float) -> tuple[float, float, float, float]:
    half = 0.5 * angle
    return (math.cos(half), math.sin(half), 0.0, 0.0)


# viser's cylinders stand along their local z; this turns that axis onto +y.
_AXIS_Y = _x_rotation(-0.5 * math.pi)


@dataclass(frozen=True)
class TwinGeometry:
    """The dimensions the drawing takes from the parameters [m]."""

    wheel_distance: float
    """l_r: pivot to the wheel axis."""
    wheel_diameter: float
    """Drawn wheel diameter: the disk's, else that of a disk with the rotor's m_r and J_r."""
    wheel_thickness: float
    """Drawn wheel thickness."""

    @classmethod
    def from_params(cls, params: Params) -> TwinGeometry:
        """The drawing of ``params``' rig."""
        fly = params.flywheel
        return cls(
            wheel_distance=fly.distance,
            wheel_diameter=fly.display_diameter,
            wheel_thickness=fly.thickness or DEFAULT_WHEEL_THICKNESS,
        )

    @property
    def rod_length(self) -> float:
        """Drawn bar length: past the wheel axis by the motor's radius."""
        return self.wheel_distance + 0.04

    @property
    def wheel_offset(self) -> float:
        """Distance along +y from the bar's mid-plane to the wheel's mid-plane."""
        return 0.5 * ROD_DEPTH + 0.004 + 0.5 * self.wheel_thickness


class TwinScene:
    """Scene nodes of the twin and the few setters the publisher and replay call.

    ``show_pose`` is the only per-frame call; the rest fire on changes.
    """

    def __init__(self, scene: viser.SceneApi, geometry: TwinGeometry, backend_label: str) -> None:
        self._scene = scene
        self._geometry = geometry
        self._status_key: tuple[str, str] | None = None
        light(scene)
        self._add_stand()
        self._pendulum = scene.add_frame("/twin/pendulum", show_axes=False, position=self._pivot)
        self._add_body("/twin/pendulum", _ALUMINIUM, opacity=None)
        scene.add_cylinder(
            "/twin/pendulum/motor",
            radius=0.0225,
            height=0.02,
            color=_DARK,
            wxyz=_AXIS_Y,
            position=(0.0, -(0.5 * ROD_DEPTH + 0.01), geometry.wheel_distance),
        )
        self._wheel_axis = scene.add_frame(
            "/twin/pendulum/wheel", show_axes=False, position=self._wheel_position()
        )
        self._spin = scene.add_frame("/twin/pendulum/wheel/spin", show_axes=False)
        self._ghost = scene.add_frame("/twin/ghost", show_axes=False, position=self._pivot)
        self._add_body("/twin/ghost", _GHOST, opacity=_GHOST_OPACITY)
        self._add_wheel()
        top = (0.0, 0.0, PIVOT_HEIGHT + geometry.rod_length + 0.08)
        self._status_label = scene.add_label("/twin/status", "", position=top)
        self._lamp = scene.add_icosphere(
            "/twin/lamp", radius=0.012, color=_LAMP_COLORS["disarmed"],
            position=(0.12, -0.07, 0.027),
        )
        self._backend_label = scene.add_label(
            "/twin/backend", backend_label, position=(0.0, 0.075, 0.02)
        )
        self._mode_label = scene.add_label("/twin/mode", "", position=(0.0, 0.075, -0.02))

    @property
    def _pivot(self) -> tuple[float, float, float]:
        return (0.0, 0.0, PIVOT_HEIGHT)

    def _wheel_position(self) -> tuple[float, float, float]:
        g = self._geometry
        return (0.0, g.wheel_offset, g.wheel_distance)

    def _add_stand(self) -> None:
        s = self._scene
        s.add_box("/twin/stand/base", color=_DARK, dimensions=(0.30, 0.20, 0.015),
                  position=(0.0, -0.02, 0.0075))
        post_y = -(0.5 * ROD_DEPTH + 0.03)
        s.add_box("/twin/stand/post", color=_STEEL, dimensions=(0.03, 0.02, PIVOT_HEIGHT),
                  position=(0.0, post_y, 0.5 * PIVOT_HEIGHT))
        s.add_cylinder("/twin/stand/axle", radius=0.006, height=0.05, color=_STEEL,
                       wxyz=_AXIS_Y, position=(0.0, post_y + 0.015, PIVOT_HEIGHT))

    def _add_body(self, parent: str, color: tuple[int, int, int], opacity: float | None) -> None:
        """The bar of a pendulum frame (solid or ghost); the ghost also gets a plain disk."""
        g = self._geometry
        self._scene.add_box(
            f"{parent}/rod",
            color=color,
            opacity=opacity,
            dimensions=(ROD_WIDTH, ROD_DEPTH, g.rod_length),
            position=(0.0, 0.0, 0.5 * g.rod_length - 0.02),
        )
        if opacity is not None:
            self._ghost_disk = self._scene.add_cylinder(
                f"{parent}/disk",
                radius=0.5 * g.wheel_diameter,
                height=g.wheel_thickness,
                color=color,
                opacity=opacity,
                wxyz=_AXIS_Y,
                position=self._wheel_position(),
            )

    def _add_wheel(self) -> None:
        """Disk, hub, spokes on both faces and a red rim marker, sized by the geometry."""
        g = self._geometry
        radius = 0.5 * g.wheel_diameter
        self._disk = self._scene.add_cylinder(
            "/twin/pendulum/wheel/spin/disk", radius=radius, height=g.wheel_thickness,
            color=_ALUMINIUM, wxyz=_AXIS_Y, radial_segments=48,
        )
        self._spokes = []
        for face in (1.0, -1.0):
            for i in range(SPOKES):
                name = f"/twin/pendulum/wheel/spin/spoke_{'ab'[face < 0]}{i}"
                self._spokes.append(self._scene.add_box(name, color=_DARK))
        self._marker = self._scene.add_box("/twin/pendulum/wheel/spin/marker", color=_MARKER)
        self._size_wheel()

    def _size_wheel(self) -> None:
        g = self._geometry
        radius = 0.5 * g.wheel_diameter
        face_y = 0.5 * g.wheel_thickness + 0.0006
        width = max(0.003, 0.08 * radius)
        self._disk.radius = radius
        self._disk.height = g.wheel_thickness
        for index, spoke in enumerate(self._spokes):
            face = 1.0 if index < SPOKES else -1.0
            angle = 2.0 * math.pi * (index % SPOKES) / SPOKES
            spoke.dimensions = (width, 0.001, 0.8 * radius)
            spoke.wxyz = y_rotation(angle)
            # A box's length is along its local z; R_y(angle) maps z to (sin, 0, cos).
            spoke.position = (0.45 * radius * math.sin(angle), face * face_y,
                              0.45 * radius * math.cos(angle))
        self._marker.dimensions = (1.6 * width, g.wheel_thickness + 0.003, 0.12 * radius)
        self._marker.position = (0.0, 0.0, 0.9 * radius)
        self._ghost_disk.radius = radius
        self._ghost_disk.height = g.wheel_thickness

    @property
    def geometry(self) -> TwinGeometry:
        """What is drawn now."""
        return self._geometry

    def set_geometry(self, geometry: TwinGeometry) -> None:
        """Redraw for a new wheel (diameter, thickness) or wheel distance."""
        if geometry == self._geometry:
            return
        self._geometry = geometry
        self._wheel_axis.position = self._wheel_position()
        self._ghost_disk.position = self._wheel_position()
        self._size_wheel()

    def show_pose(self, theta: float, wheel_angle: float, theta_estimate: float | None) -> None:
        """Pendulum at ``theta``, wheel at ``wheel_angle`` (θ_r), ghost at ``theta_estimate`` [rad].

        A ``None`` estimate hides the ghost (no estimator output yet).
        """
        self._pendulum.wxyz = y_rotation(theta)
        self._spin.wxyz = y_rotation(wheel_angle)
        if theta_estimate is None:
            if self._ghost.visible:
                self._ghost.visible = False
            return
        if not self._ghost.visible:
            self._ghost.visible = True
        self._ghost.wxyz = y_rotation(theta_estimate)

    def show_status(self, armed: bool, fault: str | None) -> None:
        """Lamp and label: green when armed, amber when disarmed, red with the reason on a fault."""
        if fault:
            key = ("fault", f"CUT-OFF: {fault}")
        elif armed:
            key = ("armed", "")
        else:
            key = ("disarmed", "DISARMED")
        if key == self._status_key:
            return
        self._status_key = key
        self._lamp.color = _LAMP_COLORS[key[0]]
        self._status_label.text = key[1]
        self._status_label.visible = bool(key[1])

    def show_mode(self, name: str | None) -> None:
        """The controller's mode under the stand ('' when unknown: an old recording)."""
        text = "" if name is None else f"controller: {name}"
        if self._mode_label.text != text:
            self._mode_label.text = text

    @property
    def mode_text(self) -> str:
        """The controller-mode label as shown."""
        return self._mode_label.text

    @property
    def backend_label(self) -> str:
        """The words under the stand."""
        return self._backend_label.text

    def set_backend_label(self, text: str) -> None:
        """The words under the stand saying what is shown (simulated plant, CAN rig, replay)."""
        if self._backend_label.text != text:
            self._backend_label.text = text

    @property
    def status_text(self) -> str:
        """The status label as shown ('' when armed and healthy)."""
        return self._status_key[1] if self._status_key else ""

    @property
    def lamp_state(self) -> str:
        """'armed', 'disarmed' or 'fault'."""
        return self._status_key[0] if self._status_key else "disarmed"


def place_camera(server: viser.ViserServer, geometry: TwinGeometry) -> None:
    """Initial view from the wheel's side, framing the whole pendulum."""
    reach = PIVOT_HEIGHT + geometry.rod_length
    server.initial_camera.position = (0.45 * reach, 1.35 * reach, 0.7 * reach)
    server.initial_camera.look_at = (0.0, 0.0, 0.5 * reach)
    server.initial_camera.up = (0.0, 0.0, 1.0)
