"""Semi-analytic catching bound: seed §2.2 generalised from (θ0, 0, 0) to any (θ, θ̇, θ̇_r).

Linearised about upright, Ẋ = A·X + B·u with X = (θ, θ̇, θ̇_r) and an input that
saturates at |u| ≤ u_max (the clamped current, or the terminal voltage). A has
exactly one real eigenvalue λ1 > 0. With w the left eigenvector of λ1
(wᵀA = λ1·wᵀ), the unstable modal coordinate z = wᵀX obeys

    ż = λ1·z + (wᵀB)·u,

whatever the other modes do. With |u| ≤ u_max, ż has the sign of z as soon as
|z| > |wᵀB|·u_max/λ1 =: z_max, and then |z| grows without bound: no input can
bring the linear plant back. Inside, u = −u_max·sign(z·wᵀB) drives z to 0. So
the set of states from which the saturated linear plant can be caught is the
slab |wᵀX| < z_max. At X0 = (−θ0, 0, 0) and the voltage input this is exactly
:func:`rwp_twin.sizing.linear.linear_max_tilt` (``tests/test_catching_bound.py``
checks the two against each other).

The bound is independent of how w is scaled; here w is scaled so that its θ
component is 1, which makes z a tilt [rad] and z_max the largest catchable tilt
at rest. It is an outer bound for a particular controller (the LQR with its
clamp, rate and estimator catches less) and exact only for the linearised plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwp_twin.model import linearize_current, linearize_voltage
from rwp_twin.params import Params


@dataclass(frozen=True)
class CatchingBound:
    """The slab |row·X| < reach of states the saturated linear plant can be caught from."""

    row: np.ndarray
    """w, the unstable left eigenvector scaled so that row[0] = 1 (X = (θ, θ̇, θ̇_r))."""
    growth_rate: float
    """λ1, the unstable eigenvalue [1/s]."""
    reach: float
    """z_max = |wᵀB|·u_max/λ1 [rad]: the largest catchable tilt with θ̇ = θ̇_r = 0."""

    def margin(self, theta: object, theta_dot: object, wheel_speed: object = 0.0) -> np.ndarray:
        """reach − |row·X| [rad] (broadcasting): positive inside the slab, negative outside."""
        z = (
            self.row[0] * np.asarray(theta, dtype=float)
            + self.row[1] * np.asarray(theta_dot, dtype=float)
            + self.row[2] * np.asarray(wheel_speed, dtype=float)
        )
        return np.asarray(self.reach - np.abs(z), dtype=float)

    def theta_limits(
        self, theta_dot: object, wheel_speed: object = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The slab's edges along θ at each θ̇ [rad/s] and θ̇_r [rad/s]: (θ_low, θ_high) [rad]."""
        offset = self.row[1] * np.asarray(theta_dot, dtype=float) + self.row[2] * np.asarray(
            wheel_speed, dtype=float
        )
        return -self.reach - offset, self.reach - offset


def _bound(a: np.ndarray, b: np.ndarray, input_limit: float) -> CatchingBound:
    if not (np.isfinite(input_limit) and input_limit > 0):
        raise ValueError(f"the input limit must be positive and finite, got {input_limit!r}")
    lam, left = np.linalg.eig(a.T)
    real = np.abs(lam.imag) <= 1e-12 * max(1.0, float(np.max(np.abs(lam))))
    candidates = np.flatnonzero(real & (lam.real > 0))
    if candidates.size != 1:
        raise ValueError(f"expected one real unstable eigenvalue, got {lam.tolist()}")
    index = int(candidates[0])
    w = left[:, index].real
    if w[0] == 0:
        raise ValueError("the unstable mode does not involve the tilt")
    w = w / w[0]
    growth = float(lam[index].real)
    return CatchingBound(row=w, growth_rate=growth, reach=abs(float(w @ b)) * input_limit / growth)


def current_catching_bound(params: Params, max_current: float | None = None) -> CatchingBound:
    """The slab for the current-input plant clamped at ``max_current`` [A] (default the motor's).

    Without friction w = (1, 1/√a1, 0) and the slab is |θ + θ̇/√a1| < |b1|·I_max/a1: the
    wheel speed does not enter (a current source ignores the back-EMF).
    """
    limit = params.motor.max_current if max_current is None else float(max_current)
    a, b = linearize_current(params)
    return _bound(a, b, limit)


def voltage_catching_bound(params: Params, max_voltage: float | None = None) -> CatchingBound:
    """The slab for the voltage-input plant at ``max_voltage`` [V] (default U_max), seed §2.2.

    The back-EMF couples the wheel speed into the unstable mode (row[2] ≠ 0): a wheel already
    spinning the wrong way leaves less torque to catch with.
    """
    limit = params.motor.max_voltage if max_voltage is None else float(max_voltage)
    a, b = linearize_voltage(params)
    return _bound(a, b, limit)
