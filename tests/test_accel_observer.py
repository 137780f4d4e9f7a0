"""Estimators fed by the accelerometers (issue 18 item 3) and the targets on held-out logs.

Synthetic checks run the observer on readings the sensor model makes of a true plant
trajectory (plant_harness); the log checks fit the sensors on the shared logs of one
set-up with one log left out and judge the angle on that one (the issue's target:
at most 0.6× the authors' formula's RMS on chirps, 0.5× on free swings).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.errors import UserError
from rwp_twin.estimators.accel_observer import (
    AccelerometerObserver,
    authors_tilt,
    run_observer,
    two_sensor_tilt_array,
)
from rwp_twin.identify.logs import read_log
from rwp_twin.identify.sensors import angle_errors, fit_sensors
from rwp_twin.model import accelerations, plant_constants
from rwp_twin.params import Accelerometers, rig
from rwp_twin.plant.accelerometers import accel_params, accel_read
from rwp_twin.plant.noise import new_rng_state

DATA = Path(__file__).parent / "data" / "rig-2018-accel"
CHIRPS = ["chirp_adxl.csv", "chirp-hardmount.csv", "chirp-neoprene.csv", "chirp-sponge.csv"]
FREE = ["adxl.csv", "adxl2.csv", "adxl3.csv"]


def _sensed(acc: Accelerometers, x0, duration=6.0, dt=2e-3, amplitude=0.0, seed=1):
    """(t, readings, current, true θ) of the rig driven by a current chirp of ``amplitude``
    [A] (RK4, 4 sub-steps a sample), read by the sensor model."""
    params = rig()
    c = plant_constants(params)
    p = accel_params(acc, params.gravity)
    rng = new_rng_state(seed)
    n = round(duration / dt)
    t = np.arange(n + 1) * dt
    current = amplitude * np.sin(2 * np.pi * (0.5 + 0.4 * t) * t)
    readings = np.zeros((n + 1, 4))
    theta = np.zeros(n + 1)
    x = np.array(x0, dtype=float)

    def derivative(x, amps):
        wheel_ddot, theta_ddot = accelerations(c, x[1], x[3], x[2], c.k * amps)
        return np.array([x[2], x[3], wheel_ddot, theta_ddot])

    for i in range(n + 1):
        theta[i] = x[1]
        theta_ddot = derivative(x, current[i])[3]
        accel_read(p, x[1], x[3], theta_ddot, current[i], x[2], rng, readings[i])
        h = dt / 4
        for _ in range(4):
            k1 = derivative(x, current[i])
            k2 = derivative(x + 0.5 * h * k1, current[i])
            k3 = derivative(x + 0.5 * h * k2, current[i])
            k4 = derivative(x + h * k3, current[i])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # The observer applies the mean of the two ends over a sample; the plant held current[i]
    # over the sample after i: shift so that the mean is what the plant got.
    held = np.concatenate([[current[0]], current[:-1]])
    return t, readings, held, theta


def _wrapped_rms(error):
    return float(np.sqrt(np.mean(np.angle(np.exp(1j * error)) ** 2)))


def test_the_observer_tracks_a_chirp_with_a_misaligned_noisy_mount():
    # From rest hanging (the reset's assumption), a 3 A chirp; the mount is turned by
    # 0.03 rad and noisy, the observer's file knows neither (δ is learnt from the reset).
    acc = Accelerometers(distance_a=0.18, distance_b=0.06, angle_a=0.03, angle_b=0.03,
                         noise_std=0.03)
    t, readings, current, theta = _sensed(acc, (0.0, -math.pi, 0.0, 0.0), amplitude=3.0)
    observer = AccelerometerObserver(dataclasses.replace(rig(), accelerometers=Accelerometers(
        distance_a=0.18, distance_b=0.06)))
    rows = run_observer(observer, t, readings, current)
    after = t > 2.0
    observer_rms = _wrapped_rms(rows[after, 0] - theta[after])
    formula_rms = _wrapped_rms(authors_tilt(readings)[after] - theta[after])
    assert np.ptp(theta) > 0.5  # it swung
    assert observer_rms < 0.3 * formula_rms, (observer_rms, formula_rms)
    # Boards turned by φ see the tilt θ − φ: the offset δ is −0.03 rad (measured −0.039).
    assert rows[-1, 2] == pytest.approx(-0.03, abs=0.015)


def test_readings_past_the_range_are_left_out():
    # A ±1.05 g range: swinging, A's y axis (gravity plus the centripetal term) saturates;
    # the tilt formula then reads garbage while the observer uses the axes in range.
    acc = Accelerometers(distance_a=0.18, distance_b=0.09, range=1.05)
    t, readings, current, theta = _sensed(acc, (0.0, -math.pi, 0.0, 0.0), duration=4.0,
                                          amplitude=5.0)
    saturated = np.any(np.abs(readings) >= 1.05 - 2 * 0.0078, axis=1)
    assert saturated.mean() > 0.2  # the test means something
    observer = AccelerometerObserver(dataclasses.replace(rig(), accelerometers=acc))
    rows = run_observer(observer, t, readings, current)
    tilt = two_sensor_tilt_array(observer.accel_params, readings)
    observer_rms = _wrapped_rms(rows[saturated, 0] - theta[saturated])
    tilt_rms = _wrapped_rms(tilt[saturated] - theta[saturated])
    assert observer_rms < 0.02 and observer_rms < 0.5 * tilt_rms, (observer_rms, tilt_rms)


@pytest.mark.parametrize(("held_out", "group", "ratio"), [
    ("chirp-hardmount.csv", CHIRPS, 0.6),
    ("chirp-sponge.csv", CHIRPS, 0.6),
    ("adxl2.csv", FREE, 0.5),
])
def test_held_out_logs_meet_the_issues_target(held_out, group, ratio):
    # Leave one out within the set-up (the free swings' sensor B sat at 0.059 m, the
    # chirps' at 0.088 m: docs/accelerometers.md). Measured: 0.31, 0.43, 0.38.
    rest = [read_log(DATA / name) for name in group if name != held_out]
    sensors, _ = fit_sensors(rest, rig().gravity)
    row = angle_errors(read_log(DATA / held_out),
                       dataclasses.replace(rig(), accelerometers=sensors))
    assert row["observer_rms"] <= ratio * row["formula_rms"], row["observer_rms"]


def test_identify_sensors_writes_a_section_that_loads(tmp_path, capsys):
    out = tmp_path / "sensors.toml"
    assert main(["identify", "--sensors", str(DATA / "adxl.csv"), str(DATA / "adxl3.csv"),
                 "--out", str(out)]) == 0
    from rwp_twin.params import load_params

    acc = load_params(out).accelerometers
    assert acc is not None
    # The free swings' boards: A at 0.18 m, B at 0.06 m (μ ≈ 3, not the authors' 2).
    assert acc.distance_a == pytest.approx(0.18, abs=0.005)
    assert acc.distance_b == pytest.approx(0.059, abs=0.005)
    assert acc.range == 2.0 and acc.resolution == pytest.approx(0.0078)
    assert acc.rate == pytest.approx(200.0)
    assert "μ = r_A/r_B = 3.1" in capsys.readouterr().out  # measured 3.113


def test_identify_sensors_refuses_logs_without_readings(capsys):
    chirp = Path(__file__).parent / "data" / "rig-2018" / "chirp-a.csv"
    assert main(["identify", "--sensors", str(chirp)]) == 2
    err = capsys.readouterr().err
    assert "chirp-a.csv: no accelerometer columns" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(UserError):
        fit_sensors([read_log(chirp)], 9.81)


def test_estimate_with_the_accelerometers(tmp_path, capsys):
    params = tmp_path / "p.toml"
    from rwp_twin.params import params_to_toml

    acc = Accelerometers(distance_a=0.182, distance_b=0.0878)
    params.write_text(params_to_toml(dataclasses.replace(rig(), accelerometers=acc)))
    assert main(["estimate", "--estimator", "reduced", "--params", str(params),
                 "--pendulum-sensor", "accelerometers", str(DATA / "chirp-neoprene.csv")]) == 0
    out = capsys.readouterr().out
    assert "accelerometers: observer θ RMS" in out and "authors' formula 0.13" in out
    # The estimator's θ̂ on the encoder's turn (the sensors see hanging as +π or −π; the
    # sponge log's tilt starts on the +π side and its replay was 2π off, θ RMS 6.25 rad).
    assert main(["estimate", "--estimator", "reduced", "--params", str(params),
                 "--pendulum-sensor", "accelerometers", str(DATA / "chirp-sponge.csv")]) == 0
    out = capsys.readouterr().out
    assert "θ RMS 6." not in out and "θ RMS 4." in out, out
    chirp = Path(__file__).parent / "data" / "rig-2018" / "chirp-a.csv"
    assert main(["estimate", "--estimator", "homd", "--pendulum-sensor", "accelerometers",
                 str(chirp)]) == 2
    assert "no accelerometer columns" in capsys.readouterr().err


def test_simulate_balances_the_rig_on_the_accelerometers(capsys):
    # The issue's target: simulate --pendulum-sensor accelerometers --theta0 0.05 balances
    # the rig preset (the default boards, ideal: the model's ±2 g and 0.0078 g steps).
    from rwp_twin.sim.runner import simulate

    trajectory = simulate(rig(), estimator="homd-bias", duration=6.0, theta0=0.05,
                          pendulum_sensor="accelerometers")
    assert np.max(np.abs(trajectory.theta)) < 0.1
    assert np.max(np.abs(trajectory.theta[trajectory.t > 4.0])) < 0.02
    # The estimator's pendulum measurement was the observer's, not the encoder's reading.
    assert not np.allclose(trajectory.measurement[:, 0], trajectory.theta, atol=1e-4)
    assert main(["simulate", "--preset", "rig", "--pendulum-sensor", "accelerometers",
                 "--theta0", "0.05", "--duration", "3"]) == 0
    assert "FELL" not in capsys.readouterr().out
