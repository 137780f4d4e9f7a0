"""Live plots: window handling, decimation, finite-difference reference, chart data."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser

from rwp_twin.dashboard.plots import MAX_POINTS, WINDOW_SECONDS, LivePlots, charts
from rwp_twin.dashboard.telemetry import (
    TelemetryWindow,
    bucket_max,
    centred_difference,
    decimation_indices,
)


def synthetic_window(n: int = 12_000, dt: float = 1e-3, start_tick: int = 0, truth: bool = True,
                     bias: float = 0.01) -> TelemetryWindow:
    """A window whose channels are known functions of time (for checks against math)."""
    tick = np.arange(start_tick, start_tick + n, dtype=np.int64)
    t = tick * dt
    theta = 0.05 * np.sin(2 * t)
    wheel = 3.0 * t
    lateness = np.full(n, 20e-6)
    lateness[n // 2] = 2e-3
    extra = {}
    if truth:
        extra = dict(theta=theta, theta_dot=0.1 * np.cos(2 * t), wheel_angle=wheel,
                     wheel_speed=np.full(n, 3.0), bias_injected=np.full(n, bias))
    else:
        extra = dict(current_measured=np.full(n, 0.4))
    return TelemetryWindow(
        tick=tick, t=t, theta_measured=theta + bias, wheel_angle_measured=wheel,
        theta_hat=theta, theta_dot_hat=0.1 * np.cos(2 * t) + 0.02, wheel_speed_hat=np.full(n, 3.5),
        bias_hat=np.full(n, math.nan), current_command=np.full(n, 0.5), lateness=lateness,
        overruns=np.cumsum(lateness > 1e-3), armed=np.ones(n, dtype=bool), **extra,
    )


def test_window_rejects_ragged_channels():
    w = synthetic_window(100)
    with pytest.raises(ValueError, match="theta_hat has 99 samples"):
        TelemetryWindow(**{**w.__dict__, "theta_hat": w.theta_hat[:-1]})


def test_since_and_optional_channels():
    w = synthetic_window(12_000)
    start = w.t[-1] - 10.0
    recent = w.since(start)
    first = len(w) - len(recent)
    assert recent.t[0] >= start > w.t[first - 1]
    assert recent.t[-1] == w.t[-1]
    assert w.optional_channels == {"theta", "theta_dot", "wheel_angle", "wheel_speed",
                                   "bias_injected"}
    assert synthetic_window(10, truth=False).optional_channels == {"current_measured"}


def test_decimation_keeps_the_same_ticks_as_the_window_scrolls():
    a = synthetic_window(10_000, start_tick=0)
    b = synthetic_window(10_000, start_tick=37)
    ia, ib = decimation_indices(a.tick, 500), decimation_indices(b.tick, 500)
    assert len(ia) <= 500 + 2 and len(ib) <= 500 + 2
    assert ia[-1] == len(a) - 1
    shared = np.intersect1d(a.tick[ia], b.tick[ib])
    # Everything both windows cover is sampled on the same ticks.
    assert len(shared) >= len(ia) - 3
    np.testing.assert_array_equal(np.arange(10), decimation_indices(np.arange(10), 500))


def test_bucket_max_keeps_a_single_spike():
    values = np.zeros(10_000)
    values[4321] = 5.0
    idx = decimation_indices(np.arange(10_000), 500)
    pooled = bucket_max(values, idx)
    assert pooled.max() == 5.0 and len(pooled) == len(idx)
    assert values[idx].max() == 0.0  # plain striding would have lost it


def test_centred_difference_against_analytic_derivative():
    dt = 1e-3
    t = np.arange(0, 2, dt)
    y = np.sin(3 * t)
    d = centred_difference(t, y, baseline=0.01)
    # Centred difference over ±h: error ≈ y'''·h²/6 = 27·(0.005)²/6 ≈ 1.1e-4 inside.
    np.testing.assert_allclose(d[10:-10], 3 * np.cos(3 * t[10:-10]), atol=2e-4)
    # Ends are one-sided over h: error ≈ y''·h/2 = 9·0.005/2 ≈ 0.023.
    assert abs(d[0] - 3.0) < 0.03


def test_centred_difference_of_quantised_ramp_resolves_within_one_count_per_baseline():
    dt, speed, count = 1e-3, 3.0, 2 * math.pi / 48
    t = np.arange(0, 2, dt)
    y = np.floor(speed * t / count) * count
    d = centred_difference(t, y, baseline=0.05)
    assert np.abs(d[100:-100] - speed).max() <= count / 0.05 + 1e-9


def test_chart_sets_for_simulated_plant_and_rig():
    sim = {c.key: [x.label for x in c.curves] for c in charts(frozenset(
        ("theta", "theta_dot", "wheel_angle", "wheel_speed", "bias_injected")))}
    assert sim["theta"] == ["θ true", "y measured", "θ̂"]
    assert sim["wheel_speed"][-1] == "−δ·k1/k3"
    rig = {c.key: [x.label for x in c.curves] for c in charts(frozenset(("current_measured",)))}
    assert rig["theta"] == ["y measured", "θ̂"]
    assert rig["wheel_speed"] == ["θ̇r finite diff.", "θ̇̂r", "−d̂·k1/k3"]
    assert rig["current"] == ["I command", "I measured"]
    assert len(sim) == len(rig) == 6


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_live_plots_push_decimated_window(server):
    plots = LivePlots(server.gui)
    w = synthetic_window(15_000, bias=0.01)
    plots.update(w, wheel_speed_per_bias=-40.0)
    data = plots.handles["wheel_speed"].data
    x = data[0]
    assert x[-1] == pytest.approx(0.0) and x[0] >= -WINDOW_SECONDS - 1e-9
    assert len(x) <= MAX_POINTS + 2
    np.testing.assert_allclose(data[1], 3.0)         # true wheel speed
    np.testing.assert_allclose(data[3], -40.0 * 0.01)  # −δ·k1/k3
    err = plots.handles["velocity_error"].data
    np.testing.assert_allclose(err[1], 0.02, atol=1e-12)  # θ̇̂ − θ̇
    np.testing.assert_allclose(err[2], 0.5, atol=1e-12)   # θ̇̂r − θ̇r
    # d̂ is NaN for an estimator without a bias state: drawn as 0, never NaN.
    bias = plots.handles["bias"].data
    assert np.isfinite(bias[2]).all() and not bias[2].any()
    timing = plots.handles["timing"].data
    assert timing[1].max() == pytest.approx(2.0)  # the 2 ms spike survives decimation
    assert timing[2][-1] == 1


def test_live_plots_relayout_for_the_rig(server):
    plots = LivePlots(server.gui)
    plots.update(synthetic_window(3000, truth=False), wheel_speed_per_bias=-40.0)
    assert plots.optional_channels == {"current_measured"}
    data = plots.handles["wheel_speed"].data
    # No truth: the reference is the finite difference of the measured ramp (3 rad/s).
    np.testing.assert_allclose(data[1], 3.0, atol=1e-9)
    assert len(plots.handles["current"].data) == 3


def _scaled(window, factor: float):
    """``window`` with every pendulum angle multiplied by ``factor``."""
    from dataclasses import replace
    return replace(window, theta=window.theta * factor, theta_hat=window.theta_hat * factor,
                   theta_measured=window.theta_measured * factor)


def test_held_axes_keep_every_chart_and_its_layout_while_the_data_leaves_them(server):
    """*hold y axes*: a θ that grows tenfold leaves the θ chart's axis. Free, the chart is
    re-laid out on a new chart (which loses the page's zoom); held, it is neither re-laid
    out nor replaced, and the data still goes out (the page clips it); released again,
    the next window re-lays it out."""
    free, held = LivePlots(server.gui), LivePlots(server.gui)
    held.set_axes_held(True)
    first, big = synthetic_window(3000), _scaled(synthetic_window(3000, start_tick=3000), 10.0)
    for plots in (free, held):
        plots.update(first, wheel_speed_per_bias=-40.0)
    before = {p: (p.handles["theta"], p.layouts["theta"]) for p in (free, held)}
    for plots in (free, held):
        plots.update(big, wheel_speed_per_bias=-40.0)
    assert free.handles["theta"] is not before[free][0]
    assert free.layouts["theta"] != before[free][1]
    assert held.handles["theta"] is before[held][0]
    assert held.layouts["theta"] == before[held][1]
    shown = held.handles["theta"].data
    assert max(float(np.abs(y).max()) for y in shown[1:]) > 0.4  # 10 × 0.05 rad, sent
    held.set_axes_held(False)
    held.update(_scaled(synthetic_window(3000, start_tick=6000), 10.0),
                wheel_speed_per_bias=-40.0)
    assert held.handles["theta"] is not before[held][0]
    assert held.layouts["theta"] == free.layouts["theta"]
