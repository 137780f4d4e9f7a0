"""Panels and session: GUI values reach the tunables; invalid values are rejected and reverted."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import viser

from rwp_twin.control.lqr import design_lqr
from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.link import LoopStatus
from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.session import Session
from rwp_twin.errors import UserError, Warned
from rwp_twin.params import design_study
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import MAX_CPR, Tunables, prepare, tightened_to


class FakeLink:
    """A loop that prepares and keeps tunables like the runtime, and logs commands."""

    def __init__(self, params, backend="sim", dt=1e-3, **limits):
        self.backend = backend
        self.dt = dt
        self.params = params
        self.limits = SafetyLimits.for_params(params, **limits)
        self.max_current = self.limits.max_current
        self.tilt_limit = self.limits.tilt_limit
        # As the runtime's engine does at start: controller limits within the supervisor's.
        self.tunables = tightened_to(prepare(Tunables.defaults(params), params, dt),
                                     self.max_current, self.tilt_limit)
        self.commands: list[tuple[str, float]] = []
        self.refuse: str | None = None
        self.applied = 0

    def apply(self, tunables):
        prepared = prepare(tunables, self.params, self.dt)
        if self.refuse:
            raise UserError(self.refuse)
        self.tunables = prepared
        self.applied += 1
        return prepared

    def command(self, name, value=0.0):
        if self.refuse:
            raise UserError(self.refuse)
        self.commands.append((name, value))
        return f"{name}: ok"

    def estop(self):
        self.commands.append(("estop", 0.0))
        return "e-stop: ok"

    def window(self, seconds):
        return None

    def status(self):
        return LoopStatus(connected=True, backend=self.backend, state="running")

    def changed_elsewhere(self):
        return False

    def close(self):
        pass


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def make_panels(server, backend="sim", **limits):
    link = FakeLink(design_study(), backend=backend, **limits)
    session = Session(link)
    switched = []
    panels = Panels(server.gui, session, lambda name: switched.append(name) or f"now {name}")
    return link, session, panels


def test_bias_slider_reaches_the_tunables(server):
    link, _, panels = make_panels(server)
    panels.inputs["bias"].value = 0.01
    assert link.tunables.tunables.sensor_bias == 0.01
    assert not panels.guards["sensors"].status.rejected
    assert "−δ·k1/k3" in panels.guards["sensors"].status.text


def test_out_of_range_bias_is_rejected_and_reverted(server):
    link, _, panels = make_panels(server)
    panels.inputs["bias"].value = 0.01
    panels.inputs["bias"].value = 0.5  # viser does not clamp: the slider accepts it
    assert panels.inputs["bias"].value == 0.01
    assert link.tunables.tunables.sensor_bias == 0.01
    status = panels.guards["sensors"].status
    assert status.rejected and "bias δ: 0.5 rad is outside [-0.1, 0.1] rad" in status.text


def test_diameter_redesigns_the_controller(server):
    _link, session, panels = make_panels(server)
    before = session.gains
    panels.inputs["diameter"].value = 0.15
    params = session.params
    assert params.flywheel.diameter == 0.15
    expected_mass = 2698.9 * 0.020 * math.pi * 0.075**2
    assert params.flywheel.total_mass == pytest.approx(expected_mass)
    np.testing.assert_allclose(session.gains, design_lqr(params, None, None, dt=1e-3))
    assert not np.allclose(session.gains, before)
    assert f"{expected_mass:.3f} kg" in panels.flywheel_text.content
    assert f"{session.gains[0]:.4g}" in panels.controller_text.content
    # The sizing curve marks exactly this wheel.
    curve = session.sizing()
    assert curve.current_diameter == pytest.approx(0.15)
    assert panels.sizing_plot.data[3][curve.current_index] == curve.current_nonlinear


def test_material_outside_the_options_is_rejected(server):
    link, _session, panels = make_panels(server)
    panels.inputs["material"].value = "unobtainium"
    assert panels.inputs["material"].value == "aluminium"
    assert "not one of aluminium" in panels.guards["flywheel"].status.text
    assert link.applied == 0


def test_unstabilisable_q_is_rejected(server):
    link, session, panels = make_panels(server)
    k = session.gains
    panels.inputs["q"].value = (1.0, 1.0, 0.0)  # the wheel speed mode left unweighted
    assert session.gains == k
    assert panels.inputs["q"].value == pytest.approx(tuple(link.tunables.tunables.Q))
    status = panels.guards["controller"].status
    assert status.rejected and "LQR: no solution" in status.text


def test_direct_gains_must_stabilise(server):
    link, session, panels = make_panels(server)
    panels.inputs["gain_mode"].value = "direct K"
    assert link.tunables.tunables.K == pytest.approx(session.gains)
    panels.inputs["k"].value = (1.0, 1.0, 1.0)  # wrong sign: pushes the pendulum over
    status = panels.guards["controller"].status
    assert status.rejected and "is unstable at 1000 Hz under zero-order hold" in status.text
    in_force = session.gains
    panels.inputs["k"].value = (1e308, 1e308, 1e308)  # probe: a traceback, no revert, no toast
    assert status.rejected and "K direct[0]: 1e+308 is outside" in status.text
    assert panels.inputs["k"].value == pytest.approx(in_force)
    good = tuple(1.2 * g for g in session.gains)
    panels.inputs["k"].value = good
    assert session.gains == pytest.approx(good)


def test_current_limit_cannot_exceed_the_safety_clamp(server):
    link, _session, panels = make_panels(server)
    panels.inputs["current_limit"].value = 9.0
    assert "9 A is looser than the supervisor's 5 A" in panels.guards["controller"].status.text
    panels.inputs["current_limit"].value = 3.0
    assert link.tunables.controller.max_current == 3.0
    panels.inputs["current_limit"].value = 0.0
    assert "outside [0.001, 5] A" in panels.guards["controller"].status.text


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("current_limit", r"^current limit: \S+e-32\d A is outside \[0\.001, 5\] A$"),
        ("tilt_cutoff", r"^tilt cut-off: \S+e-32\d rad is outside \[0\.001, 0\.3\] rad$"),
        ("r", r"^R: \S+e-32\d is outside \[1e-06, 1e\+06\]$"),
    ],
)
def test_denormal_limits_and_weights_are_refused(server, name, reason):
    """Probe: 1e-320 over the websocket was accepted, after which no dashboard could attach."""
    link, _session, panels = make_panels(server)
    before = link.tunables
    panels.inputs[name].value = 1e-320
    assert re.match(reason, panels.guards["controller"].status.text)
    assert link.tunables == before


def test_a_loop_with_tiny_limits_still_gets_a_dashboard(server):
    """Probe: serve attaching to `run --max-current 0.05 --tilt-limit 0.005` died (a GUI
    number's initial value outside its range)."""
    _link, _session, panels = make_panels(server, max_current=0.05, tilt_limit=0.005)
    limit, tilt = panels.inputs["current_limit"], panels.inputs["tilt_cutoff"]
    assert limit.min <= limit.value == 0.05 <= limit.max
    assert tilt.min <= tilt.value == 0.005 <= tilt.max
    # The reset tilt is bounded by the tilt cut-off and by what 0.05 A can still catch.
    reset = panels.inputs["reset_tilt"]
    assert abs(reset.value) <= _session.reset_tilt_bound() <= 0.005


def test_the_supervisors_limits_bound_the_controllers(server):
    """A rig that tightens the supervisor (3 A, 0.2 rad) tightens the dashboard's bounds."""
    link, session, panels = make_panels(server, max_current=3.0, tilt_limit=0.2)
    limit, tilt = panels.inputs["current_limit"], panels.inputs["tilt_cutoff"]
    assert (limit.max, tilt.max) == (3.0, 0.2)
    assert (limit.value, tilt.value) == (3.0, 0.2)
    assert "|I| ≤ 3 A, |θ| ≤ 0.2 rad, |θ̇r| ≤ 500 rad/s" in panels.controller_text.content
    status = panels.guards["controller"].status
    limit.value = 4.0  # the motor could take it; the supervisor would clamp it anyway
    assert limit.value == 3.0 and "looser than the supervisor's 3 A" in status.text
    tilt.value = 0.25
    assert tilt.value == 0.2 and "looser than the supervisor's 0.2 rad" in status.text
    limit.value, tilt.value = 2.5, 0.15  # tightening is fine
    assert (link.tunables.controller.max_current, link.tunables.controller.tilt_limit) == (
        2.5, 0.15)
    with pytest.raises(UserError, match=r"reset tilt θ0: 0\.25 rad is outside"):
        session.command("reset", 0.25)


def test_estimator_options_are_checked_by_the_estimator(server):
    link, _session, panels = make_panels(server)
    panels.inputs["alpha"].value = 0.4  # α must lie in (1/2, 1) for a 2nd-order HOMD
    assert panels.guards["estimators"].status.rejected
    assert dict(link.tunables.tunables.estimator_options).get("alpha", 0.75) == 0.75
    panels.inputs["alpha"].value = 0.8
    assert dict(link.tunables.tunables.estimator_options)["alpha"] == 0.8
    panels.inputs["estimator"].value = "constant-gain"
    assert link.tunables.tunables.estimator == "constant-gain"
    assert not panels.inputs["alpha"].visible and panels.inputs["observer_gains"].visible


def test_loop_refusal_reverts_the_input(server):
    link, _session, panels = make_panels(server)
    link.refuse = "loop says no"
    panels.inputs["noise"].value = 0.001
    assert panels.inputs["noise"].value == 0.0
    assert panels.guards["sensors"].status.text == "loop says no"


def test_simulation_settings_are_refused_on_the_rig(server):
    link, _session, panels = make_panels(server, backend="can")
    assert panels.inputs["bias"].disabled
    panels.inputs["bias"].value = 0.01  # a browser could still send it
    assert link.tunables.tunables.sensor_bias == 0.0
    assert "CAN rig's hardware is real" in panels.guards["sensors"].status.text


def test_encoder_resolution_reaches_the_tunables(server):
    link, _session, panels = make_panels(server)
    pendulum, wheel = panels.inputs["pendulum_cpr"], panels.inputs["wheel_cpr"]
    assert (pendulum.value, wheel.value) == (10000, 48)  # design_study's [sensors]
    status = panels.guards["sensors"].status
    pendulum.value = 4096
    assert link.tunables.tunables.pendulum_cpr == 4096
    step = 2 * math.pi / 4096
    assert status.text == f"pendulum encoder: 4096 counts/rev, a step of {step:.3g} rad"
    wheel.value = 0
    assert link.tunables.tunables.wheel_cpr == 0
    assert status.text == "wheel encoder: ideal (no rounding)"


@pytest.mark.parametrize(
    ("counts", "reason"),
    [
        (10.5, "must be a whole number, got 10.5"),
        (-1, "-1 is outside [0, 16777216]"),
        (MAX_CPR + 1, "16777217 is outside [0, 16777216]"),
        (float("nan"), "must be finite"),
    ],
)
def test_invalid_encoder_resolution_is_rejected_and_reverted(server, counts, reason):
    link, _session, panels = make_panels(server)
    panels.inputs["wheel_cpr"].value = counts
    assert panels.inputs["wheel_cpr"].value == 48
    assert link.tunables.tunables.wheel_cpr == 48 and link.applied == 0
    status = panels.guards["sensors"].status
    assert status.rejected and status.text.startswith("wheel encoder [counts/rev]: ")
    assert reason in status.text


def test_encoder_resolution_is_read_only_on_the_rig(server):
    link, _session, panels = make_panels(server, backend="can")
    assert panels.inputs["pendulum_cpr"].disabled and panels.inputs["wheel_cpr"].disabled
    assert "its real encoders decide bias, noise and resolution" in panels.sensors_text.content
    panels.inputs["pendulum_cpr"].value = 4096  # a browser could still send it
    assert panels.inputs["pendulum_cpr"].value == 10000
    assert link.tunables.tunables.pendulum_cpr == 10000 and link.applied == 0
    assert "the CAN rig's real encoders decide it" in panels.guards["sensors"].status.text


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("homd_gains", (1e308, 1e308), r"gains\[0\]: 1e\+308 is outside \[-1e\+06, 1e\+06\]"),
        ("bias_gain", -1e308, r"bias_gain: -1e\+308 is outside \[-1e\+06, 1e\+06\]"),
    ],
)
def test_estimator_gains_are_bounded(server, name, value, reason):
    """Probe: HOMD k = 1e308 or L = −1e308 was accepted; θ̂ became NaN while "armed"."""
    link, _session, panels = make_panels(server)
    before = link.tunables
    shown = panels.inputs[name].value
    panels.inputs[name].value = value
    status = panels.guards["estimators"].status
    assert status.rejected and re.search(reason, status.text)
    assert link.tunables == before and panels.inputs[name].value == shown



def test_disturbance_inputs_are_bounded_by_what_the_configuration_survives(server):
    """The design study's 5 A clamp holds 0.048 rad: a reset tilt or a kick beyond what it
    survives is refused with the reason, and the numbers offer only the survivable range.
    A bias beyond it (δ = 0.02 rad, the probe's topple) is a fact of the sensor: it is
    applied, and the status line says, before the pendulum falls, that it will."""
    link, session, panels = make_panels(server)
    env = session.envelope()
    slider = panels.inputs["bias"]
    assert env.bias < 0.02 <= slider.max and slider.min == -slider.max
    assert f"|δ| ≤ {env.bias:.3g} rad is ridden out" in slider.hint
    # No browser-side bound (it clamped silently): the hint states it, the click clamps.
    assert panels.inputs["reset_tilt"].max is None and panels.inputs["kick_impulse"].max is None
    assert f"|θ0| ≤ {math.floor(env.tilt * 1000) / 1000:g} rad" in panels.inputs["reset_tilt"].hint
    assert abs(panels.inputs["reset_tilt"].value) <= env.tilt
    assert f"**{env.holdable_tilt:.3g} rad**: the most tilt" in panels.envelope_text.content
    status = panels.guards["sensors"].status
    slider.value = 0.5 * env.bias
    assert not status.rejected and status.warning == ""
    assert link.tunables.tunables.sensor_bias == 0.5 * env.bias
    slider.value = 0.02
    assert not status.rejected and link.tunables.tunables.sensor_bias == 0.02
    assert status.warning.startswith("bias δ: 0.02 rad may topple the pendulum")
    assert f"known to ride out |δ| ≤ {env.bias:.3g} rad" in status.warning
    assert status.text.startswith("δ = 0.02 rad: expect θ̇r")
    with pytest.raises(UserError, match=r"reset tilt θ0: 0\.04 rad may topple"):
        session.command("reset", 0.04)
    with pytest.raises(UserError, match=r"kick impulse: 0\.045 N·m·s may topple"):
        session.command("kick", 0.045)
    session.command("reset", 0.5 * env.tilt)
    assert link.commands[-1] == ("reset", 0.5 * env.tilt)


class _Client:
    """Stands for the browser that sent a change: records its toasts."""

    def __init__(self) -> None:
        self.toasts: list[dict] = []

    def add_notification(self, **toast) -> None:
        self.toasts.append(toast)


def _sent_by(client: _Client, handle, value) -> None:
    """``value`` arriving from ``client``'s browser, through viser's own update callbacks."""
    handle._impl.value = value  # what viser stores before it runs the callbacks
    for callback in handle._impl.update_cb:
        callback(viser.GuiEvent(client=client, client_id=1, target=handle))


def test_a_warned_change_is_applied_and_the_sender_gets_a_yellow_toast(server):
    status = StatusLine(server.gui)
    guard = Guard(status)
    slider = server.gui.add_slider("warned", min=0.0, max=1.0, step=0.1, initial_value=0.0)
    applied = []
    guard.bind(slider, lambda v: applied.append(v) or (
        Warned(f"x = {v:g}", "it will topple") if v > 0.5 else f"x = {v:g}"))
    client = _Client()
    _sent_by(client, slider, 0.3)
    assert status.text == "x = 0.3" and status.warning == "" and client.toasts == []
    _sent_by(client, slider, 0.8)
    assert applied == [0.3, 0.8] and slider.value == 0.8 and not status.rejected
    assert status.text == "x = 0.8" and status.warning == "it will topple"
    assert [(t["color"], t["body"]) for t in client.toasts] == [("yellow", "it will topple")]
    _sent_by(client, slider, 0.2)  # the next plain change clears the warning
    assert status.warning == "" and len(client.toasts) == 1


def test_lowering_the_current_limit_narrows_the_bounds(server):
    _link, session, panels = make_panels(server)
    before = session.envelope()
    panels.inputs["current_limit"].value = 2.5
    after = session.envelope()
    assert after.holdable_tilt < before.holdable_tilt and after.tilt < before.tilt
    assert abs(panels.inputs["reset_tilt"].value) <= after.tilt
    bound = math.floor(after.tilt * 1000) / 1000
    assert f"|θ0| ≤ {bound:g} rad" in panels.inputs["reset_tilt"].hint


def test_the_parameters_dropdown_switches_preset_through_the_dashboard(server):
    link = FakeLink(design_study())
    asked = []
    panels = Panels(server.gui, Session(link), lambda name: f"now {name}",
                    lambda name: asked.append(name) or f"restarting on {name}")
    params = panels.inputs["parameters"]
    assert params.value == "design-study" and "rig" in params.options
    params.value = "rig"
    assert asked == ["rig"] and "restarting on rig" in panels.guards["plant"].status.text
    params.value = "nonsense"
    assert panels.guards["plant"].status.rejected and params.value == "rig"


def test_the_first_browser_sees_the_pendulum_caught_from_the_opening_tilt():
    from rwp_twin.dashboard.app import OPENING_TILT, Dashboard
    from rwp_twin.params import rig

    link = FakeLink(rig())
    board = Dashboard(link, port=0, opening_tilt=OPENING_TILT)
    try:
        assert OPENING_TILT <= board.session.envelope().tilt  # the rig rides it out
        board._open_with_a_catch()
        board._open_with_a_catch()  # a second browser changes nothing
        assert link.commands == [("reset", OPENING_TILT), ("arm", 0.0)]
    finally:
        board.stop()


def _click(handle) -> None:
    """Run a button's click callbacks as viser does for a browser's click."""
    for callback in handle._impl.update_cb:
        callback(viser.GuiEvent(client=None, client_id=None, target=handle))


@pytest.mark.parametrize("rig_file, key", [
    ("hardware/authors-rig-epos2.toml", "watchdog_timeout = 0"),
    (None, None),
    ("hardware/emulated-odrive.toml", None),
])
def test_arming_a_rig_without_a_drive_side_watchdog_says_so_loudly(server, rig_file, key):
    """Issue 23, K2: the shipped EPOS2 rig has no drive-side watchdog (by design); a loop
    killed while armed leaves the last current on the drive, so the page says so at arm
    time (status line and toast) and for as long as the Plant folder shows that rig."""
    from pathlib import Path

    link = FakeLink(design_study(), backend="can")
    root = Path(__file__).resolve().parents[1]
    link.rig_file = None if rig_file is None else str(root / rig_file)
    panels = Panels(server.gui, Session(link), lambda name: f"now {name}")
    _click(panels.inputs["button_arm"])
    status = panels.guards["plant"].status
    assert ("arm", 0.0) in link.commands and not status.rejected
    if key is None:
        assert status.warning == "" and panels.watchdog_warning == ""
        return
    assert "No drive-side watchdog" in status.warning and key in status.warning
    assert "keeps the last current" in status.warning
    panels.show_status(LoopStatus(connected=True, backend="can", mode="armed"))
    assert "**⚠ no drive-side watchdog" in panels.connection.content


def test_the_width_sent_again_after_a_rebuild_is_the_width_last_chosen(server, monkeypatch):
    """The width re-sends after a rebuild (viser's client may keep a replaced panel at ~300 px)
    send the width the server chose last, not the default: a narrowing in those seconds stays
    (a fresh-clone CI run saw the charts go back to 460 px after ``set_width(290)``)."""
    import time

    from rwp_twin.dashboard import app
    from rwp_twin.params import rig

    monkeypatch.setattr(app, "REBUILT_WIDTH_AGAIN_S", (0.3, 0.6))
    board = app.Dashboard(FakeLink(rig()), port=0)
    try:
        sent: list[float] = []
        board.attach(board.link)
        panel = board.plots_panel
        real = panel.set_width
        monkeypatch.setattr(panel, "set_width", lambda width: (sent.append(width), real(width)))
        board.set_plots_width(290)
        deadline = time.monotonic() + 30.0  # two re-sends due within 0.6 s; a loaded machine
        while len(sent) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sent == [290.0, 290.0, 290.0], f"widths sent after the rebuild: {sent}"
        for bad in (0, -5, math.nan, math.inf, "wide"):
            with pytest.raises(UserError, match="plots panel's width"):
                board.set_plots_width(bad)
    finally:
        board.stop()
