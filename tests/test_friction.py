"""The friction law (rwp_twin.plant.friction): its math, the parameter file's tables, and every
model of the rig held to the same torque at the same speed (issue 17, item 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.identify import model
from rwp_twin.identify.physical import lumped_of, params_of
from rwp_twin.params import ParameterError, params_from_toml, params_to_toml, rig
from rwp_twin.plant.friction import (
    LAW_SIZE,
    friction_torque,
    law_block,
    slope_bound,
    spin_down,
)
from rwp_twin.plant.kernels import (
    P_FRICTION_PENDULUM,
    P_FRICTION_WHEEL,
    P_SUBSTEP,
    constants_of,
    mechanics_derivative,
)
from rwp_twin.plant.simulated import SimulatedPlant, friction_laws, plant_params

RIG_TEXT = params_to_toml(rig())
"""The rig preset as a file (viscous friction only)."""

LAWS = """
[friction.pendulum]
law = "viscous+coulomb+stribeck"
coulomb = 0.002
coulomb_speed = 0.01
static = 0.003
stribeck_speed = 0.05

[friction.flywheel]
law = "viscous+coulomb+drag"
coulomb = 0.003
coulomb_speed = 0.1
drag = 2e-7
"""


def with_laws(text: str = LAWS, pendulum_viscous: float = 1e-4,
              wheel_viscous: float = 2e-5) -> str:
    """The rig file with nonzero viscous keys and the friction tables ``text``."""
    base = RIG_TEXT
    lines = []
    section = ""
    for line in base.splitlines():
        if line.startswith("["):
            section = line
        if line.startswith("friction = "):
            value = pendulum_viscous if section == "[pendulum]" else wheel_viscous
            line = f"friction = {value!r}"
        lines.append(line)
    return "\n".join(lines) + "\n" + text


def reference_torque(viscous: float, coulomb: float, speed_s: float, static: float | None,
                     speed_st: float, drag: float, w: float) -> float:
    """The law of docs/design.md §9 written out with numpy."""
    torque = viscous * w + coulomb * np.tanh(w / speed_s) + drag * w * abs(w)
    if static is not None:
        torque += (static - coulomb) * np.exp(-((w / speed_st) ** 2)) * np.tanh(w / speed_s)
    return float(torque)


SPEEDS = [-300.0, -20.0, -0.3, -0.01, 0.0, 1e-4, 0.02, 0.7, 5.0, 250.0]


@pytest.mark.parametrize("static", [None, 0.0, 0.5])
def test_the_law_is_the_formula(static: float | None) -> None:
    law = law_block(0.01, 0.2, 0.05, static, 0.3, 1e-3)
    for w in SPEEDS:
        expected = reference_torque(0.01, 0.2, 0.05, static, 0.3, 1e-3, w)
        assert friction_torque(law, 0, w) == pytest.approx(expected, rel=1e-14, abs=1e-16)
        # Odd in the speed: friction opposes motion either way.
        assert friction_torque(law, 0, -w) == -friction_torque(law, 0, w)


def test_the_slope_bound_bounds_the_slope() -> None:
    law = law_block(0.01, 0.2, 0.05, 0.5, 0.3, 1e-3)
    speeds = np.linspace(-100.0, 100.0, 200001)
    torque = np.array([friction_torque(law, 0, w) for w in speeds])
    slope = np.max(np.abs(np.diff(torque) / np.diff(speeds)))
    bound = slope_bound(law, 0, 100.0)
    assert slope <= bound
    assert slope > 0.5 * bound  # and is not a uselessly loose bound


def test_a_coast_follows_the_law() -> None:
    # I·ω̇ = −c_v·ω alone: ω(t) = ω0·exp(−c_v·t/I), angle ω0·I/c_v·(1 − exp(−c_v·t/I)).
    law = law_block(viscous=0.002)
    speed, angle = spin_down(law, 0, 0.001, 100.0, 0.5, 1e-3)
    assert speed == pytest.approx(100.0 * math.exp(-1.0), rel=1e-10)
    assert angle == pytest.approx(100.0 * 0.5 * (1.0 - math.exp(-1.0)), rel=1e-10)


def test_todays_files_read_as_viscous_laws() -> None:
    params = rig()
    assert params.friction.pendulum.terms == ("viscous",)
    assert params.friction.flywheel.terms == ("viscous",)
    assert "friction" not in params.to_dict()
    assert params_to_toml(params) == RIG_TEXT
    for law, viscous in zip(friction_laws(params), (params.pendulum.friction,
                                                     params.flywheel.friction), strict=True):
        for w in SPEEDS:
            assert friction_torque(law, 0, w) == viscous * w


def test_the_tables_round_trip() -> None:
    params = params_from_toml(with_laws(), "laws.toml")
    again = params_from_toml(params_to_toml(params), "again.toml")
    assert again == params
    assert params.friction.flywheel.terms == ("viscous", "coulomb", "drag")
    assert params.friction.flywheel.drag == 2e-7
    assert params.pendulum.friction == 1e-4


def test_a_table_may_carry_the_viscous_coefficient() -> None:
    text = with_laws('[friction.flywheel]\nlaw = "viscous+drag"\nviscous = 3e-5\ndrag = 1e-7\n',
                     wheel_viscous=0.0).replace("friction = 0.0\nmass", "mass")
    params = params_from_toml(text, "v.toml")
    assert params.flywheel.friction == 3e-5


@pytest.mark.parametrize(("table", "message"), [
    ('[friction.flywheel]\ncoulomb = 1.0\n', r"bad.toml: \[friction.flywheel\] law: missing"),
    ('[friction.flywheel]\nlaw = "viscous+air"\n', r"\[friction.flywheel\] law: 'viscous\+air'"),
    ('[friction.flywheel]\nlaw = "viscous"\ndrag = 1e-7\n',
     r"\[friction.flywheel\] drag: the law 'viscous' has no drag term"),
    ('[friction.flywheel]\nlaw = "viscous+coulomb"\ncoulomb = 0.1\n',
     r"\[friction.flywheel\] coulomb_speed: missing key"),
    ('[friction.pendulum]\nlaw = "viscous+stribeck"\nstatic = 1\nstribeck_speed = 1\n',
     r"\[friction.pendulum\] law: a stribeck term needs a coulomb term"),
    ('[friction.flywheel]\nlaw = "viscous+drag"\ndrag = -1.0\n',
     r"\[friction.flywheel\] drag: must not be negative"),
    ('[friction.flywheel]\nlaw = "viscous+coulomb"\ncoulomb = 0.1\ncoulomb_speed = 0\n',
     r"\[friction.flywheel\] coulomb_speed: must be positive"),
    ('[friction.rotor]\nlaw = "viscous"\n', r"\[friction.rotor\]: unknown joint"),
    ('[friction.flywheel]\nlaw = "viscous"\nviscosity = 1\n',
     r"\[friction.flywheel\] viscosity: unknown key"),
    ('[friction.flywheel]\nlaw = "viscous"\nviscous = 1e-5\n',
     r"\[friction.flywheel\] viscous: also given as \[flywheel\] friction"),
    ('[friction.flywheel]\nlaw = "drag"\ndrag = 1e-7\n',
     r"\[flywheel\] friction: the law 'drag' of \[friction.flywheel\] has no viscous term"),
])
def test_bad_tables_are_one_line_errors(table: str, message: str) -> None:
    with pytest.raises(ParameterError, match=message) as caught:
        params_from_toml(with_laws(table), "bad.toml")
    assert "\n" not in str(caught.value)


# --- one law everywhere -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def laws_params():
    return params_from_toml(with_laws(), "laws.toml")


def law_of_the_file(params, joint: str) -> np.ndarray:
    pivot, bearing = friction_laws(params)
    return pivot if joint == "pendulum" else bearing


WHEEL_SPEEDS = [-400.0, -30.0, -0.05, 0.03, 2.0, 90.0, 600.0]
PIVOT_SPEEDS = [-8.0, -0.2, -0.004, 0.02, 0.06, 1.5, 12.0]


def kernel_torques(p: np.ndarray, params) -> tuple[list[float], list[float]]:
    """(bearing, pivot) torques [N·m] the plant's kernels apply, from their accelerations."""
    c = constants_of(p)
    mobility = 1.0 / params.J + 1.0 / params.rotor_inertia
    bearing = [-mechanics_derivative(c, p, 0.0, 0.0, w, 0.0)[0] / mobility for w in WHEEL_SPEEDS]
    pivot = [-mechanics_derivative(c, p, 0.0, w, 0.0, 0.0)[1] * params.J for w in PIVOT_SPEEDS]
    return bearing, pivot


def file_torques(params) -> tuple[list[float], list[float]]:
    bearing = law_of_the_file(params, "flywheel")
    pivot = law_of_the_file(params, "pendulum")
    return ([friction_torque(bearing, 0, w) for w in WHEEL_SPEEDS],
            [friction_torque(pivot, 0, w) for w in PIVOT_SPEEDS])


def test_the_file_law_is_the_formula(laws_params) -> None:
    bearing, pivot = file_torques(laws_params)
    for w, torque in zip(WHEEL_SPEEDS, bearing, strict=True):
        expected = reference_torque(2e-5, 0.003, 0.1, None, 1.0, 2e-7, w)
        assert torque == pytest.approx(expected, rel=1e-13)
    for w, torque in zip(PIVOT_SPEEDS, pivot, strict=True):
        expected = reference_torque(1e-4, 0.002, 0.01, 0.003, 0.05, 0.0, w)
        assert torque == pytest.approx(expected, rel=1e-13)


def test_the_plant_kernels_apply_the_file_law(laws_params) -> None:
    # The real-time plant, the fused runner and the CAN emulators step SimulatedPlant; the
    # batch (Monte Carlo, region, sweeps, studies) builds the same vector with plant_params.
    expected = file_torques(laws_params)
    for p in (SimulatedPlant(laws_params).plant_params, plant_params(laws_params)):
        bearing, pivot = kernel_torques(p, laws_params)
        assert bearing == pytest.approx(expected[0], rel=1e-9, abs=1e-15)
        assert pivot == pytest.approx(expected[1], rel=1e-9, abs=1e-15)


def test_the_batch_rows_are_the_plants_vector(laws_params) -> None:
    from rwp_twin.sim.batch import _scenario_arrays

    p, *_ = _scenario_arrays([laws_params], ["true"], [None], 1e-3, 0, {})
    assert np.array_equal(p[0], SimulatedPlant(laws_params).plant_params)


def test_the_fused_runner_decelerates_by_the_law(laws_params) -> None:
    # The plant the runner steps, pendulum upright and at rest, wheel spinning, no current:
    # over a short step the wheel decelerates by f(ω)·(1/J + 1/J_r) (to O(dt)).
    plant = SimulatedPlant(laws_params)
    mobility = 1.0 / laws_params.J + 1.0 / laws_params.rotor_inertia
    bearing = law_of_the_file(laws_params, "flywheel")
    for w in (50.0, 400.0):
        plant.reset(theta0=0.0, wheel_speed0=w)
        dt = 1e-6
        plant.advance(0.0, dt)
        decel = (w - plant.state[2]) / dt
        assert decel / mobility == pytest.approx(friction_torque(bearing, 0, w), rel=1e-4)


def test_the_emulators_coast_on_the_law(laws_params) -> None:
    # Every family (ODrive, CANopen, moteus, MIT) is an EmulatorCore: its plant is
    # SimulatedPlant (above), and while the operator holds the pendulum the wheel coasts on
    # the bearing's law. The ODrive family stands for them (the coast is the core's).
    from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator

    core = OdriveEmulator(laws_params, EmulatorConfig(theta0=0.0, hold_when_idle=True),
                          rng_seed=1)
    core.plant.reset(theta0=0.0, wheel_speed0=300.0)
    core._coast_held(1e-5)
    decel = (300.0 - core.plant.state[2]) / 1e-5
    bearing = law_of_the_file(laws_params, "flywheel")
    torque = decel * laws_params.rotor_inertia
    assert torque == pytest.approx(friction_torque(bearing, 0, 300.0), rel=1e-4)


def identified(params):
    """The parameter set of the lumped constants identify would write for ``params``."""
    return params_of(lumped_of(params), params)


def lumped_torques(params) -> tuple[list[float], list[float]]:
    """(bearing, pivot) torques [N·m] of identify's simulator (and the fit monitor's)."""
    lumped = lumped_of(params)
    k, j = params.motor.torque_constant, params.J
    clamped = [-model.derivative(lumped.vector(), model.CLAMPED,
                                 np.array([0.0, 0.0, 0.0, w]), 0.0)[3]
               / (lumped.b1 + lumped.b2) * k for w in WHEEL_SPEEDS]
    free = [-model.derivative(lumped.vector(), model.FREE, np.array([0.0, w, 0.0, 0.0]),
                              0.0)[1] * j for w in PIVOT_SPEEDS]
    return clamped, free


def test_identifys_simulator_applies_the_same_law() -> None:
    # identify's lumped model knows viscous, Coulomb and drag with its own smoothing speeds
    # (0.01 rad/s pivot, 0.1 rad/s bearing): a file with those gives the same torques.
    text = with_laws(
        '[friction.pendulum]\nlaw = "viscous+coulomb+drag"\ncoulomb = 0.002\n'
        f'coulomb_speed = {model.PENDULUM_COULOMB_SPEED}\ndrag = 3e-5\n'
        '[friction.flywheel]\nlaw = "viscous+coulomb+drag"\ncoulomb = 0.003\n'
        f'coulomb_speed = {model.WHEEL_COULOMB_SPEED}\ndrag = 2e-7\n')
    params = params_from_toml(text, "lumped.toml")
    expected = file_torques(params)
    clamped, free = lumped_torques(params)
    assert clamped == pytest.approx(expected[0], rel=1e-9, abs=1e-15)
    assert free == pytest.approx(expected[1], rel=1e-9, abs=1e-15)
    # ... and what identify writes back reads as the same law in the plant.
    again = identified(params)
    bearing, pivot = kernel_torques(plant_params(again), again)
    assert bearing == pytest.approx(expected[0], rel=1e-9, abs=1e-15)
    assert pivot == pytest.approx(expected[1], rel=1e-9, abs=1e-15)


def test_the_fit_monitor_predicts_with_the_law() -> None:
    from rwp_twin.dashboard.fit_monitor import predict_segment
    from rwp_twin.identify.model import Lumped

    # No gravity (a1 = 0), no current, the wheel at rest: over 0.1 ms the pendulum swinging
    # at 3 rad/s is slowed by the pivot's law alone.
    lumped = Lumped(0.0, -1.5, 31.0, 0.04, 2.0, 0.0, 0.0, 0.05, 0.0)
    t = np.array([0.0, 1e-4])
    theta = predict_segment(lumped, t, np.zeros(2), np.array([math.pi, 3.0, 0.0, 0.0]), False)
    law = model.laws(lumped.vector())
    decel = friction_torque(law, 0, 3.0)
    # θ(t) = π + 3t − ½·f(3)·t² + O(f'·f·t³): 1e-13 rad at t = 1e-4 s.
    assert theta[1] == pytest.approx(math.pi + 3.0 * 1e-4 - 0.5 * decel * 1e-8, abs=2e-13)


def test_the_plant_resolves_the_steepest_law(laws_params) -> None:
    p = plant_params(laws_params)
    mobility = 1.0 / laws_params.J + 1.0 / laws_params.rotor_inertia
    rate = max(slope_bound(p, P_FRICTION_PENDULUM) / laws_params.J,
               slope_bound(p, P_FRICTION_WHEEL) * mobility)
    assert p[P_SUBSTEP] == pytest.approx(min(1e-3, 0.25 / rate))
    assert len(p[P_FRICTION_WHEEL:P_FRICTION_WHEEL + LAW_SIZE]) == LAW_SIZE


def test_the_region_stop_rule_refuses_a_law_beyond_viscous(laws_params) -> None:
    # The early stop's proof (sim/stop_rule) is for viscous friction: a file's Coulomb or drag
    # law must not run under it, any more than the --coulomb-* options.
    from rwp_twin.sim.batch import run_batch

    with pytest.raises(ValueError, match=r"friction.flywheel = viscous\+coulomb\+drag"):
        run_batch(laws_params, theta0=0.01, stop_rule=np.zeros(8), duration=0.01)
    assert laws_params.friction.beyond_viscous() == [
        "friction.pendulum = viscous+coulomb+stribeck", "friction.flywheel = viscous+coulomb+drag"]
    assert rig().friction.beyond_viscous() == []
