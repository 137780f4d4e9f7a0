"""What a websocket client receives from a dashboard on a running loop: scene and plot updates.

A scripted viser client (:mod:`rwp_twin.dashboard.probe`) counts the frames that move
the twin and the data updates of each chart. The assertion is structural, not a speed
target: every published frame must reach the client as one scene update and one update
of every chart (viser merges updates only when a client falls a whole frame behind,
hence the tolerance of half the frames). The rates are printed; ``rwp-twin bench
dashboard`` reports them with the loop's timing.
"""

from __future__ import annotations

import os
import time

import pytest

from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import Probe
from rwp_twin.params import design_study

# Serial (docs/testing.md): it measures update rates in wall time.
pytestmark = pytest.mark.serial


SECONDS = 3.0


@pytest.fixture(scope="module")
def dashboard():
    link = start(LoopRequest(name=f"test-rates-{os.getpid()}", params=design_study()), "sim")
    board = Dashboard(link, port=0)
    board.session.set_bias(0.01)  # the wheel spins: the scene moves every frame
    yield board
    board.stop()
    stop_owned(link)


def test_every_frame_reaches_the_client(dashboard):
    with Probe(dashboard.websocket_url) as probe:
        time.sleep(1.0)  # the backlog (scene, GUI) arrives first
        frames_before = dashboard.publisher.stats.frames
        rates = probe.rates(SECONDS)
        frames = (dashboard.publisher.stats.frames - frames_before) / SECONDS
    print(f"\npublisher {frames:.1f} frames/s; at the client: " +
          ", ".join(f"{k} {v:.1f}/s" for k, v in rates.items() if k != "bytes") +
          f", {rates['bytes'] / 1e6:.2f} MB/s")
    assert frames > 0
    assert rates["scene"] >= 0.5 * frames
    # The live charts; the sizing curve and the model-fit monitor (a 2 Hz chart) aside.
    charts = {k: v for k, v in rates.items() if k.startswith("plot:") and "recoverable" not in k
              and "model fit" not in k}
    assert len(charts) == 7  # six of the balancing loop and the swing-up's energy
    for name, rate in charts.items():
        assert rate >= 0.5 * frames, name
    assert dashboard.publisher.errors == []


def _wait_until(predicate, timeout=30.0):
    """Poll ``predicate`` until it holds or ``timeout`` [s] passes (a loaded machine delays
    viser's messages by seconds); its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


def test_two_clients_see_one_shared_state(dashboard):
    """A change from one browser shows in all: viser keeps inputs in sync for every client."""
    url = dashboard.websocket_url
    label = "noise σ [rad]"
    with Probe(url) as first, Probe(url) as second:
        assert _wait_until(lambda: label in first.gui_values and label in second.gui_values), (
            "both clients should have received the panels within 30 s"
        )
        first.set_value(label, 0.0005)
        assert _wait_until(lambda: second.gui_values.get(label) == 0.0005), (
            "the change should reach the other client within 30 s"
        )
        assert dashboard.link.tunables.tunables.noise_std == 0.0005
        # Out of range: rejected; the revert reaches the sender and everyone else.
        first.set_value(label, 0.5)
        assert _wait_until(lambda: first.gui_values.get(label) == 0.0005), (
            "the revert should reach the sender within 30 s"
        )
        assert _wait_until(lambda: second.gui_values.get(label) == 0.0005)
        assert dashboard.panels.guards["sensors"].status.rejected
        assert dashboard.link.tunables.tunables.noise_std == 0.0005
