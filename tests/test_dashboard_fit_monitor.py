"""The live model-fit monitor: exact on its own model, and it tells a wrong model from a right one.

The closed loop is the project's own (rwp_twin.sim.runner: plant, quantised encoders, the
HOMD with bias estimation, the LQR at 1 kHz), run headless so that the test does not
depend on the machine's load. The twin's model is the `rig` preset; the plant is either
the same or one whose gravity, hence a1 = ml·g/J, is 20 % larger (b1, b2 unchanged).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin.control.step import ControlStep
from rwp_twin.dashboard.fit_monitor import (
    HORIZON,
    MAX_STEPS,
    FitMonitor,
    TooStiffError,
    predict_segment,
)
from rwp_twin.dashboard.telemetry import TelemetryWindow
from rwp_twin.identify.physical import lumped_of
from rwp_twin.params import rig
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.runner import ClosedLoop

TILTS = (0.05, -0.05, 0.03, -0.03, 0.04)
"""Reset tilts [rad] (the Plant folder's Reset), 2 s each: near upright and at rest a
balancing loop barely moves, and a model error a1·sin θ is only seen where θ is not 0."""
MATCHED_CEILING = 0.006
"""Largest RMS [rad] of a model that matches the plant: the prediction starts from the
estimate, and the upright pendulum amplifies its start error by e^(√a1·0.5) ≈ 34 over a
segment (an estimate 1e-4 rad off ends 3.4e-3 rad off); measured 0.0038 rad."""
MISMATCH_RATIO = 2.5
"""A 20 % error of a1 must raise the RMS at least this much above a matching model's
(measured: 3.4× for +20 %, 3.7× for −20 %): clearly above the estimator's share."""


def _window(plant_scale: float, estimator: str = "homd-bias") -> TelemetryWindow:
    """Telemetry of the rig under its LQR, reset to each of TILTS for 2 s, the plant's
    gravity scaled by ``plant_scale`` while the controller and estimator keep the model."""
    model = rig()
    plant = dataclasses.replace(model, gravity=model.gravity * plant_scale)
    loop = ClosedLoop(SimulatedPlant(plant, rng_seed=1), ControlStep(model, estimator, None, 1e-3))
    parts, offset = [], 0.0
    for tilt in TILTS:
        loop.reset(theta0=tilt)
        run = loop.run(2000)
        parts.append((run.t - run.t[0] + offset, run))
        offset += 2.0
    t = np.concatenate([p[0] for p in parts])
    n = len(t)

    def cat(pick):
        return np.concatenate([pick(run) for _, run in parts])

    return TelemetryWindow(
        tick=np.arange(n), t=t,
        theta_measured=cat(lambda r: r.measurement[:, 0]),
        wheel_angle_measured=cat(lambda r: r.measurement[:, 1]),
        theta_hat=cat(lambda r: r.estimate[:, 0]), theta_dot_hat=cat(lambda r: r.estimate[:, 1]),
        wheel_speed_hat=cat(lambda r: r.estimate[:, 2]), bias_hat=cat(lambda r: r.estimate[:, 3]),
        current_command=cat(lambda r: r.command), lateness=np.zeros(n), overruns=np.zeros(n),
        armed=np.ones(n, dtype=bool), theta=cat(lambda r: r.theta),
        theta_dot=cat(lambda r: r.theta_dot), wheel_angle=cat(lambda r: r.state[:, 0]),
        wheel_speed=cat(lambda r: r.wheel_speed))


def test_the_shadow_model_reproduces_the_plant_from_its_true_state():
    # The held current and the lumped model are the plant's physics: from the true state
    # the 0.5 s prediction equals the true θ to rounding (tolerance 1e-9 rad).
    params = rig()
    loop = ClosedLoop(SimulatedPlant(params, rng_seed=1), ControlStep(params, "true", None, 1e-3))
    loop.reset(theta0=0.05)
    run = loop.run(1500)
    for start in (0, 500, 1000):
        s = slice(start, start + 501)
        x0 = np.array([run.theta[start], run.theta_dot[start], run.state[start, 0],
                       run.wheel_speed[start]])
        predicted = predict_segment(lumped_of(params), run.t[s], run.command[s], x0, hold=True)
        assert np.max(np.abs(predicted - run.theta[s])) < 1e-9


def test_a_wrong_a1_gives_a_clearly_larger_prediction_error():
    model = lumped_of(rig())
    rms = {}
    for scale in (1.0, 1.2, 0.8):
        monitor = FitMonitor(model)
        assert monitor.update(_window(scale)) == 19  # 10 s in 0.5 s restarts (the last open)
        rms[scale] = monitor.rms()
    assert rms[1.0] < MATCHED_CEILING, rms
    assert rms[1.2] > MISMATCH_RATIO * rms[1.0], rms
    assert rms[0.8] > MISMATCH_RATIO * rms[1.0], rms


def test_segments_restart_every_horizon_and_old_ones_leave_the_history():
    window = _window(1.0)
    monitor = FitMonitor(lumped_of(rig()), history=3.0)
    first = window.slice(0, 4000)  # the publisher sees the stream in pieces
    assert monitor.update(first) == 7
    assert monitor.update(first) == 0  # nothing new: no segment predicted twice
    assert monitor.update(window) == 12
    starts = [s.t[0] for s in monitor.segments]
    assert np.allclose(np.diff(starts), HORIZON, atol=1.5e-3)
    assert monitor.segments[0].t[-1] >= window.t[-1] - 3.0
    t, measured, predicted = monitor.series()
    assert len(t) == len(measured) == len(predicted) > 0
    rms = math.sqrt(np.mean(np.concatenate([(s.predicted[1:] - s.measured[1:]) ** 2
                                            for s in monitor.segments])))
    assert monitor.rms() == pytest.approx(rms, rel=1e-12)


def test_a_restarted_loop_starts_the_monitor_afresh():
    window = _window(1.0)
    monitor = FitMonitor(lumped_of(rig()))
    monitor.update(window.slice(0, 6000))
    assert len(monitor.segments) == 11
    # Loop time went back (a new loop after a restart): the old predictions go.
    later = window.slice(0, 1200)
    assert monitor.update(later) == 2 and len(monitor.segments) == 2


def test_the_measured_current_is_used_where_the_backend_reports_one():
    window = _window(1.0)
    # A driver reporting no current flowing (a dead motor phase): the shadow model must
    # believe the driver, not the command, so its predictions fall away from the measurement.
    dead = dataclasses.replace(window, current_measured=np.zeros(len(window)))
    believed, commanded = FitMonitor(lumped_of(rig())), FitMonitor(lumped_of(rig()))
    believed.update(dead)
    commanded.update(window)
    assert believed.rms() > 10 * commanded.rms()


def test_a_model_too_stiff_to_run_live_pauses_the_monitor_instead_of_holding_it():
    """The monitor runs in the serve process (about 1 ms per segment, measured): a model
    whose friction needs millions of sub-steps (``--fix wheel_coulomb=1e6``) must not hold
    the interpreter lock, and E-STOP with it, for seconds per segment."""
    stiff = dataclasses.replace(lumped_of(rig()), wheel_coulomb=1e6)
    t = np.arange(501) * 1e-3
    with pytest.raises(TooStiffError, match=f"more than the {MAX_STEPS}"):
        predict_segment(stiff, t, np.zeros(501), np.zeros(4), hold=True)
    monitor = FitMonitor(stiff)
    window = _window(1.0)
    assert monitor.update(window) == 0 and not monitor.segments
    assert "RK4 steps" in monitor.paused
    monitor.set_model(lumped_of(rig()))
    assert monitor.paused == "" and monitor.update(window) > 0
