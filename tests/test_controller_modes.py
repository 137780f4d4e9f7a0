"""The controller's mode machine: idle → swing-up → catch → balance, falls, timers, gating."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rwp_twin.control.catching_bound import current_catching_bound
from rwp_twin.control.layout import (
    CS_BALANCE_START,
    CS_FALLS,
    CS_MODE,
    CS_TIME,
    CS_TIME_IN_MODE,
    MODE_BALANCE,
    MODE_CATCH,
    MODE_IDLE,
    MODE_NAMES,
    MODE_SWING_UP,
)
from rwp_twin.control.lqr import (
    ControllerConfig,
    control_current,
    controller_block,
    controller_step,
)
from rwp_twin.control.step import ControlStep
from rwp_twin.errors import UserError
from rwp_twin.params import rig
from rwp_twin.sim.runner import simulate

DT = 1e-3
SUPERVISOR_WHEEL_LIMIT = 500.0  # SafetyLimits' default [rad/s]


def ideal_rig():
    sensors = dataclasses.replace(rig().sensors, pendulum_cpr=0, wheel_cpr=0)
    return dataclasses.replace(rig(), sensors=sensors)


def modes_config(**changes) -> ControllerConfig:
    options = {"start_mode": "swing-up", "after_fall": "swing-up", **changes}
    return ControllerConfig.from_params(rig(), dt=DT, **options)


def step_at(block, theta, theta_dot=0.0, wheel=0.0, dt=DT) -> float:
    return controller_step(block, np.array([theta, theta_dot, wheel, math.nan]), dt)


def test_the_default_controller_is_the_static_lqr_with_its_cut_off():
    config = ControllerConfig.from_params(rig(), dt=DT)
    block = controller_block(config)
    rng = np.random.default_rng(1)
    for theta, rate, wheel in rng.uniform([-3.0, -20.0, -300.0], [3.0, 20.0, 300.0], (500, 3)):
        expected = control_current(config.as_array(), theta, rate, wheel)
        assert step_at(block, theta, rate, wheel) == expected
        assert block.state[CS_MODE] == MODE_BALANCE, "the default never leaves balance"
    assert block.state[CS_BALANCE_START] == 0.0


def test_the_lqr_acts_on_the_angle_modulo_whole_turns():
    block = controller_block(modes_config(start_mode="balance"))
    near = step_at(block, 0.01, 0.1, 2.0)
    assert step_at(block, 0.01 + 2 * math.pi, 0.1, 2.0) == pytest.approx(near, abs=1e-12)
    assert step_at(block, 0.01 - 4 * math.pi, 0.1, 2.0) == pytest.approx(near, abs=1e-12)
    assert block.state[CS_MODE] == MODE_BALANCE


def test_swing_up_hands_over_inside_the_slab_with_the_margin_and_back_beyond_the_exit():
    config = modes_config(catch_margin=0.4, catch_hysteresis=0.3)
    reach = current_catching_bound(rig()).reach * (1.0 - config.wheel_share)
    block = controller_block(config)
    assert block.state[CS_MODE] == MODE_SWING_UP
    step_at(block, 0.62 * reach)
    assert block.state[CS_MODE] == MODE_SWING_UP, "outside (1 − margin)·reach: still pumping"
    command = step_at(block, 0.58 * reach)
    assert block.state[CS_MODE] == MODE_CATCH
    assert command == control_current(config.as_array(), 0.58 * reach, 0.0, 0.0)
    step_at(block, 0.85 * reach)
    assert block.state[CS_MODE] == MODE_CATCH, "inside the hysteresis: catch holds on"
    step_at(block, 0.95 * reach)
    assert block.state[CS_MODE] == MODE_SWING_UP


def test_catch_becomes_balance_after_the_settle_time_measured_by_the_intervals():
    block = controller_block(modes_config(settle_time=0.5, settle_band=0.05))
    step_at(block, 0.0)
    assert block.state[CS_MODE] == MODE_CATCH
    intervals = [0.1, 0.05, 0.15, 0.12]  # 0.42 s inside the band
    for h in intervals:
        step_at(block, 0.01, dt=h)
    assert block.state[CS_MODE] == MODE_CATCH
    step_at(block, 0.06, dt=0.01)  # outside the band: the settle clock restarts
    for h in intervals:
        step_at(block, 0.01, dt=h)
    assert block.state[CS_MODE] == MODE_CATCH
    step_at(block, 0.01, dt=0.1)
    assert block.state[CS_MODE] == MODE_BALANCE
    total = DT + 2 * sum(intervals) + 0.01 + 0.1
    assert block.state[CS_TIME] == pytest.approx(total, abs=1e-12)
    assert block.state[CS_BALANCE_START] == pytest.approx(total, abs=1e-12)
    step_at(block, 0.01, dt=0.2)
    assert block.state[CS_TIME_IN_MODE] == pytest.approx(0.2, abs=1e-12)


@pytest.mark.parametrize(
    ("policy", "mode"),
    [("swing-up", MODE_SWING_UP), ("disarm", MODE_IDLE), ("stay", MODE_BALANCE)],
)
def test_a_fall_follows_the_after_fall_policy(policy, mode):
    block = controller_block(modes_config(start_mode="balance", after_fall=policy))
    command = step_at(block, 0.31, 3.0)
    assert block.state[CS_MODE] == mode
    assert block.state[CS_FALLS] == 1.0
    if mode == MODE_SWING_UP:
        assert command != 0.0, "pumping starts at once"
    else:
        assert command == 0.0
    assert step_at(block, math.pi) == (0.0 if mode != MODE_SWING_UP else pytest.approx(-5.0))


def test_idle_commands_nothing_and_a_bad_estimate_changes_no_mode():
    block = controller_block(modes_config(start_mode="idle"))
    assert step_at(block, math.pi, 1.0) == 0.0 and block.state[CS_MODE] == MODE_IDLE
    block = controller_block(modes_config())
    assert step_at(block, math.nan) == 0.0
    assert block.state[CS_MODE] == MODE_SWING_UP


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"start_mode": "upside"}, "start_mode must be one of"),
        ({"after_fall": "panic"}, "after_fall must be one of"),
        ({"catch_margin": 1.0}, "catch_margin must be a fraction"),
        ({"catch_hysteresis": -0.1}, "catch_hysteresis must be finite"),
        ({"settle_band": 0.0}, "settle_band must be positive"),
    ],
)
def test_bad_mode_settings_are_user_errors_naming_the_field(changes, match):
    with pytest.raises(UserError, match=match):
        modes_config(**changes)


def test_swing_up_without_the_plant_model_is_refused():
    with pytest.raises(UserError, match="needs the plant model"):
        ControllerConfig(K=(-1.0, -1.0, -0.01), start_mode="swing-up")


def test_the_bias_estimate_is_held_until_balance():
    sensors = dataclasses.replace(rig().sensors, pendulum_bias=0.01)
    params = dataclasses.replace(rig(), sensors=sensors)
    config = ControllerConfig.from_params(params, dt=DT, start_mode="swing-up",
                                          after_fall="swing-up")
    run = simulate(params, estimator="homd-bias", controller=config, duration=12.0,
                   theta0=math.pi)
    bias = run.estimate[:, 3]
    balancing = run.mode == MODE_BALANCE
    assert balancing.any(), "the run reached balance"
    # The gate for sample k is set by the mode after sample k − 1; sample 0 (the reset's
    # reading) is held, its estimate NaN.
    assert np.all(np.diff(bias[1:])[~balancing[1:-1]] == 0.0), "d̂ moved outside balance"
    assert np.all(bias[1 : np.argmax(balancing) + 1] == 0.0)
    assert abs(bias[-1] - 0.01) < 2e-3, f"balancing, d̂ learns the bias: {bias[-1]:.4f}"


def test_rig_swings_up_from_hanging_at_rest_and_balances_within_ten_seconds():
    config = modes_config()
    run = simulate(rig(), estimator="homd-bias", controller=config, duration=15.0,
                   theta0=math.pi)
    theta = np.remainder(run.theta + math.pi, 2 * math.pi) - math.pi
    inside = np.abs(theta) < 0.02
    window = round(5.0 / DT)
    starts = [i for i in range(len(theta) - window) if inside[i : i + window].all()]
    assert starts, "never balanced for 5 s"
    assert run.t[starts[0]] <= 10.0, f"balanced only from {run.t[starts[0]]:.2f} s"
    assert np.abs(run.wheel_speed).max() < SUPERVISOR_WHEEL_LIMIT
    assert run.balance_start <= 10.0 and MODE_NAMES[run.mode[-1]] == "balance"


# --- an independent simulation: the modes and the law written out, the plant by solve_ivp ---


def _reference_law(config, a1, b2, excess, rate, wheel):
    law, model = config.law, config.model
    back_emf = model.torque_constant * wheel
    high = min(config.max_current, (model.max_voltage - back_emf) / model.resistance)
    low = max(-config.max_current, (-model.max_voltage - back_emf) / model.resistance)
    if abs(rate) < law.start_speed and excess < 0:
        current = -high if rate >= 0 else -low
    else:
        current = law.gain * excess * rate
    if current * b2 * wheel > 0:
        speed = abs(wheel)
        if speed >= law.wheel_limit:
            current = 0.0
        elif speed > law.wheel_soft:
            current *= (law.wheel_limit - speed) / (law.wheel_limit - law.wheel_soft)
    return min(max(current, low), high)


def _reference_run(config, params, seconds):
    a1, b1, b2 = params.a1, params.b1, params.b2
    row = current_catching_bound(params, config.max_current * (1.0 - config.wheel_share))
    k1, k2, k3 = config.K
    x = np.array([math.pi, 0.0, 0.0])  # θ, θ̇, θ̇_r
    mode, settled, switches = "swing-up", 0.0, []
    target = (config.law.target_factor - 1.0) * 2.0 * a1
    held, previous_rate, previous_theta = math.nan, 0.0, 0.0
    for n in range(round(seconds / DT)):
        theta = (x[0] + math.pi) % (2 * math.pi) - math.pi
        if n > 0:  # the step's first sample is the reset's own reading: held
            z = row.row[0] * theta + row.row[1] * x[1] + row.row[2] * x[2]
            upright = abs(theta) <= config.tilt_limit
            if mode == "catch":
                settled = settled + DT if abs(theta) <= config.settle_band else 0.0
            before = mode
            if mode == "swing-up" and upright and abs(z) < config.catch_enter * row.reach:
                mode = "catch"
            elif mode in ("catch", "balance") and not upright:
                mode = "swing-up"
            elif mode == "catch" and abs(z) > config.catch_exit * row.reach:
                mode = "swing-up"
            elif mode == "catch" and settled >= config.settle_time:
                mode = "balance"
            if mode != before:
                settled, held = 0.0, math.nan
                switches.append((n, mode))
            if mode == "swing-up":
                # The energy judged at turning points and upright crossings, held between.
                if math.isnan(held) or previous_rate * x[1] <= 0.0:
                    held = 0.5 * x[1] ** 2 + a1 * (math.cos(theta) - 1.0) - target
                elif previous_theta * theta < 0.0 and abs(theta) < math.pi / 2:
                    held = 0.5 * x[1] ** 2 - target
                previous_rate, previous_theta = x[1], theta
                current = _reference_law(config, a1, b2, held, x[1], x[2])
            else:
                share = config.wheel_share * config.max_current
                lqr = -(k1 * theta + k2 * x[1] + min(max(k3 * x[2], -share), share))
                current = min(max(lqr, -config.max_current), config.max_current)
        else:
            current = 0.0

        def rhs(_t, s, current=current):
            accel = a1 * math.sin(s[0])
            return [s[1], accel + b1 * current, -accel + b2 * current]

        x = solve_ivp(rhs, (0.0, DT), x, rtol=1e-11, atol=1e-12).y[:, -1]
    return switches, x


def test_the_mode_machine_matches_an_independent_solve_ivp_simulation():
    params = ideal_rig()
    config = ControllerConfig.from_params(params, dt=DT, start_mode="swing-up",
                                          after_fall="swing-up")
    seconds = 7.5
    expected, final = _reference_run(config, params, seconds)
    run = simulate(params, estimator="true", controller=config, duration=seconds,
                   theta0=math.pi)
    changed = np.flatnonzero(np.diff(run.mode) != 0) + 1
    got = [(int(i), MODE_NAMES[run.mode[i]]) for i in changed]
    assert [m for _, m in got] == [m for _, m in expected], (got, expected)
    for (i, _), (j, _) in zip(got, expected, strict=True):
        assert abs(i - j) <= 2, f"switch at sample {i}, independently at {j}"
    assert expected[-1][1] == "balance"
    theta = (run.state[-1, 1] + math.pi) % (2 * math.pi) - math.pi
    assert theta == pytest.approx((final[0] + math.pi) % (2 * math.pi) - math.pi, abs=2e-3)
    assert run.state[-1, 2] == pytest.approx(final[2], abs=0.5)


def test_control_step_exposes_and_switches_the_mode():
    step = ControlStep(rig(), "homd-bias", modes_config(start_mode="idle"), DT)
    step.reset(math.pi, 0.0, timestamp=0.0)
    assert step.mode == MODE_IDLE and step.mode_name == "idle"
    assert math.isnan(step.balance_start)
    step.set_mode("swing-up")
    assert step.mode_name == "swing-up"
    command = step.tick(math.pi, 0.0, 0.0, timestamp=DT)
    assert command != 0.0, "pumping from rest pushes"
    with pytest.raises(ValueError, match="controller mode must be one of"):
        step.set_mode("dance")
    static = ControlStep(rig(), "homd-bias", ControllerConfig(K=(-1.0, -1.0, -0.01)), DT)
    with pytest.raises(ValueError, match="needs a controller with the plant model"):
        static.set_mode("swing-up")
