"""Issue 22 without a browser: the banner's content, a failed switch, the resets, the clamp,
the numbers (poles, budget), what Use for the twin carries over, the limit-cycle measure.

The browser tests (test_dashboard_truth_browser.py) show these in the page; here each is
checked against its own arithmetic or against the link's log of commands.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser

from rwp_twin.checks import spectral_radius
from rwp_twin.dashboard import app
from rwp_twin.dashboard.angles import wrapped, wrapped_series
from rwp_twin.dashboard.carry import carry_over
from rwp_twin.dashboard.health import assess, banner_html
from rwp_twin.dashboard.launch import DASHBOARD_ESTIMATOR, LoopRequest
from rwp_twin.dashboard.limit_cycle import CYCLE_THETA, measure
from rwp_twin.dashboard.link import LoopStatus
from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.readouts import closed_loop_poles, settling_time, tilt_budget
from rwp_twin.dashboard.session import HANGING, Session
from rwp_twin.errors import UserError, Warned
from rwp_twin.params import design_study, rig
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables
from tests.test_dashboard_panels import FakeLink


class ArmedLink(FakeLink):
    """A FakeLink whose supervisor is armed until a reset, and armed again by an arm."""

    def __init__(self, params, **kwargs):
        super().__init__(params, **kwargs)
        self.armed = True

    def command(self, name, value=0.0):
        report = super().command(name, value)
        if name == "reset":
            self.armed = False
        elif name == "arm":
            self.armed = True
        return report

    def status(self):
        return LoopStatus(connected=True, backend=self.backend, state="running",
                          mode="armed" if self.armed else "disarmed")


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


# --- item 1 ---------------------------------------------------------------------------------


def test_the_banner_names_each_standing_problem_and_the_badge_the_mode():
    dead = assess(LoopStatus(connected=False, backend="sim", state="dead", detail="pid 7"))
    assert dead.badge == "NO LOOP" and not dead.arm_useful
    assert dead.problems[0].startswith("The loop process has died (pid 7)")
    silent = assess(LoopStatus(connected=False, backend="sim", state="running",
                               detail="no new reading for 1.2 s"))
    assert "stale" in silent.problems[0] and "1.2 s" in silent.problems[0]
    armed = assess(LoopStatus(connected=True, backend="sim", state="running", mode="armed"))
    assert armed.badge == "ARMED" and armed.problems == () and not armed.arm_useful
    idle = assess(LoopStatus(connected=True, backend="sim", state="running"), "switch failed")
    assert idle.badge == "DISARMED" and idle.arm_useful and idle.problems == ("switch failed",)
    tripped = assess(LoopStatus(connected=True, backend="sim", state="running",
                                fault="tilt: 0.31 rad"))
    assert any("tripped: tilt: 0.31 rad" in p for p in tripped.problems)
    assert banner_html(()) == "" and "&lt;b&gt;" in banner_html(("<b>",))  # escaped


class _Board:
    """The part of a Dashboard a switch touches."""

    def __init__(self) -> None:
        self.link = type("L", (), {"backend": "sim", "process": object()})()
        self.failed: list[str] = []
        self.attached: list[object] = []
        self.server = type("S", (), {"get_clients": lambda self: {}})()

    def fail(self, message: str) -> None:
        self.failed.append(message)

    def attach(self, link: object) -> None:
        self.attached.append(link)


def test_a_switch_whose_fallback_fails_too_says_so_and_that_no_loop_runs(monkeypatch, tmp_path):
    """The reproduction of item 1: `--record DIR` with DIR written by the first loop made
    the CAN start and the fallback fail, in a thread whose traceback only stderr saw."""
    def refuse(request, backend):
        raise UserError(f"{request.record}: already exists and is not an empty directory")

    monkeypatch.setattr(app, "stop_owned", lambda link: None)
    monkeypatch.setattr(app, "start", refuse)
    switcher = app.BackendSwitcher(LoopRequest(params=rig(), record=tmp_path / "rec"))
    board = _Board()
    switcher._switch(board, "can")  # type: ignore[arg-type]
    assert board.attached == [] and len(board.failed) == 1
    assert board.failed[0].startswith("Switching to the CAN rig failed")
    assert "restarting the simulated plant failed too" in board.failed[0]
    assert board.failed[0].endswith("no loop runs. Restart `rwp-twin serve`.")

    monkeypatch.setattr(app, "start", lambda request, backend: (
        refuse(request, backend) if backend == "can" else f"link on {backend}"))
    board = _Board()
    switcher._switch(board, "can")  # type: ignore[arg-type]
    assert board.attached == ["link on sim"]
    assert board.failed[0].endswith("back on the simulated plant.")


def test_a_restart_records_into_a_fresh_folder(tmp_path):
    record = tmp_path / "rec"
    switcher = app.BackendSwitcher(LoopRequest(params=rig(), record=record))
    assert switcher._fresh_record().record == record  # not there yet: the folder asked for
    record.mkdir()
    (record / "meta.json").write_text("{}")
    assert switcher._fresh_record().record == tmp_path / "rec-2"
    (tmp_path / "rec-2").mkdir()
    (tmp_path / "rec-2" / "meta.json").write_text("{}")
    assert switcher._fresh_record().record == tmp_path / "rec-3"


# --- item 2 ---------------------------------------------------------------------------------


def test_reset_re_arms_what_was_armed_and_reset_to_hanging_says_it_disarms():
    link = ArmedLink(rig())
    session = Session(link)
    report = session.command("reset", 0.01)
    assert link.commands[-2:] == [("reset", 0.01), ("arm", 0.0)] and link.armed
    assert "armed again" in report
    report = session.reset_to("hanging")
    assert link.commands[-1] == ("reset", HANGING) and "disarmed" in report
    assert -math.pi < HANGING < math.pi and math.pi - HANGING < 1e-6
    link.armed = False
    session.reset_to("upright")
    assert link.commands[-1] == ("reset", 0.0) and not link.armed  # it was not armed
    with pytest.raises(UserError, match="reset to hanging: the CAN rig"):
        Session(FakeLink(rig(), backend="can")).reset_to("hanging")
    rig_link = ArmedLink(rig(), backend="can")  # a real rig is never armed by a Reset
    report = Session(rig_link).command("reset", 0.0)
    assert isinstance(report, Warned) and "press Arm" in report.warning
    assert rig_link.commands == [("reset", 0.0)] and not rig_link.armed


def test_a_typed_reset_tilt_beyond_the_bound_is_clamped_and_the_report_says_so(server):
    link = FakeLink(rig())
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    panels.inputs["reset_tilt"].value = 3.14  # the browser no longer clamps it
    bound = math.floor(session.reset_tilt_bound() * 1000) / 1000
    report = panels._command("reset")()
    assert isinstance(report, Warned)
    assert report.warning.startswith(f"reset tilt θ0 3.14 rad was clamped to {bound:g} rad")
    assert link.commands[-1] == ("reset", bound) and panels.inputs["reset_tilt"].value == bound


# --- item 4 ---------------------------------------------------------------------------------


def test_angles_are_wrapped_into_minus_pi_pi():
    assert wrapped(4 * math.pi + 0.01) == pytest.approx(0.01, abs=1e-12)
    assert wrapped(-math.pi) == math.pi and wrapped(12 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(wrapped(math.nan))
    series = wrapped_series(np.array([6.284, 37.699, 3.1, 3.2, -math.pi]))
    assert series[0] == pytest.approx(6.284 - 2 * math.pi)
    assert series[1] == pytest.approx(37.699 - 12 * math.pi)
    assert series[2] == pytest.approx(3.1) and math.isnan(series[3])  # the jump across π
    assert series[4] == pytest.approx(math.pi) or math.isnan(series[4])
    assert np.nanmax(np.abs(series)) <= math.pi


# --- item 6 ---------------------------------------------------------------------------------


def test_use_for_the_twin_keeps_q_r_and_lists_a_dropped_wheel():
    old, new = rig(), design_study()
    old_defaults = Tunables.defaults(old, estimator=DASHBOARD_ESTIMATOR)
    edited = old_defaults.replace(Q=(2.0, 1.0, 0.5), R=0.5, noise_std=1e-4,
                                  flywheel={"diameter": 0.15, "thickness": 0.005,
                                            "density": 2700.0, "mass": None, "inertia": None})
    limits = SafetyLimits.for_params(new)
    new_defaults = Tunables.defaults(new, estimator=DASHBOARD_ESTIMATOR)
    carried = carry_over(edited, old_defaults, new_defaults, new, 1000.0, limits.max_current,
                         limits.tilt_limit)
    assert carried.tunables.Q == (2.0, 1.0, 0.5) and carried.tunables.R == 0.5
    assert carried.tunables.noise_std == 1e-4 and carried.tunables.flywheel == ()
    assert {"Q", "R", "noise σ"} <= set(carried.kept)
    assert any(d.startswith("wheel edit (D = 0.15 m)") for d in carried.dropped)
    assert "kept your" in carried.summary() and "discarded: wheel edit" in carried.summary()
    unchanged = carry_over(old_defaults, old_defaults, old_defaults, old, 1000.0, 5.0, 0.3)
    assert unchanged.summary() == "" and unchanged.tunables == old_defaults


def test_the_limit_cycle_measure_reads_peak_to_peak_and_frequency():
    t = np.arange(0.0, 20.0, 1e-3)
    theta = 0.004 * np.sin(2 * math.pi * 0.8 * t) + 0.001
    wheel = 1.5 * np.cos(2 * math.pi * 0.8 * t)
    cycle = measure(t, theta, wheel)
    assert cycle.theta_pp == pytest.approx(0.008, rel=1e-3)
    assert cycle.wheel_pp == pytest.approx(3.0, rel=1e-3)
    assert cycle.frequency == pytest.approx(0.8, rel=1e-2) and cycle.cycling
    settled = measure(t, 1e-4 * np.exp(-t), 0 * t)
    assert settled.theta_pp < CYCLE_THETA and not settled.cycling
    fell = measure(t, np.where(t > 15, np.inf, 0.0), 0 * t)
    assert fell.cycling


# --- item 7 ---------------------------------------------------------------------------------


def test_the_poles_are_those_of_the_sampled_loop_and_the_settling_time_the_slowest():
    params = rig()
    session = Session(FakeLink(params))
    gains = session.gains
    poles = closed_loop_poles(params, gains, 1000.0)
    # |z| = e^(Re s·T): the largest is the spectral radius checks.stable_gains judges by.
    assert math.exp(poles.real.max() / 1000.0) == pytest.approx(
        spectral_radius(params.a1, params.b1, params.b2, gains, 1e-3), rel=1e-9)
    assert settling_time(poles) == pytest.approx(4.0 / -poles.real.max())
    assert settling_time(np.array([0.1 + 0j])) == math.inf


def test_the_tilt_budget_lists_the_four_figures_smallest_first():
    text = tilt_budget(caught=0.0787, holdable=0.139, max_current=2.0, cutoff=0.3,
                       supervisor_cutoff=0.3, recoverable=0.996)
    positions = [text.index(f"**{v} rad**") for v in ("0.0787", "0.139", "0.3", "0.996")]
    assert positions == sorted(positions) and text.count(" rad**") == 4
    assert "1. **0.0787 rad**: the largest reset tilt" in text


def test_a_change_clears_the_other_folders_stale_lines_and_reset_to_preset(server):
    link = FakeLink(rig())
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    panels.inputs["thickness"].value = round(session.thickness + 0.001, 4)
    assert "K = " in panels.guards["flywheel"].status.text
    panels.inputs["r"].value = 0.5
    assert panels.guards["flywheel"].status.text == ""  # its K is no longer the one in force
    assert "R = 0.5" in panels.guards["controller"].status.text
    assert "closed-loop poles" in panels.controller_text.content
    report = panels._reset_to_preset()
    assert session.tunables.R == Tunables.defaults(rig()).R and not session.tunables.flywheel
    assert panels.inputs["r"].value == session.tunables.R and "defaults" in report


def test_the_diameter_takes_four_decimals(server):
    """The rig's wheel is the disk of D = 0.1689 m: shown as 0.1689 (it was 0.169), and a
    typed four-decimal diameter is the one applied."""
    session = Session(FakeLink(rig()))
    panels = Panels(server.gui, session, lambda name: name)
    assert panels.inputs["diameter"].value == 0.1689
    panels.inputs["diameter"].value = 0.1523
    assert dict(session.tunables.flywheel)["diameter"] == 0.1523
    assert panels.inputs["diameter"].value == 0.1523 and panels.inputs["diameter"].step == 0.0001
