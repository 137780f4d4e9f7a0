"""Identification of the project's own simulated plant: a hidden parameter set, encoders,
current lag and Coulomb friction, recorded as `run --record` would, identified back."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.params import load_params, params_to_toml, rig
from rwp_twin.plant.simulated import SimulatedPlant
from tests.identify_helpers import write_recording


def hidden_rig():
    """A rig the fit has not seen: the `rig` preset with its inertias and frictions moved."""
    base = rig()
    return dataclasses.replace(
        base,
        pendulum=dataclasses.replace(base.pendulum, inertia=0.0052, friction=0.0012),
        flywheel=dataclasses.replace(base.flywheel, inertia=0.00109, friction=2e-5),
    )


def record_chirp(path, params, *, seconds=10.0, rate=1000.0, seed=5):
    """A hanging pendulum driven by a ±2 A chirp (0.3 → 3 Hz) at ``rate`` with jittered steps."""
    plant = SimulatedPlant(params, rng_seed=seed, current_lag=0.002, coulomb_wheel=0.002)
    plant.reset(theta0=-math.pi)
    rng = np.random.default_rng(seed)
    steps = rng.uniform(0.8, 1.2, int(seconds * rate)) / rate  # a loop's uneven ticks
    t = np.concatenate([[0.0], np.cumsum(steps)])
    phase = 2 * math.pi * (0.3 * t + 0.5 * (3.0 - 0.3) / seconds * t**2)
    command = 2.0 * np.sin(phase)
    theta, wheel, current = [np.empty_like(t) for _ in range(3)]
    theta[0], wheel[0] = plant.measure()
    current[0] = 0.0
    for i, dt in enumerate(steps):
        plant.advance(command[i], dt)
        theta[i + 1], wheel[i + 1] = plant.measure()
        current[i + 1] = plant.applied_current  # what the simulated backend reports
    return write_recording(path, t, current, wheel, theta)


def test_a_hidden_rig_is_identified_within_two_percent(tmp_path):
    truth = hidden_rig()
    recording = record_chirp(tmp_path / "chirp", truth)
    out = tmp_path / "identified.toml"
    (tmp_path / "base.toml").write_text(params_to_toml(rig()))
    assert main(["identify", str(recording), "--params", str(tmp_path / "base.toml"),
                 "--out", str(out)]) == 0
    found = load_params(out)
    # Issue 9's target for a hidden parameter file: a1, b1, b2 within 2 %.
    for name in ("a1", "b1", "b2"):
        assert getattr(found, name) == pytest.approx(getattr(truth, name), rel=0.02), name
    assert found.J == pytest.approx(truth.J, rel=0.02)
    assert found.rotor_inertia == pytest.approx(truth.rotor_inertia, rel=0.02)
