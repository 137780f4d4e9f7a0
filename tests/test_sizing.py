"""Flywheel sizing checked against math: the published curve, the two methods against each
other, the note's eigenvector formula, the linear solution in closed form, a solve_ivp
reference, the stopping rule's invariant and the integrator's step convergence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from rwp_twin import model as M
from rwp_twin.errors import UserError
from rwp_twin.params import ALUMINIUM_DENSITY, Flywheel, Params, design_study, rig
from rwp_twin.sizing import (
    FAILURE,
    SUCCESS,
    flywheel_sweep,
    linear_max_tilt,
    nonlinear_max_tilt,
    trajectory_outcome,
    voltage_mode_matrices,
)
from rwp_twin.sizing.nonlinear import _derivative, integration_settings, upper_bracket
from rwp_twin.sizing.reference import _voltage_mode_rhs, reference_max_tilt

SWEEP = np.linspace(0.0, 0.4, 201)
BOTH_SETS = {"ids": ["design", "rig-disk-friction"]}


def _rig_with_disk(friction: bool = False) -> Params:
    """The rig's pendulum and motor carrying a 10 mm aluminium disk on a 0.2 kg motor."""
    p = rig()
    p = dataclasses.replace(
        p,
        flywheel=Flywheel(
            distance=p.flywheel.distance,
            diameter=0.15,
            thickness=0.010,
            density=ALUMINIUM_DENSITY,
            hub_inertia=2e-5,
            hub_mass=0.2,
            friction=2e-4 if friction else 0.0,
        ),
    )
    if friction:
        p = dataclasses.replace(p, pendulum=dataclasses.replace(p.pendulum, friction=3e-3))
    return p


@pytest.fixture(scope="module")
def design() -> dict:
    """Both methods over the note's 201-point sweep (computed once for the module)."""
    sweep = flywheel_sweep(design_study(), SWEEP)
    return {
        "sweep": sweep,
        "linear": linear_max_tilt(sweep),
        "nonlinear": nonlinear_max_tilt(sweep),
    }


# --- the sweep's constants and matrices are the model's ---------------------------------


@pytest.mark.parametrize("p", [design_study(), _rig_with_disk(friction=True)], **BOTH_SETS)
def test_compiled_right_hand_side_equals_the_model(p: Params) -> None:
    """Also catches a stale numba cache: the kernels inline model.py's, which numba's
    cache does not track."""
    rng = np.random.default_rng(1)
    sweep = flywheel_sweep(p, np.array([0.05, 0.2]))
    for i, d in enumerate(sweep.diameters):
        q = p.with_diameter(float(d))
        for _ in range(10):
            x = np.array([0.0, rng.uniform(-1.5, 0), rng.uniform(-700, 700), rng.uniform(-5, 5)])
            expected = M.derivative_voltage(q, x, -q.motor.max_voltage)
            got = _derivative(sweep.plant_constants(i), -sweep.max_voltage, x[1], x[3], x[2])
            np.testing.assert_allclose(got, expected[[1, 3, 2]], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("p", [design_study(), _rig_with_disk(friction=True)], **BOTH_SETS)
def test_sweep_constants_equal_params_with_diameter(p: Params) -> None:
    diameters = np.array([0.0, 0.013, 0.114, 0.4])
    sweep = flywheel_sweep(p, diameters)
    for i, d in enumerate(diameters):
        expected = M.plant_constants(p.with_diameter(float(d)))._replace(L=0.0)
        np.testing.assert_allclose(sweep.plant_constants(i), expected, rtol=1e-14, atol=0)
        a, b = voltage_mode_matrices(sweep)
        a_model, b_model = M.linearize_voltage(p.with_diameter(float(d)))
        np.testing.assert_allclose(a[i], a_model, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(b[i], b_model, rtol=1e-13, atol=1e-15)


def test_sweep_rejects_a_rotor_given_as_mass_and_inertia() -> None:
    no_disk = rig().with_flywheel(thickness=None, density=None)
    with pytest.raises(UserError, match=r"rig file: \[flywheel\] thickness, density: missing"):
        flywheel_sweep(no_disk, SWEEP, "rig file")


def test_sweep_rejects_diameter_zero_without_hub_inertia() -> None:
    p = design_study().with_flywheel(hub_inertia=0.0)
    with pytest.raises(UserError, match=r"hub_inertia: is 0"):
        flywheel_sweep(p, SWEEP, "x.toml")
    assert len(flywheel_sweep(p, SWEEP[1:])) == 200


@pytest.mark.parametrize("bad", [[], [-0.1, 0.2], [0.1, math.nan], [[0.1]]])
def test_sweep_rejects_bad_diameters(bad: list) -> None:
    with pytest.raises(UserError, match="diameters"):
        flywheel_sweep(design_study(), np.array(bad))


# --- semi-analytic method -----------------------------------------------------------------


PUBLISHED_DIAMETERS = (0.112, 0.114)
"""docs/design.md §3 (the authors' sweep): the best diameter is 0.112–0.114 m [m]."""
PUBLISHED_THETA = (0.235, 0.245)
"""docs/design.md §3: the best diameter allows θ0 ≈ 0.24 rad. Published with two significant
digits, 0.24 stands for any value that rounds to it, [0.235, 0.245) rad: that is the
tolerance (the methods' own accuracy is checked against math by the tests below)."""


@pytest.mark.parametrize("method", ["linear", "nonlinear"])
def test_both_methods_reproduce_the_published_optimum(design: dict, method: str) -> None:
    theta = design[method].theta
    best = int(np.argmax(theta))
    low, high = PUBLISHED_DIAMETERS
    # The 201-point sweep has a 2 mm step: its best point must be one of the published
    # range's grid points.
    assert low - 1e-12 <= SWEEP[best] <= high + 1e-12, f"best diameter {SWEEP[best]} m"
    assert PUBLISHED_THETA[0] <= theta[best] < PUBLISHED_THETA[1], f"θ0 {theta[best]} rad"


def test_eigenvalues_one_positive_two_negative_real(design: dict) -> None:
    lam = design["linear"].eigenvalues
    assert lam.shape == (201, 3)
    assert not np.iscomplexobj(lam), "numpy returns a real array only if every root is real"
    assert np.all(lam[:, 0] > 0)
    assert np.all((lam[:, 1] < 0) & (lam[:, 2] < lam[:, 1]))


def test_linear_equals_the_notes_eigenvector_formula() -> None:
    """V with columns (k²/JR, k²/JR·λ, λ² − a1), λ the roots of the model's polynomial."""
    p = design_study()
    sweep = flywheel_sweep(p, SWEEP[::10])
    theta = linear_max_tilt(sweep).theta
    for i, d in enumerate(sweep.diameters):
        q = p.with_diameter(float(d))
        a, b = M.linearize_voltage(q)
        lam = np.sort(np.roots(M.voltage_characteristic_polynomial(q)).real)[::-1]
        c = q.motor.torque_constant**2 / (q.J * q.motor.resistance)
        v = np.array([np.full(3, c), c * lam, lam**2 - q.a1])
        np.testing.assert_allclose(a @ v, v * lam, rtol=1e-9, atol=1e-9)
        w = np.linalg.inv(v)
        b1 = w[0] @ b * -q.motor.max_voltage
        assert theta[i] == pytest.approx(abs(b1) / lam[0] / abs(w[0, 0]), rel=1e-9)


@pytest.mark.parametrize("p", [design_study(), _rig_with_disk(friction=True)], **BOTH_SETS)
def test_linear_boundary_separates_crossing_from_falling(p: Params) -> None:
    """Closed-form solution of Ẋ = AX + BU: just inside θ crosses 0, just outside it never does."""
    sweep = flywheel_sweep(p, np.array([0.05, 0.12, 0.3]))
    result = linear_max_tilt(sweep)
    a_all, b_all = voltage_mode_matrices(sweep)
    for i in range(len(sweep)):
        a, b, theta0 = a_all[i], b_all[i] * -sweep.max_voltage, result.theta[i]
        # z = X + A⁻¹BU obeys ż = Az, so z(t + δ) = e^{Aδ}·z(t) exactly.
        forced = np.linalg.solve(a, b)
        propagate = expm(a * (25 / result.eigenvalues[i, 0]) / 2000)
        for scale, crosses in ((0.999, True), (1.001, False)):
            z = np.array([-scale * theta0, 0.0, 0.0]) + forced
            th = []
            for _ in range(2000):
                z = propagate @ z
                th.append(z[0] - forced[0])
            assert (max(th) > 0) == crosses


# --- nonlinear method ---------------------------------------------------------------------


def test_nonlinear_agrees_with_linear_within_2_percent(design: dict) -> None:
    lin, non = design["linear"].theta, design["nonlinear"].theta
    big = lin > 0.01
    assert big.all(), "every diameter of the design sweep recovers more than 0.01 rad"
    np.testing.assert_allclose(non[big], lin[big], rtol=0.02)
    best = int(np.argmax(non))
    assert 0.110 <= SWEEP[best] <= 0.116


def test_nonlinear_never_reaches_its_horizon(design: dict) -> None:
    """No trajectory was left undecided, so a longer horizon cannot change any θ0."""
    assert design["nonlinear"].undecided.sum() == 0


def test_nonlinear_step_convergence() -> None:
    """Halving the RK4 step moves θ0 by ≪ the 1e-4 rad bisection tolerance."""
    sweep = flywheel_sweep(design_study(), SWEEP[::8])
    coarse = nonlinear_max_tilt(sweep, tolerance=1e-10).theta
    fine = nonlinear_max_tilt(sweep, tolerance=1e-10, step_scale=0.125).theta
    assert np.max(np.abs(coarse - fine)) < 1e-6


@pytest.mark.parametrize(
    ("p", "diameter"),
    [
        (design_study(), 0.0),
        (design_study(), 0.114),
        (design_study(), 0.3),
        (_rig_with_disk(True), 0.1),
    ],
    ids=["design-0", "design-0.114", "design-0.3", "rig-friction-0.1"],
)
def test_nonlinear_agrees_with_solve_ivp_reference(p: Params, diameter: float) -> None:
    fast = nonlinear_max_tilt(flywheel_sweep(p, np.array([diameter]))).theta[0]
    assert fast == pytest.approx(reference_max_tilt(p, diameter), abs=2e-4)
    # Tighter, so the integrators are compared and not only the bisection grids:
    # 1e-7 rad brackets plus RK4 and RK45 errors of ~3e-8 rad.
    fast = nonlinear_max_tilt(flywheel_sweep(p, np.array([diameter])), tolerance=1e-7).theta[0]
    assert fast == pytest.approx(reference_max_tilt(p, diameter, tolerance=1e-7), abs=1e-6)


@pytest.mark.parametrize("friction", [False, True], ids=["frictionless", "friction"])
def test_other_parameter_set_linear_and_nonlinear_agree(friction: bool) -> None:
    """The rig's lighter pendulum with a disk recovers up to ~0.6 rad, where sin θ ≠ θ.

    Within 2% while θ ≤ 0.3 rad (sin θ/θ ≥ 0.985). Everywhere, since sin θ/θ falls
    with |θ|, the gravity stiffness on the way up lies between ml·g·sin θ0/θ0 and
    ml·g, so θ0 lies between the linear answers for those two stiffnesses.
    """
    sweep = flywheel_sweep(_rig_with_disk(friction), np.linspace(0.02, 0.4, 96))
    lin = linear_max_tilt(sweep).theta
    nonlinear = nonlinear_max_tilt(sweep)
    non = nonlinear.theta
    assert nonlinear.undecided.sum() == 0
    small = lin <= 0.3
    assert 10 <= small.sum() <= 86
    np.testing.assert_allclose(non[small], lin[small], rtol=0.02)
    softer = dataclasses.replace(sweep, mlg=sweep.mlg * np.sin(non) / non)
    upper = linear_max_tilt(softer).theta
    tol = nonlinear.tolerance
    assert np.all(lin - tol <= non) and np.all(non <= upper + tol)
    assert np.max(upper - lin) > 100 * tol, "the bracket test has teeth: sin θ matters here"


# --- the stopping rule --------------------------------------------------------------------


def _dense(p: Params, theta0: float, t_end: float):  # scipy's OdeResult
    """A tight reference trajectory from θ = −θ0 at rest under full voltage, no events."""
    x0 = [0.0, -theta0, 0.0, 0.0]
    rhs = _voltage_mode_rhs(p)
    return solve_ivp(rhs, (0, t_end), x0, rtol=1e-10, atol=1e-12, dense_output=True)


@pytest.mark.parametrize("p", [design_study(), _rig_with_disk(friction=True)], **BOTH_SETS)
def test_stopping_rule_decides_inside_and_outside(p: Params) -> None:
    d = 0.114
    sweep = flywheel_sweep(p, np.array([d]))
    theta_c = nonlinear_max_tilt(sweep).theta[0]
    _, horizon = integration_settings(sweep)
    lam1 = 30.0 / horizon[0]

    outcome, t_success = trajectory_outcome(sweep, 0, 0.8 * theta_c)
    assert outcome == SUCCESS
    solution = _dense(p.with_diameter(d), 0.8 * theta_c, t_success)
    t = np.linspace(1e-3, t_success, 500)
    assert np.all(solution.sol(t)[3] > 0), "on the way up θ̇ stays positive"

    outcome, t_fail = trajectory_outcome(sweep, 0, 1.2 * theta_c)
    assert outcome == FAILURE
    assert t_fail < 3.0 / lam1, "a clear failure is detected within a few unstable time constants"
    solution = _dense(p.with_diameter(d), 1.2 * theta_c, 10.0)
    t = np.linspace(t_fail, 10.0, 20000)
    th, th_dot = solution.sol(t)[1], solution.sol(t)[3]
    falling = slice(0, int(np.argmax(th <= -math.pi / 2)))
    assert falling.stop > 0, "the pendulum falls past horizontal within 10 s"
    assert np.all(th_dot[falling] <= 1e-9), "θ̇ ≤ 0 until the pendulum passes horizontal"
    # Not part of the proof: afterwards it swings through hanging with little damping;
    # here it comes back up to neither upright (0 nor −2π).
    assert th.max() < 0 and th.min() > -2 * math.pi


def test_stopping_rule_immediate_failure_at_the_upper_bracket() -> None:
    """At sin θ0 = (k/R)·U_max / (ml·g), θ̈(0) = 0: fails at t = 0, and just below it succeeds
    at first (θ̈(0) > 0) but still fails."""
    p = design_study()
    sweep = flywheel_sweep(p, np.array([0.2]))
    upper = upper_bracket(float(sweep.mlg[0]), sweep.stall_torque)
    assert math.sin(upper) * sweep.mlg[0] == pytest.approx(sweep.stall_torque, rel=1e-12)
    assert trajectory_outcome(sweep, 0, upper) == (FAILURE, 0.0)
    outcome, t_fail = trajectory_outcome(sweep, 0, upper * 0.999)
    assert outcome == FAILURE and t_fail > 0
    assert upper_bracket(1.0, 2.0) == pytest.approx(math.pi / 2)
