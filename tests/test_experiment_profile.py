"""The identification profiles: chirp, steps and free swing, and the wheel fade."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.experiments.profile import (
    FADE_MAX_FRACTION,
    STEP_MAGNITUDES,
    ExperimentSpec,
    _step_level,
    experiment_current,
    profile_current,
)
from rwp_twin.runtime.config import LoopConfig

LIMIT = 500.0  # the supervisor's wheel-speed trip [rad/s]


def sampled(spec: ExperimentSpec, rate: float = 20_000.0) -> tuple[np.ndarray, np.ndarray]:
    p = spec.as_array(LIMIT)
    t = np.arange(0.0, spec.duration, 1.0 / rate)
    return t, np.array([profile_current(p, float(x)) for x in t])


def zero_crossings(current: np.ndarray) -> int:
    signs = np.sign(current[1:])  # the first sample is exactly 0
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


@pytest.mark.parametrize(
    ("sweep", "cycles"),
    [
        # ∫ f dt over the sweep: f0·T·(r − 1)/ln r for a log sweep, (f0 + f1)/2·T for a linear one.
        ("log", 0.3 * 8.0 * (5.0 / 0.3 - 1.0) / math.log(5.0 / 0.3)),
        ("linear", (0.3 + 5.0) / 2.0 * 8.0),
    ],
)
def test_a_chirp_has_the_cycles_of_its_sweep_and_its_amplitude(sweep, cycles):
    spec = ExperimentSpec(kind="chirp", amplitude=1.5, duration=8.0, f0=0.3, f1=5.0, sweep=sweep)
    _, current = sampled(spec)
    assert current[0] == 0.0  # it starts without a jump
    assert np.max(np.abs(current)) == pytest.approx(1.5, rel=1e-4)
    # Two zero crossings per cycle; at most one crossing lost at either end.
    assert abs(zero_crossings(current) - 2.0 * cycles) <= 1.0


def test_a_log_chirp_spends_equal_time_per_octave():
    spec = ExperimentSpec(kind="chirp", duration=8.0, f0=0.5, f1=4.0)  # 3 octaves
    t, current = sampled(spec)
    per_octave = [
        zero_crossings(current[(t >= a) & (t < a + 8.0 / 3.0)]) for a in (0.0, 8.0 / 3.0)
    ]
    # 0.5→1 Hz, then 1→2 Hz, in the same time: twice the cycles (±1 crossing at the cuts).
    assert abs(per_octave[1] - 2 * per_octave[0]) <= 2
    assert per_octave[0] == pytest.approx(2 * 0.5 * (8.0 / 3.0) / math.log(2.0), abs=1.5)


def test_steps_alternate_in_sign_hold_their_level_and_follow_the_seed():
    spec = ExperimentSpec(kind="steps", amplitude=2.0, duration=10.0, step_time=0.5, seed=7)
    p = spec.as_array(LIMIT)
    levels = [profile_current(p, 0.5 * k + 0.25) for k in range(20)]
    for k, level in enumerate(levels):
        assert math.copysign(1.0, level) == (1.0 if k % 2 == 0 else -1.0)
        assert abs(level) / 2.0 in STEP_MAGNITUDES
        assert profile_current(p, 0.5 * k + 0.001) == level  # held over the step
        assert profile_current(p, 0.5 * k + 0.499) == level
    assert len({abs(v) for v in levels}) >= 3  # several levels, not one
    again = [profile_current(spec.as_array(LIMIT), 0.5 * k + 0.25) for k in range(20)]
    assert again == levels
    other = ExperimentSpec(kind="steps", amplitude=2.0, duration=10.0, step_time=0.5, seed=8)
    assert [profile_current(other.as_array(LIMIT), 0.5 * k + 0.25) for k in range(20)] != levels
    # The compiled hash is Python's: the sequence does not depend on how it is run.
    assert [_step_level.py_func(7, k) for k in range(20)] == [v / 2.0 for v in levels]


def test_a_free_swing_is_a_doublet_push_then_zero():
    spec = ExperimentSpec(kind="free-swing", amplitude=1.2, duration=5.0, push_time=0.4)
    p = spec.as_array(LIMIT)
    assert profile_current(p, 0.0) == 1.2
    assert profile_current(p, 0.399) == 1.2
    assert profile_current(p, 0.4) == -1.2
    assert profile_current(p, 0.799) == -1.2
    assert profile_current(p, 0.8) == 0.0
    assert profile_current(p, 4.9) == 0.0


@pytest.mark.parametrize("kind", ["chirp", "steps", "free-swing"])
def test_no_current_before_the_start_from_the_end_on_or_on_bad_input(kind):
    spec = ExperimentSpec(kind=kind, duration=2.0)
    p = spec.as_array(LIMIT)
    for elapsed in (-1e-9, 2.0, 2.5, math.nan, math.inf):
        assert profile_current(p, elapsed) == 0.0
        assert experiment_current(p, elapsed, 0.0) == 0.0
    assert experiment_current(p, 0.1, math.nan) == 0.0


def test_the_wheel_fade_scales_only_a_current_that_spins_the_wheel_further_out():
    spec = ExperimentSpec(kind="free-swing", amplitude=1.0, wheel_soft=100.0, wheel_limit=200.0)
    p = spec.as_array(LIMIT)  # +1 A during the first push
    assert experiment_current(p, 0.1, 50.0) == 1.0
    assert experiment_current(p, 0.1, 100.0) == 1.0
    assert experiment_current(p, 0.1, 150.0) == pytest.approx(0.5, rel=1e-12)
    assert experiment_current(p, 0.1, 175.0) == pytest.approx(0.25, rel=1e-12)
    assert experiment_current(p, 0.1, 200.0) == 0.0
    assert experiment_current(p, 0.1, 400.0) == 0.0
    # Braking (current against the wheel's speed) is never reduced.
    assert experiment_current(p, 0.1, -190.0) == 1.0
    assert experiment_current(p, 0.5, 190.0) == -1.0


def test_the_fade_always_ends_below_the_supervisors_trip():
    assert ExperimentSpec().fade(500.0) == pytest.approx((300.0, 400.0))
    soft, limit = ExperimentSpec(wheel_soft=450.0, wheel_limit=600.0).fade(300.0)
    assert limit == pytest.approx(FADE_MAX_FRACTION * 300.0)
    assert soft < limit
    assert ExperimentSpec(wheel_soft=50.0, wheel_limit=80.0).fade(300.0) == (50.0, 80.0)


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"kind": "sweep"}, "kind must be one of chirp, steps, free-swing"),
        ({"amplitude": 0.0}, "amplitude must be a positive number"),
        ({"amplitude": math.nan}, "amplitude must be a positive number"),
        ({"duration": -1.0}, "duration must be a positive number"),
        ({"f0": 2.0, "f1": 1.0}, "f1 (1 Hz) must not be below f0 (2 Hz)"),
        ({"sweep": "cubic"}, "sweep must be log or linear"),
        ({"seed": -1}, "seed must be a whole number"),
        ({"seed": 1.5}, "seed must be a whole number"),
        ({"wheel_soft": 200.0, "wheel_limit": 100.0}, "wheel_limit (100 rad/s) must exceed"),
        ({"band_half_width": 4.0}, "band_half_width must be in (0, π] rad"),
        ({"band_centre": math.inf}, "band_centre must be an angle within"),
        ({"clamped": 1}, "clamped must be true or false"),
    ],
)
def test_a_bad_spec_is_refused_with_what_and_why(changes, reason):
    with pytest.raises(ValueError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        ExperimentSpec(**changes)


def test_the_spec_survives_the_loop_configs_trip_through_plain_data():
    spec = ExperimentSpec(kind="steps", amplitude=0.7, seed=3, band_half_width=0.8, clamped=True)
    config = LoopConfig(rate=500.0, experiment=spec)
    assert LoopConfig.from_dict(config.to_dict()) == config
    assert LoopConfig.from_dict(LoopConfig().to_dict()).experiment is None
    with pytest.raises(ValueError, match="unknown key 'colour'"):
        ExperimentSpec.from_dict({"kind": "chirp", "colour": "red"})
