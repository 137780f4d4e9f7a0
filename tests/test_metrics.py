"""Definitions of the per-run metrics, on trajectories whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.estimators import KIND_HOMD, KIND_HOMD_BIAS, KIND_TRUE
from rwp_twin.sim.metrics import Tolerances, loop_metrics, time_within
from rwp_twin.sim.runner import Trajectory


def test_time_within_is_the_sample_after_the_last_excursion():
    t = np.arange(6) * 0.5 + 10.0
    assert time_within(t, np.array([3.0, -2.0, 0.5, 1.5, 0.2, 0.1]), 1.0) == 2.0
    assert time_within(t, np.zeros(6), 1.0) == 0.0
    assert time_within(t, np.array([0.0, 0, 0, 0, 0, 2.0]), 1.0) is None
    assert time_within(t, np.array([0.0, math.nan, 0, 0, 0, 0]), 1.0) == 1.0


def trajectory(kind: int, bias: float = 0.0) -> Trajectory:
    dt, n = 0.01, 600
    t = np.arange(n) * dt
    state = np.zeros((n, 5))
    state[:, 1] = 0.1 * np.exp(-t)  # |θ| ≤ 0.01 from t = ln 10
    state[:, 2] = np.where(t >= 5.0, 4.0, 0.0)  # wheel speed in the last second
    estimate = np.zeros((n, 4))
    estimate[:, 0] = state[:, 1] + np.where(t < 1.0, 0.5, 0.0)
    estimate[:, 1] = np.where(t < 0.5, 1.0, 0.0)
    estimate[:, 2] = state[:, 2]
    estimate[:, 3] = bias * (1.0 - np.exp(-t)) if kind == KIND_HOMD_BIAS else math.nan
    current = np.where(t < 1.5, 2.0, 0.0)
    return Trajectory(t, state, np.zeros((n, 2)), estimate, current, current, bias, kind)


def test_loop_metrics_by_hand():
    metrics = loop_metrics(trajectory(KIND_HOMD_BIAS, bias=0.02))
    first_inside = math.ceil(math.log(10.0) / 0.01 - 1e-9) * 0.01
    assert metrics.settling_time == pytest.approx(first_inside)
    assert metrics.max_abs_theta == pytest.approx(0.1)
    assert metrics.steady_wheel_speed == pytest.approx(4.0)
    assert metrics.rms_current == pytest.approx(2.0 * math.sqrt(1.5 / 6.0))
    assert metrics.convergence_time["theta"] == pytest.approx(1.0)
    assert metrics.convergence_time["theta_dot"] == pytest.approx(0.5)
    assert metrics.convergence_time["wheel_speed"] == 0.0
    # |d̂ − δ| = δ·e^(−t) ≤ 1% of δ from t = ln 100.
    assert metrics.convergence_time["bias"] == pytest.approx(math.log(100.0), abs=0.01)


def test_only_the_quantities_an_estimator_makes_are_reported():
    assert set(loop_metrics(trajectory(KIND_HOMD)).convergence_time) == {
        "theta",
        "theta_dot",
        "wheel_speed",
    }
    assert loop_metrics(trajectory(KIND_TRUE)).convergence_time == {}


def test_bias_band_has_a_floor_for_zero_bias():
    assert Tolerances().band("bias", 0.0) == 1e-4
    assert Tolerances().band("bias", 0.05) == pytest.approx(5e-4)
