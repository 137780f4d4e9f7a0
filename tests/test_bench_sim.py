"""``bench sim``: its scipy baseline computes the same loop, and the command runs."""

from __future__ import annotations

import dataclasses

import numpy as np

from rwp_twin.bench.sim_baseline import scipy_closed_loop
from rwp_twin.cli import main
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.estimators import make_estimator
from rwp_twin.params import rig
from rwp_twin.sim.runner import simulate


def test_scipy_baseline_is_the_same_closed_loop():
    sensors = dataclasses.replace(rig().sensors, pendulum_bias=0.03, pendulum_cpr=0, wheel_cpr=0)
    params = dataclasses.replace(rig(), sensors=sensors)
    gains = np.array(ControllerConfig.from_params(params, dt=1e-3).K)
    baseline = scipy_closed_loop(params, gains, 1e-3, 1000, 0.05)
    # The baseline writes the HOMD with explicit Euler; compare like with like.
    estimator = make_estimator("homd-bias", params, 1e-3, discretization="euler")
    fused = simulate(params, estimator=estimator, theta0=0.05, duration=1.0)
    assert np.max(np.abs(baseline[:, 0] - fused.theta)) < 1e-9
    # Both hold at the first sample (no estimate yet: NaN, compared equal).
    np.testing.assert_allclose(baseline[:, 2], fused.estimate[:, 3], rtol=0, atol=1e-9)
    assert np.nanmax(np.abs(fused.estimate[:, 3])) > 0.01  # the bias estimate really moved


def test_bench_sim_prints_its_figures(capsys):
    options = ["--steps", "50", "--baseline-steps", "5", "--batch-size", "4", "--batch-steps", "5"]
    assert main(["bench", "sim", "--preset", "rig", "--repeats", "1", *options]) == 0
    out = capsys.readouterr().out
    for label in ("fused runner", "Python tick API", "scipy baseline", "scenario-steps/s"):
        assert label in out
