"""In Chromium: the Identify folder fits the shipped logs and makes them the twin, keeps the
user's edits and says whether the twin sits in a limit cycle (issue 22 item 6); the Replay
tab's estimator redraws when a gain changes.

A dashboard on a live simulated loop (the `rig` preset) that can restart its loop, as
`rwp-twin serve` builds it. Everything is driven through the page: the folder is opened
and *Fit* clicked with the mouse, the constants are read from the page's text, *Use for
the twin* restarts the loop and the folder's status line in the page shows the new
a1, b1, b2; in the Replay tab *Run estimator on log* draws the estimate of the shipped
chirp, and typing another HOMD gain makes the chart in the page hold new data. Waits poll
the page's state with deadlines (software WebGL makes the page slow on this machine).
"""

from __future__ import annotations

import os
import time

import pytest
from browser import artifact_path

from rwp_twin.dashboard.app import BackendSwitcher, Dashboard
from rwp_twin.dashboard.identify_panel import SHIPPED_LOGS
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.params import rig

# Serial (docs/testing.md): Chromium under software WebGL and a real-time loop.
pytestmark = pytest.mark.serial


REPLAY_CHART = "replay θ̇: estimate vs smoothed reference [rad/s]"
FIT_CHART = "θ measured vs predicted [rad]"

_CHART_DATA = """title => {
  const charts = Object.values(window.__viserTestpoints?.uplots ?? {});
  const found = charts.find(c => c.chart.root.querySelector('.u-title')?.textContent === title);
  return found ? found.chart.data.map(series => Array.from(series)) : null;
}"""


@pytest.fixture(scope="module")
def dashboard():
    request = LoopRequest(name=f"test-identify-browser-{os.getpid()}", params=rig())
    switcher = BackendSwitcher(request)
    board = Dashboard(start(request, "sim"), port=0, switch_backend=switcher,
                      switch_preset=switcher.switch_preset, use_params=switcher.switch_params)
    switcher.dashboard = board
    yield board
    board.stop()
    stop_owned(board.link)


def _wait(page, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        page.wait_for_timeout(200)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (polled in the page; "
                         "a loaded machine renders slowly)")


def _open(page, dashboard) -> None:
    page.goto(dashboard.url)
    page.get_by_text("Identify", exact=True).first.wait_for(timeout=120_000)


def _scroll_to(page, locator) -> None:
    """Scroll ``locator`` to the middle of its panel, without Playwright's wait for the element
    to be stable (an opening folder animates for as long as the busy page takes)."""
    locator.evaluate("element => element.scrollIntoView({block: 'center'})", timeout=20_000)
    page.wait_for_timeout(500)


def _press(page, locator, timeout: float = 180.0) -> None:
    """Click the middle of ``locator`` with the mouse. Not Playwright's ``click``: software
    WebGL can keep the page too busy for it to see the element settle within its timeout,
    and React may replace the element while we look; so retry until ``timeout`` [s]."""
    from playwright.sync_api import Error as PlaywrightError

    deadline = time.monotonic() + timeout
    while True:
        try:
            locator.wait_for(timeout=20_000)
            _scroll_to(page, locator)
            box = locator.bounding_box(timeout=20_000)
            if box is not None:
                page.mouse.click(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
                return
        except PlaywrightError:
            pass
        if time.monotonic() > deadline:
            raise AssertionError(f"could not click {locator} within {timeout} s (the page too "
                                 "busy, or the element gone)")


def _click(page, handle) -> None:
    _press(page, page.locator(f"[id='{handle._impl.uuid}']"))


def _page_text(page) -> str:
    return page.evaluate("() => document.body.innerText")


@pytest.mark.skipif(not SHIPPED_LOGS.is_dir(), reason="needs the repository's tests/data")
def test_the_identify_folder_fits_the_shipped_logs_and_becomes_the_twin(browser_page, dashboard):
    page = browser_page
    _open(page, dashboard)
    _press(page, page.get_by_text("Identify", exact=True).first)
    panel = dashboard.identify
    assert panel.logs.value == str(SHIPPED_LOGS)  # the default: all five shipped logs
    _click(page, panel.fit_button)
    # The constants table appears in the page once the fit has ended (the status line may
    # already say something newer: the browser echoes the file dropdown's new options).
    _wait(page, lambda: "current lag" in _page_text(page), 180, "the fitted constants")
    assert "fitted 5 log(s)" in dashboard.identify.guard.status.text or \
        dashboard.identify.guard.status.text.startswith("showing")
    text = _page_text(page)
    for name in ("a1", "b1", "b2", "wheel_coulomb", "current lag"):
        assert name in text
    assert "48.8" in text and "±" in text  # a1 with its standard error (docs: 48.87)
    data = _wait(page, lambda: page.evaluate(_CHART_DATA, FIT_CHART), 60, "the fit chart")
    assert len(data) == 3 and len(data[0]) > 100 and max(data[0]) > 9.9
    page.screenshot(path=str(artifact_path("dashboard-identify.png")))

    old = dashboard.link
    _click(page, dashboard.identify.use_button)
    # The loop restarts and the dashboard rebuilds; the new folder states the twin's model.
    _wait(page, lambda: dashboard.link is not old, 120, "the loop restart")
    _open(page, dashboard)
    found = dashboard.identify_state.found
    expected = f"a1 = {found.params.a1:.5g}"
    _wait(page, lambda: expected in _page_text(page) and "(identified)" in _page_text(page),
          60, f"'{expected} … (identified)' in the page")
    assert f"b1 = {found.params.b1:.5g}".replace("-", "−") in _page_text(page)
    assert dashboard.link.params == found.params
    assert dashboard.link.params.a1 == pytest.approx(found.lumped.a1, rel=1e-9)
    status = dashboard.link.status()
    assert status.connected and status.mode == "armed"  # the identified twin balances
    assert dashboard.monitor.lumped == found.lumped  # the shadow model is the identified one


@pytest.mark.skipif(not SHIPPED_LOGS.is_dir(), reason="needs the repository's tests/data")
def test_the_identified_twin_says_why_it_cycles_and_keeps_the_edits(browser_page, dashboard):
    """Issue 22 item 6: with the tilt cut-off edited, *Use for the twin* again (the fit of
    the test above): the restarted loop runs the edited cut-off, the page says it was kept, then
    states whether the twin settles or sits in a limit cycle and, if it cycles, why (measured
    by taking the bearing's Coulomb term out) and what cures it or that a cycle remains. The
    identified twin of the shipped logs settles (1.1 mrad); with R = 2 it cycles (2.3 mrad,
    2.4 without the Coulomb term: "not the only cause"). Whichever it predicts, the page
    must say all of its branch."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    page = browser_page
    if dashboard.identify_state.found is None:
        pytest.skip("needs the fit of the test above")
    _open(page, dashboard)
    # An edit the restart must keep that leaves the controller as designed (an R edit
    # changes the cycle itself: 1.2 mrad, no cycle, at R = 0.5).
    dashboard.panels.inputs["tilt_cutoff"].value = 0.25
    assert dashboard.session.tunables.tilt_limit == 0.25, \
        dashboard.panels.guards["controller"].status.text
    # After a fit the rebuilt folder opens by itself: a click on its title would shut it.
    use = page.locator(f"[id='{dashboard.identify.use_button._impl.uuid}']").first
    try:
        use.wait_for(timeout=20_000)
    except PlaywrightTimeout:
        _press(page, page.get_by_text("Identify", exact=True).first)
    old = dashboard.link
    _click(page, dashboard.identify.use_button)
    _wait(page, lambda: dashboard.link is not old, 120, "the loop restart")
    _open(page, dashboard)
    _wait(page, lambda: dashboard.session.tunables.tilt_limit == 0.25, 60,
          "the edited tilt cut-off in the new loop")
    _wait(page, lambda: "kept your tilt cut-off" in _page_text(page), 60,
          "'kept your tilt cut-off' in the page")
    _wait(page, lambda: "limit cycle" in _page_text(page) and "checking" not in
          dashboard.identify_state.verdict, 900, "the limit-cycle verdict (five 20 s runs "
          "in the worker)")
    verdict = dashboard.identify_state.verdict
    headline = verdict.split("  \n")[0].replace("**", "")
    text = _wait(page, lambda: headline in (t := _page_text(page)) and t, 60,
                 f"the verdict {headline!r} in the page")
    if "The twin settles" in verdict:
        # The twin of the five shipped logs (friction laws of issue 17): 1.1 mrad measured.
        assert "mrad peak to peak" in text and "a limit cycle would be ≥ 2 mrad" in text
    else:
        assert "The twin sits in a limit cycle" in text, verdict
        # The cause, measured with the Coulomb term taken out, and the cures tried.
        assert ("Coulomb friction in the wheel's bearing" in text
                or "the friction is not the only cause" in text), verdict
        assert "friction compensation in the current law" in text, verdict
        assert "A limit cycle remains" in text or "to remove it" in text, verdict


@pytest.mark.skipif(not SHIPPED_LOGS.is_dir(), reason="needs the repository's tests/data")
def test_the_replay_estimator_redraws_when_a_gain_changes(browser_page, dashboard):
    page = browser_page
    _open(page, dashboard)
    _press(page, page.get_by_text("Replay", exact=True).first)
    estimator = dashboard.replay_estimator
    _click(page, estimator.run_button)
    first = _wait(page, lambda: page.evaluate(_CHART_DATA, REPLAY_CHART), 60, "the replay chart")
    runs = estimator.runs
    field = page.locator(f"[id='{estimator.inputs['gains']._impl.uuid}']")
    _scroll_to(page, field)
    field.fill("3", timeout=60_000)
    field.press("Enter", timeout=60_000)
    _wait(page, lambda: estimator.runs > runs, 60, "the re-run after the gain change")
    assert estimator.options["gains"][0] == 3.0
    redrawn = _wait(page, lambda: (d := page.evaluate(_CHART_DATA, REPLAY_CHART)) != first and d,
                    60, "the chart in the page to hold the new estimate")
    assert redrawn[1] == first[1]  # the reference is the same log's
    assert redrawn[2] != first[2]  # the estimate changed with the gain
    _wait(page, lambda: "homd on chirp-b.csv" in _page_text(page), 30,
          "the run's report in the Replay tab")
    page.screenshot(path=str(artifact_path("dashboard-replay-estimator.png")))
