"""Equations of motion checked against math: the note's explicit form, finite-difference
Jacobians, eigenvalue signs, energy conservation and equilibria."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rwp_twin import model as M
from rwp_twin import params as P

SWEEP = np.linspace(0.0, 0.4, 201)


def _with_friction(p: P.Params) -> P.Params:
    import dataclasses

    return dataclasses.replace(
        p,
        pendulum=dataclasses.replace(p.pendulum, friction=2e-3),
        flywheel=dataclasses.replace(p.flywheel, friction=5e-4),
    )


PARAM_SETS = {
    "design-study": P.design_study(),
    "rig": P.rig(),
    "rig-with-friction": _with_friction(P.rig()),
}


@pytest.mark.parametrize("p", PARAM_SETS.values(), ids=PARAM_SETS.keys())
def test_mass_matrix_form_equals_note_explicit_equations(p: P.Params) -> None:
    """M q̈ + G = T solved numerically equals the note's hand-solved accelerations."""
    rng = np.random.default_rng(0)
    J, Jr, mlg = p.J, p.rotor_inertia, p.ml * p.gravity
    Cp, Cr = p.pendulum.friction, p.flywheel.friction
    for _ in range(20):
        q = rng.uniform(-3, 3, 2)
        qd = rng.uniform(-50, 50, 2)
        tau = rng.uniform(-0.5, 0.5)
        qdd = np.linalg.solve(
            M.mass_matrix(p), M.generalized_forces(p, qd, tau) - M.gravity_vector(p, q)
        )
        wheel_ddot = (
            (J + Jr) / (J * Jr) * (tau - Cr * qd[0]) - mlg / J * math.sin(q[1]) + Cp / J * qd[1]
        )
        theta_ddot = -tau / J + mlg / J * math.sin(q[1]) - Cp / J * qd[1] + Cr / J * qd[0]
        kernel = M.accelerations(M.plant_constants(p), q[1], qd[1], qd[0], tau)
        np.testing.assert_allclose(qdd, [wheel_ddot, theta_ddot], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(kernel, qdd, rtol=1e-12, atol=1e-9)


def _reduced(f, p: P.Params, X: np.ndarray, u: float) -> np.ndarray:
    """Nonlinear derivative of X = (θ, θ̇, θ̇_r); θ_r is cyclic and does not enter."""
    x = np.array([0.0, X[0], X[2], X[1]])
    dx = f(p, x, u)
    return np.array([dx[1], dx[3], dx[2]])


def _fd_jacobian(f, p: P.Params, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central differences at upright, zero input."""
    X0 = np.zeros(3)
    A = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        A[:, i] = (_reduced(f, p, X0 + e, 0.0) - _reduced(f, p, X0 - e, 0.0)) / (2 * h)
    B = (_reduced(f, p, X0, h) - _reduced(f, p, X0, -h)) / (2 * h)
    return A, B


@pytest.mark.parametrize("p", PARAM_SETS.values(), ids=PARAM_SETS.keys())
@pytest.mark.parametrize(
    ("nonlinear", "linear"),
    [
        (M.derivative_current, M.linearize_current),
        (M.derivative_voltage, M.linearize_voltage),
    ],
    ids=["current", "voltage"],
)
def test_analytic_jacobians_equal_finite_differences(p: P.Params, nonlinear, linear) -> None:
    A, B = linear(p)
    A_fd, B_fd = _fd_jacobian(nonlinear, p)
    # Central differences with h = 1e-6 on entries of order 1–1e3: truncation
    # O(h²·f''') is ~1e-10 and round-off ~1e-16·f/h ~ 1e-7 at worst.
    np.testing.assert_allclose(A, A_fd, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-6)


def test_linearisations_match_the_note_without_friction() -> None:
    p = P.design_study()
    J, Jr, k, R, a1 = p.J, p.rotor_inertia, 0.0369, 0.608, p.a1
    A, B = M.linearize_voltage(p)
    np.testing.assert_allclose(
        A,
        [[0, 1, 0], [a1, 0, k * k / (J * R)], [-a1, 0, -(J + Jr) * k * k / (J * Jr * R)]],
        rtol=1e-14,
    )
    np.testing.assert_allclose(B, [0, -k / (J * R), (J + Jr) * k / (J * Jr * R)], rtol=1e-14)
    A, B = M.linearize_current(p)
    np.testing.assert_allclose(A, [[0, 1, 0], [a1, 0, 0], [-a1, 0, 0]], rtol=1e-14)
    np.testing.assert_allclose(B, [0, p.b1, p.b2], rtol=1e-14)


@pytest.mark.parametrize("diameter", SWEEP)
def test_voltage_mode_eigenvalues_one_positive_two_negative(diameter: float) -> None:
    p = P.design_study().with_diameter(float(diameter))
    A, _ = M.linearize_voltage(p)
    eig = np.linalg.eigvals(A)
    assert np.all(np.abs(eig.imag) < 1e-9 * np.abs(eig).max())
    eig = np.sort(eig.real)
    assert eig[0] < 0 and eig[1] < 0 and eig[2] > 0
    # the polynomial's roots are the same numbers
    roots = np.sort(np.roots(M.voltage_characteristic_polynomial(p)).real)
    np.testing.assert_allclose(roots, eig, rtol=1e-9)


def test_characteristic_polynomial_note_form_and_sign_argument() -> None:
    """The note's χ(λ) = −det(λE − A) and its sign facts: χ(0) > 0, χ(−√a1) < 0."""
    p = P.design_study()
    J, Jr, k, R, mlg = p.J, p.rotor_inertia, 0.0369, 0.608, p.ml * p.gravity
    chi = np.array([-1.0, -(k * k) * (Jr + J) / (Jr * J * R), mlg / J, mlg * k * k / (Jr * J * R)])
    np.testing.assert_allclose(-M.voltage_characteristic_polynomial(p), chi, rtol=1e-14)
    assert np.polyval(chi, 0.0) > 0
    assert np.polyval(chi, -math.sqrt(p.a1)) == pytest.approx(-mlg * k * k / (J * J * R), rel=1e-12)


@pytest.mark.parametrize("p", [P.design_study(), P.rig()], ids=["design-study", "rig"])
def test_energy_conserved_without_friction_and_input(p: P.Params) -> None:
    x0 = np.array([0.3, 2.5, 40.0, -1.0])  # large swings through the bottom, wheel spinning
    sol = solve_ivp(
        lambda t, x: M.derivative_current(p, x, 0.0),
        (0.0, 10.0),
        x0,
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
        dense_output=False,
        t_eval=np.linspace(0, 10, 101),
    )
    energies = np.array([M.energy(p, x) for x in sol.y.T])
    scale = abs(energies[0]) + 0.5 * p.J * 1.0  # avoid an accidental near-zero total
    assert np.max(np.abs(energies - energies[0])) / scale < 1e-8


def test_friction_dissipates_energy() -> None:
    p = _with_friction(P.rig())
    x = np.array([0.0, 2.5, 40.0, -1.0])
    dx = M.derivative_current(p, x, 0.0)
    # dE/dt = ∂E/∂x · ẋ must equal −C_p θ̇² − C_r θ̇_r²
    J, Jr, mlg = p.J, p.rotor_inertia, p.ml * p.gravity
    grad = np.array([0.0, -mlg * math.sin(x[1]), Jr * (x[2] + x[3]), J * x[3] + Jr * (x[2] + x[3])])
    power = grad @ dx
    assert power == pytest.approx(-2e-3 * x[3] ** 2 - 5e-4 * x[2] ** 2, rel=1e-12)


@pytest.mark.parametrize("theta", [0.0, math.pi])
@pytest.mark.parametrize("p", PARAM_SETS.values(), ids=PARAM_SETS.keys())
def test_upright_and_hanging_are_equilibria(theta: float, p: P.Params) -> None:
    x = np.array([1.234, theta, 0.0, 0.0])
    np.testing.assert_allclose(M.derivative_current(p, x, 0.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(M.derivative_voltage(p, x, 0.0), 0.0, atol=1e-12)
    with_l = P.Params(
        pendulum=p.pendulum,
        flywheel=p.flywheel,
        motor=P.Motor(**{**p.motor.__dict__, "inductance": 1e-4}),
    )
    np.testing.assert_allclose(
        M.derivative_voltage_inductance(with_l, np.append(x, 0.0), 0.0), 0.0, atol=1e-12
    )


def test_hanging_is_stable_and_upright_unstable() -> None:
    A, _ = M.linearize_current(P.rig())
    assert np.max(np.linalg.eigvals(A).real) > 0
    # about θ = π, sin θ ≈ −(θ − π): flip the sign of a1
    A_down = A.copy()
    A_down[1:, 0] *= -1
    eig = np.linalg.eigvals(A_down)
    assert np.max(eig.real) <= 1e-12


def test_inductance_model_tends_to_voltage_model_for_small_inductance() -> None:
    """With L → 0 the electrical state follows I = (U − kθ̇_r)/R (singular perturbation)."""
    base = P.design_study()
    p = P.Params(
        pendulum=base.pendulum,
        flywheel=base.flywheel,
        motor=P.Motor(**{**base.motor.__dict__, "inductance": 1e-6}),
    )
    x0 = np.array([0.0, -0.1, 0.0, 0.0])
    u = -24.0
    slow = solve_ivp(
        lambda t, x: M.derivative_voltage(p, x, u), (0, 0.5), x0, rtol=1e-10, atol=1e-12
    )
    fast = solve_ivp(
        lambda t, x: M.derivative_voltage_inductance(p, x, u),
        (0, 0.5),
        np.append(x0, u / p.motor.resistance),
        method="Radau",
        rtol=1e-10,
        atol=1e-12,
    )
    # electrical time constant L/R ≈ 1.6 µs: the difference is O(L/R) relative
    np.testing.assert_allclose(fast.y[:4, -1], slow.y[:, -1], rtol=1e-4, atol=1e-6)


def test_inductance_model_needs_inductance() -> None:
    with pytest.raises(ValueError, match="inductance"):
        M.derivative_voltage_inductance(P.rig(), np.zeros(5), 0.0)
