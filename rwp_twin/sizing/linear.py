"""Semi-analytic sizing (seed §2.2): the recoverable tilt of the linearised voltage-mode plant.

With sin θ ≈ θ and U = −U_max constant, Ẋ = A·X + B·U for X = (θ, θ̇, θ̇_r).
A = V·Λ·V⁻¹ with λ1 > 0 > λ2 > λ3; in modal coordinates y = V⁻¹·X the unstable
one obeys ẏ1 = λ1·y1 + b1, b1 = (V⁻¹·B·U)_1, whose only rest point is
y1* = −b1/λ1. From X0 = (−θ0, 0, 0), y1(0) = −θ0·(V⁻¹)_11: beyond y1* the
unstable mode carries θ through 0, short of it θ falls back. The boundary
y1(0) = y1* gives

    θ0 = b1 / (λ1·(V⁻¹)_11),

independent of how the eigenvectors are scaled. All diameters are done at once
with numpy's batched 3×3 eigen-decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwp_twin.sizing.sweep import FlywheelSweep


@dataclass(frozen=True)
class LinearSizing:
    """Result of the semi-analytic method over a sweep."""

    theta: np.ndarray
    """Largest recoverable tilt θ0 at each diameter [rad]; NaN where A has no real λ1 > 0."""
    eigenvalues: np.ndarray
    """Eigenvalues of the voltage-mode A, shape (n, 3), by decreasing real part [1/s].

    Real dtype when every eigenvalue of the sweep is real, complex otherwise.
    """


def voltage_mode_matrices(sweep: FlywheelSweep) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the voltage-mode linearisation at each diameter: shapes (n, 3, 3), (n, 3).

    The same matrices as :func:`rwp_twin.model.linearize_voltage` (friction
    kept; the back-EMF adds k²/R to the rotor damping), built for all diameters.
    """
    k, r = sweep.torque_constant, sweep.resistance
    rotor_damping = sweep.rotor_friction + k * k / r
    j, jr = sweep.J, sweep.rotor_inertia
    a1 = sweep.mlg / j
    ratio = (j + jr) / (j * jr)
    cp = sweep.pivot_friction
    a = np.zeros((len(sweep), 3, 3))
    a[:, 0, 1] = 1.0
    a[:, 1, 0] = a1
    a[:, 1, 1] = -cp / j
    a[:, 1, 2] = rotor_damping / j
    a[:, 2, 0] = -a1
    a[:, 2, 1] = cp / j
    a[:, 2, 2] = -ratio * rotor_damping
    b = np.zeros((len(sweep), 3))
    b[:, 1] = -(k / r) / j
    b[:, 2] = ratio * (k / r)
    return a, b


def voltage_mode_eigenvalues(sweep: FlywheelSweep) -> np.ndarray:
    """Eigenvalues of the voltage-mode A at each diameter, by decreasing real part [1/s]."""
    a, _ = voltage_mode_matrices(sweep)
    lam = np.linalg.eigvals(a)
    return np.take_along_axis(lam, np.argsort(-lam.real, axis=1), axis=1)


def linear_max_tilt(sweep: FlywheelSweep) -> LinearSizing:
    """The semi-analytic largest recoverable tilt θ0 [rad] at every diameter of ``sweep``."""
    a, b = voltage_mode_matrices(sweep)
    lam, vectors = np.linalg.eig(a)
    order = np.argsort(-lam.real, axis=1)
    lam = np.take_along_axis(lam, order, axis=1)
    vectors = np.take_along_axis(vectors, order[:, None, :], axis=2)
    unstable_row = np.linalg.inv(vectors)[:, 0, :]
    b1 = np.einsum("nj,nj->n", unstable_row, b) * -sweep.max_voltage
    lam1 = lam[:, 0]
    theta = b1 / (lam1 * unstable_row[:, 0])
    # The unstable eigenvector is real whenever λ1 is, so θ0 is real up to rounding;
    # a negative value would mean no boundary on the θ < 0 side.
    usable = (np.abs(lam1.imag) == 0) & (lam1.real > 0) & (theta.real > 0)
    return LinearSizing(theta=np.where(usable, theta.real, np.nan), eigenvalues=lam)
