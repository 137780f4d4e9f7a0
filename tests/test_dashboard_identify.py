"""The dashboard's Identify folder and Replay-tab estimator, server side (no browser).

The fit is the project's (rwp_twin.identify.fit) on the shipped authors' logs; what is
checked here is what the dashboard adds: the choice of logs, the fit off viser's callback
threads, the constants table, the traces per file, *Use for the twin* handing the
identified parameters and plant options to the loop restart, and the replay estimator
re-running with every gain change and refusing bad gains.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import viser
from test_dashboard_panels import FakeLink

from rwp_twin.dashboard.identify_panel import (
    SHIPPED_LOGS,
    IdentifyPanel,
    IdentifyState,
    identify_logs,
    split_paths,
)
from rwp_twin.dashboard.replay_estimator import (
    REPLAY_ESTIMATORS,
    ReplayEstimator,
    estimate_log,
    option_defaults,
)
from rwp_twin.dashboard.session import Session
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.identify.fit import fit
from rwp_twin.identify.logs import read_log, read_logs
from rwp_twin.identify.offline import compare, run_estimator
from rwp_twin.identify.physical import lumped_of, params_of
from rwp_twin.params import rig

CHIRP_A = str(SHIPPED_LOGS / "chirp-a.csv")
CHIRP_B = str(SHIPPED_LOGS / "chirp-b.csv")
VISE = str(SHIPPED_LOGS / "vise-constant-0.5a.csv")


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _wait(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (the fit runs on a "
                         "thread of its own; a loaded machine may need longer)")


def test_the_dashboard_fit_is_the_identify_fit():
    found = identify_logs([CHIRP_A, VISE], rig())
    logs = read_logs([CHIRP_A, VISE])
    expected = fit(logs, lumped_of(rig()))
    assert found.lumped == expected.lumped  # same code path, same numbers
    assert found.params == params_of(expected.lumped, rig())
    assert [f.kind for f in found.files] == ["free-swing", "clamped"]
    chirp = found.files[0]
    assert chirp.t[0] == 0.0 and len(chirp.t) == len(logs[0].t)
    assert chirp.theta_rms == pytest.approx(
        float(np.sqrt(np.mean((chirp.theta_predicted - chirp.theta) ** 2))), rel=1e-12)
    assert chirp.theta_rms < 0.02  # docs/identification.md: 0.0077 rad on chirp-a
    options = found.plant_options()
    assert options["coulomb_wheel"] > 0 and 0.004 < options["current_lag"] < 0.008


def test_bad_choices_get_one_line_each(tmp_path):
    with pytest.raises(UserError, match="choose logs"):
        identify_logs([], rig())
    with pytest.raises(UserError, match="no such file"):
        identify_logs([str(tmp_path / "missing.csv")], rig())
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="not a regular file"):
        identify_logs([str(fifo)], rig())  # refused without opening it (it would block)
    bad = tmp_path / "bad.csv"
    bad.write_text("time(s),reference current(A),current(A),rw angle(rad),pendulum angle(rad)\n"
                   "0,0,0,0,0\n")
    with pytest.raises(UserError, match=r"bad\.csv: only one data row"):
        identify_logs([str(bad)], rig())
    assert split_paths(" a.csv ; ;b dir/ ") == ["a.csv", "b dir/"]


def test_the_folder_fits_off_the_callback_thread_and_uses_the_result(server):
    link = FakeLink(rig())
    used = []
    state = IdentifyState()
    panel = IdentifyPanel(server.gui, Session(link), state, None,
                          lambda params, options, label: used.append((params, options))
                          or f"restarting on {label}")
    assert "a1 = 49.864" in panel.twin.content and panel.use_button.disabled
    panel.paths.value = f"{CHIRP_A}; {VISE}"
    try:
        report = panel.start_fit()
        assert report.startswith("fitting chirp-a.csv, vise-constant-0.5a.csv")
        assert not panel.cancel_button.disabled
        # A second Fit supersedes the first (whose outcome, if it comes, is dropped).
        assert panel.start_fit().endswith("(the fit before it was cancelled)")
        _wait(lambda: state.found is not None and not state.running, 120, "the fit")
        # The fit ran in a worker process, not in this one (whose E-STOP it would delay).
        assert state.worker.jobs_started >= 1 and state.worker.pid not in (None, os.getpid())
        assert panel.cancel_button.disabled
        with pytest.raises(UserError, match="no fit is running"):
            panel.cancel_fit()
    finally:
        state.worker.close()
    text = panel.constants.content
    assert "| a1 | 48." in text and "± " in text and "current lag" in text
    assert panel.file.options == ("chirp-a.csv", "vise-constant-0.5a.csv")
    theta = panel.theta_plot.data
    assert panel.theta_plot.visible and len(theta[0]) <= 601 and theta[0][-1] > 9.9
    panel.file.value = "vise-constant-0.5a.csv"
    assert "showing vise" in panel.guard.status.text
    assert not panel.use_button.disabled
    panel.use_for_twin()
    params, options = used[0]
    assert params == state.found.params and options == state.found.plant_options()
    assert params.a1 == pytest.approx(state.found.lumped.a1, rel=1e-9)
    assert state.used is state.found


def test_clamped_logs_alone_say_what_they_cannot_identify(server):
    found = identify_logs([VISE], rig())
    from rwp_twin.dashboard.identify_panel import constants_markdown

    text = constants_markdown(found, rig())
    for name in ("a1", "b1", "pendulum_viscous", "pendulum_coulomb"):
        assert f"| {name} |" in text
        row = next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
        assert "not identifiable" in row


def test_use_for_the_twin_needs_a_fit_and_a_loop_to_restart(server):
    state = IdentifyState()
    panel = IdentifyPanel(server.gui, Session(FakeLink(rig())), state, None, None)
    with pytest.raises(UserError, match="fit first"):
        panel.use_for_twin()
    state.found = identify_logs([CHIRP_A], rig())
    with pytest.raises(UserError, match="cannot restart the loop"):
        panel.use_for_twin()


def test_the_replay_estimator_is_what_estimate_runs():
    log = read_log(CHIRP_B)
    mine = estimate_log(log, rig(), "homd", {"gains": (7.0, 12.0)})
    estimator = make_estimator("homd", rig(), float(np.median(np.diff(log.t))), gains=(7.0, 12.0))
    theirs = compare(log, run_estimator(log, estimator))
    assert np.array_equal(mine["theta_dot_hat"], theirs["theta_dot_hat"], equal_nan=True)
    assert mine["theta_dot_rms"] == theirs["theta_dot_rms"] < 0.2
    assert "true" not in REPLAY_ESTIMATORS
    assert option_defaults("homd-bias")["bias_gain"] == -0.033
    from rwp_twin.dashboard.replay_estimator import SETTLE
    from rwp_twin.identify.offline import DEFAULT_SETTLE

    assert SETTLE == DEFAULT_SETTLE


def test_the_replay_estimator_reruns_on_every_gain_change(server):
    panel = ReplayEstimator(server.gui, rig, lambda: None)
    panel.path.value = CHIRP_B
    panel.load_and_run()
    _wait(lambda: panel.runs >= 1, 60, "the first run")
    first = panel.result["theta_dot_rms"]
    assert panel.theta_dot_plot.visible and "θ̇ RMS" in panel.summary.content
    panel.inputs["gains"].value = (3.0, 2.0)
    _wait(lambda: panel.runs >= 2, 60, "the re-run after a gain change")
    assert panel.options["gains"] == (3.0, 2.0)
    assert panel.result["theta_dot_rms"] != first
    # A gain the differentiator cannot take is refused with its reason and reverted.
    panel.inputs["alpha"].value = 1.5
    assert panel.guard.status.rejected and panel.inputs["alpha"].value == 0.75
    assert "alpha" in panel.guard.status.text or "α" in panel.guard.status.text
    panel.name.value = "homd-bias"
    assert panel.inputs["bias_gain"].visible and not panel.inputs["observer_gains"].visible
    _wait(lambda: panel.runs >= 3, 60, "the run of the new estimator")


def test_the_replay_estimator_takes_the_loaded_recording_when_no_path_is_typed(server):
    panel = ReplayEstimator(server.gui, rig, lambda: None)
    panel.path.value = ""
    with pytest.raises(UserError, match="load a recording"):
        panel.load_and_run()
    loaded = ReplayEstimator(server.gui, rig, lambda: CHIRP_B)
    loaded.path.value = ""
    assert loaded.load_and_run() == "reading chirp-b.csv…"
    _wait(lambda: loaded.runs >= 1, 60, "the run on the loaded recording")


def test_a_log_that_cannot_serve_is_said_in_the_replay_status(server, tmp_path):
    panel = ReplayEstimator(server.gui, rig, lambda: None)
    panel.path.value = str(tmp_path / "missing.csv")
    panel.load_and_run()
    _wait(lambda: panel.guard.status.rejected, 30, "the reader's refusal")
    assert "missing.csv" in panel.guard.status.text and panel.runs == 0


@pytest.mark.serial  # a real-time loop process (docs/testing.md)
def test_the_model_fit_tab_follows_a_live_loop():
    """The monitor runs in the dashboard process on the telemetry the publisher reads."""
    from rwp_twin.dashboard.app import Dashboard
    from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned

    link = start(LoopRequest(name=f"test-fit-monitor-{os.getpid()}", params=rig()), "sim")
    board = Dashboard(link, port=0)
    try:
        board.session.command("reset", 0.03)  # something to predict: the catch from a tilt
        _wait(lambda: len(board.monitor.segments) >= 4, 60, "four 0.5 s predictions")
        assert board.monitor.lumped == lumped_of(rig())
        t = board.monitor_plot.chart.data[0]
        assert len(t) > 100 and t[-1] <= 0.0 and "RMS" in board.monitor_plot.rms_text.content
        assert np.isfinite(board.monitor.rms()) and board.publisher.errors == []
    finally:
        board.stop()
        stop_owned(link)


def test_the_folder_shows_the_cross_validation_table(server):
    # Two logs held out of each other (chirp-a and a vise run): the table of
    # `identify --cross-validate`, computed in the worker with the same function.
    from rwp_twin.identify.crossval import cross_validate

    link = FakeLink(rig())
    state = IdentifyState()
    panel = IdentifyPanel(server.gui, Session(link), state, None, None)
    panel.paths.value = f"{CHIRP_A}; {VISE}"
    panel.cross_validate.value = True
    try:
        panel.start_fit()
        _wait(lambda: state.found is not None and not state.running, 300, "the fit")
    finally:
        state.worker.close()
    rows = state.found.cross_validation
    logs = read_logs([CHIRP_A, VISE])
    expected = cross_validate(logs, lumped_of(rig()), full=state.found.lumped)
    assert [row["held_out"] for row in rows] == [CHIRP_A, VISE]
    # chirp-a held out of a clamped run: undetermined; the vise run predicted by chirp-a.
    assert [row["status"] for row in rows] == ["undetermined", "ok"]
    assert rows[1]["wheel_rms"] == pytest.approx(expected[1]["wheel_rms"], rel=1e-12)
    text = panel.constants.content
    assert "**Cross-validation**" in text and "| held out | kind | status |" in text
    assert "| chirp-a.csv | free-swing | undetermined | — | — |" in text
    assert f"| vise-constant-0.5a.csv | clamped | ok | 0.0000 | {rows[1]['wheel_rms']:.3f} |" \
        in text
    assert "cannot determine a1" in text
