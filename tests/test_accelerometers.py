"""The accelerometer model (issue 18 item 2): specific force, the board's imperfections, the
ADXL345's range, resolution and rate, and the ``[accelerometers]`` section's checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwp_twin.estimators.accel_observer import two_sensor_tilt
from rwp_twin.params import (
    Accelerometers,
    ParameterError,
    load_params,
    params_from_toml,
    params_to_toml,
    rig,
)
from rwp_twin.plant.accelerometers import (
    accel_params,
    accel_read,
    accel_sample,
    ideal_readings,
    new_hold,
)
from rwp_twin.plant.noise import new_rng_state

G = 9.81


def _readings(acc: Accelerometers, theta: float, rate: float, accel: float) -> np.ndarray:
    out = np.zeros(4)
    ideal_readings(accel_params(acc, G), theta, rate, accel, out)
    return out


def test_specific_force_is_gravity_plus_tangential_plus_centripetal():
    # Worked by hand: a point at r on a pendulum at θ from upright, x along the tangent.
    acc = Accelerometers(distance_a=0.2, distance_b=0.1)
    theta, rate, accel = -2.5, 3.0, 12.0
    got = _readings(acc, theta, rate, accel)
    for k, r in enumerate((0.2, 0.1)):
        assert got[2 * k] == pytest.approx(r * accel / G - math.sin(theta), abs=1e-15)
        assert got[2 * k + 1] == pytest.approx(math.cos(theta) - r * rate**2 / G, abs=1e-15)
    hanging = _readings(acc, -math.pi, 0.0, 0.0)
    np.testing.assert_allclose(hanging, [0.0, -1.0, 0.0, -1.0], atol=1e-15)


def test_offset_scale_and_mounting_angle():
    acc = Accelerometers(angle_a=0.1, offset_ax=0.02, scale_ay=1.05)
    got = _readings(acc, -math.pi, 0.0, 0.0)
    # Hanging (0, −1) turned by φ = 0.1: (sin φ·(−1), cos φ·(−1)).
    assert got[0] == pytest.approx(-math.sin(0.1) + 0.02, abs=1e-15)
    assert got[1] == pytest.approx(-1.05 * math.cos(0.1), abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-math.pi, math.pi), rate=st.floats(-8, 8), accel=st.floats(-80, 80),
       ra=st.floats(0.05, 0.3), ratio=st.floats(1.3, 5.0), angle=st.floats(-0.2, 0.2))
def test_two_sensor_tilt_cancels_the_acceleration_terms(theta, rate, accel, ra, ratio, angle):
    acc = Accelerometers(distance_a=ra, distance_b=ra / ratio, angle_a=angle, angle_b=-angle,
                         offset_bx=0.03, range=16.0)
    p = accel_params(acc, G)
    out = np.zeros(4)
    ideal_readings(p, theta, rate, accel, out)
    error = two_sensor_tilt(p, out) - theta
    assert abs(math.remainder(error, 2 * math.pi)) < 1e-9


def test_range_and_resolution_as_the_adxl345_reports():
    acc = Accelerometers(distance_a=0.18, distance_b=0.09, range=2.0, resolution=0.0078)
    p = accel_params(acc, G)
    out = np.zeros(4)
    # Spinning fast: the centripetal term of A is 0.18·100/9.81 = 1.83 g beyond gravity.
    accel_read(p, -math.pi, 10.0, 0.0, 0.0, 0.0, new_rng_state(1), out)
    # Clipped at −2 g, then the nearest count: −256·0.0078 = −1.9968 g (the logs' −1.997).
    assert out[1] == pytest.approx(-256 * 0.0078, abs=1e-12)
    steps = out / 0.0078
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)


def test_white_noise_and_vibration_grow_as_modelled():
    acc = Accelerometers(noise_std=0.01, vibration_current=0.02, vibration_speed=0.001,
                         resolution=0.0, range=16.0)
    p = accel_params(acc, G)
    rng = new_rng_state(7)
    out = np.zeros(4)
    samples = []
    for _ in range(20000):
        accel_read(p, -math.pi, 0.0, 0.0, 3.0, 40.0, rng, out)
        samples.append(out[0])
    expected = math.sqrt(0.01**2 + (0.02 * 3.0) ** 2 + (0.001 * 40.0) ** 2)
    # 20 000 samples: the standard deviation is within 3 % (its standard error is 0.5 %).
    assert np.std(samples) == pytest.approx(expected, rel=0.03)


def test_a_reading_is_held_between_samples_of_the_rate():
    p = accel_params(Accelerometers(rate=200.0, resolution=0.0), G)
    hold = new_hold()
    rng = new_rng_state(3)
    taken = [accel_sample(p, hold, i * 1e-3, -math.pi + 0.01 * i, 0.0, 0.0, 0.0, 0.0, rng)
             for i in range(20)]
    assert [i for i, new in enumerate(taken) if new] == [0, 5, 10, 15]
    assert hold[0] == pytest.approx(-math.sin(-math.pi + 0.15), abs=1e-12)


SECTION = "[accelerometers]\ndistance_a = 0.18\ndistance_b = 0.09\n"


def _file(tmp_path, extra: str) -> str:
    text = params_to_toml(rig()) + SECTION + extra
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return str(path)


def test_the_section_round_trips(tmp_path):
    params = load_params(_file(tmp_path, "noise_std = 0.01\n"))
    assert params.accelerometers is not None
    assert params.accelerometers.mu == pytest.approx(2.0)
    again = params_from_toml(params_to_toml(params))
    assert again.accelerometers == params.accelerometers
    assert rig().accelerometers is None  # optional: the preset has none


@pytest.mark.parametrize(("text", "message"), [
    ("distance_a = -0.1\n", r"\[accelerometers\] distance_a: must be positive, got -0.1"),
    ("distance_b = 0.18\n", r"\[accelerometers\] distance_b: 0.18 m is distance_a's too"),
    ("range = 0\n", r"\[accelerometers\] range: must be positive, got 0"),
    ("rate = 0\n", r"\[accelerometers\] rate: must be positive"),
    ("range = 0.5\nresolution = 0.5\n",
     r"\[accelerometers\] resolution: 0.5 g is not below the range"),
    ("gain = 1\n", r"\[accelerometers\] gain: unknown key"),
])
def test_bad_constants_are_one_line_naming_file_section_key(tmp_path, text, message):
    body = SECTION.replace("distance_a = 0.18\n", "") if "distance_a" in text else SECTION
    body = body.replace("distance_b = 0.09\n", "") if "distance_b" in text else body
    path = tmp_path / "bad.toml"
    path.write_text(params_to_toml(rig()) + body + text)
    with pytest.raises(ParameterError, match=message) as caught:
        load_params(path)
    assert str(caught.value).startswith(str(path)) and "\n" not in str(caught.value)


def test_the_defaults_are_a_valid_pair():
    acc = Accelerometers()
    assert acc.distance_a > acc.distance_b > 0
    assert dataclasses.replace(rig(), accelerometers=acc).to_dict()["accelerometers"][
        "range"] == 2.0
