"""In Chromium: the Plant folder's rig picker (issue 22, item 9).

A dashboard set up as ``serve`` sets it up (a BackendSwitcher owning a simulated loop),
the emulated ODrive rig on a multicast port of this module's own. The picker lists the
shipped rigs and, once a folder is typed and listed, its rig files; a file that does not
load is one line in the page and the loop is left as it was (same process, still
ticking); the good rig switches the loop to the CAN backend without restarting anything.
"""

from __future__ import annotations

import os
import time

import pytest
from browser import dispatch_click, poll, text_box
from chart_readability import wait_charts_wide, wait_readable

from rwp_twin.dashboard.app import PLOTS_WIDTH, BackendSwitcher, Dashboard
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.params import rig
from rwp_twin.shipped import rig_names
from tests.test_dashboard_can import rig_file  # noqa: F401  (the emulator fixture)

# Serial (docs/testing.md): Chromium, a real-time loop and an emulated rig on udp_multicast.
pytestmark = pytest.mark.serial


@pytest.fixture(scope="module")
def served():
    """A dashboard wired as ``serve`` wires it, on a simulated loop it started."""
    request = LoopRequest(name=f"test-rig-picker-{os.getpid()}", params=rig())
    switcher = BackendSwitcher(request)
    board = Dashboard(start(request, "sim"), port=0, switch_backend=switcher,
                      switch_rig=switcher.switch_rig, loop_request=lambda: switcher.request)
    switcher.dashboard = board
    try:
        yield board
    finally:
        board.stop()
        stop_owned(board.link)


def test_the_rig_picker_lists_refuses_a_bad_file_and_switches_to_a_good_one(
        served, rig_file, browser_page):  # noqa: F811  (the imported fixture)
    page = browser_page
    page.set_default_timeout(120_000)  # software WebGL on a loaded 2-core machine is slow
    folder = rig_file.parent
    bad = folder / "broken.toml"
    bad.write_text("[drive\nfamily = 3\n", encoding="utf-8")
    page.goto(served.url, timeout=300_000, wait_until="commit")  # a loaded machine
    page.get_by_text("Use this rig", exact=True).first.wait_for(timeout=300_000)
    picker = served.rig_picker
    assert set(rig_names()) <= set(picker.choices)
    # List the folder from the page.
    field = text_box(page, picker.folder)
    field.fill(str(folder))  # viser sends a text box's value on every change
    poll(page, lambda: picker.folder.value == str(folder), 30, "the folder to reach the server")
    dispatch_click(page.get_by_role("button", name="list folder"))
    poll(page, lambda: str(bad) in picker.choices and str(rig_file) in picker.choices, 30,
          "the folder's rig files in the picker", lambda: picker.choices)
    poll(page, lambda: "2 files in" in picker.guard.status.text, 30, "the listing's line",
         lambda: picker.guard.status.text)
    page.get_by_text("2 files in", exact=False).first.wait_for(timeout=120_000)  # a slow page
    # A file that does not load: one line in the page, the loop untouched.
    process, tick = served.link.process, served.link.window(0.1).tick[-1]
    picker.rig.value = str(bad)
    dispatch_click(page.get_by_role("button", name="Use this rig"))
    refusal = page.get_by_text("rejected:", exact=False).first
    refusal.wait_for(timeout=30_000)
    text = poll(page, lambda: picker.guard.status.rejected and picker.guard.status.text, 30,
                 "the refusal")
    assert "broken.toml" in text and "\n" not in text, text
    time.sleep(1.0)
    assert served.link.process is process and served.link.backend == "sim"
    assert served.link.window(0.1).tick[-1] > tick, "the loop stopped ticking"
    # The good rig: the loop restarts on the CAN backend, serve is not restarted.
    picker = served.rig_picker
    picker.rig.value = str(rig_file)
    dispatch_click(page.get_by_role("button", name="Use this rig"))
    poll(page, lambda: served.link.backend == "can", 180, "the switch to the CAN rig",
          lambda: f"backend {served.link.backend}, status {served.rig_picker.guard.status.text!r}")
    assert served.link.rig_file == str(rig_file)
    poll(page, lambda: page.evaluate(
        "v => Array.from(document.querySelectorAll('input')).some(i => i.value === v)",
        str(rig_file)), 120, "the rebuilt page to show the rig chosen")
    # Issue 22 item 3: after the switch to the CAN rig every chart is readable again (the
    # plots panel had been left at ~290 px and the charts ~20 px tall, labels overlapping).
    wait_readable(page, served, "the switch to the CAN rig", timeout=120.0)
    wait_charts_wide(page, 0.85 * PLOTS_WIDTH, "the switch to the CAN rig", timeout=120.0)
