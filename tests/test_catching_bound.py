"""The semi-analytic catching bound against the sizing method, the analytic slab and the
linear plant's own trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from rwp_twin.control.catching_bound import current_catching_bound, voltage_catching_bound
from rwp_twin.model import linearize_current, linearize_voltage
from rwp_twin.params import design_study, rig
from rwp_twin.sizing.linear import linear_max_tilt
from rwp_twin.sizing.sweep import flywheel_sweep


@pytest.mark.parametrize("diameter", [0.06, 0.114, 0.2, 0.35])
def test_voltage_bound_at_rest_is_the_sizing_methods_tilt(diameter: float) -> None:
    """Seed §2.2 is the special case θ̇ = θ̇_r = 0: same eigen-decomposition, so equal to
    rounding (rtol 1e-9: two 3×3 eigen-solvers on the same matrix)."""
    params = design_study().with_diameter(diameter)
    sizing = linear_max_tilt(flywheel_sweep(params, np.array([diameter])))
    bound = voltage_catching_bound(params)
    assert bound.reach == pytest.approx(float(sizing.theta[0]), rel=1e-9)
    assert bound.margin(-0.999 * bound.reach, 0.0) > 0 > bound.margin(-1.001 * bound.reach, 0.0)


@pytest.mark.parametrize("make", [design_study, rig])
def test_current_bound_without_friction_is_the_analytic_slab(make) -> None:
    """|θ + θ̇/√a1| < |b1|·I_max/a1 (module docstring), to 1e-12 relative."""
    params = make()
    bound = current_catching_bound(params)
    root = math.sqrt(params.a1)
    assert bound.growth_rate == pytest.approx(root, rel=1e-12)
    assert bound.row == pytest.approx([1.0, 1.0 / root, 0.0], rel=1e-12, abs=1e-12)
    limit = params.motor.max_current
    assert bound.reach == pytest.approx(abs(params.b1) * limit / params.a1, rel=1e-12)
    # The figure for design-study at 5 A: |b1|·5/a1 ≈ 0.048 rad.
    if make is design_study:
        assert bound.reach == pytest.approx(0.048, abs=0.001)
    low, high = bound.theta_limits(np.array([0.0, 1.0]))
    assert high - low == pytest.approx([2 * bound.reach] * 2, rel=1e-12)
    assert high[1] == pytest.approx(bound.reach - 1.0 / root, rel=1e-12)


def _linear_flow(a: np.ndarray, b: np.ndarray, x0: np.ndarray, u: float, t: float) -> np.ndarray:
    """Exact solution of Ẋ = A·X + B·u with constant u (augmented matrix exponential)."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = a, b * u
    return (expm(aug * t) @ np.append(x0, 1.0))[:n]


@pytest.mark.parametrize("kind", ["current", "voltage"])
def test_the_slab_edge_separates_caught_from_lost_on_the_linear_plant(kind: str) -> None:
    """From just inside the slab, the best saturated input brings the unstable coordinate back
    toward 0; from just outside it runs away whatever the sign of the input. This checks that
    row is a left eigenvector of A for λ1 on the full three-state flow, not only on paper."""
    params = design_study()
    if kind == "current":
        bound, (a, b) = current_catching_bound(params), linearize_current(params)
        limit = params.motor.max_current
    else:
        bound, (a, b) = voltage_catching_bound(params), linearize_voltage(params)
        limit = params.motor.max_voltage
    gain = float(bound.row @ b)
    for theta_dot, wheel in [(0.0, 0.0), (0.3, 5.0), (-0.2, -20.0)]:
        low, high = bound.theta_limits(theta_dot, wheel)
        for edge, side in ((high, 1.0), (low, -1.0)):
            for inside, factor in ((True, 0.98), (False, 1.02)):
                z0 = side * factor * bound.reach
                theta = float(edge) + (z0 - side * bound.reach)
                x0 = np.array([theta, theta_dot, wheel])
                assert float(bound.row @ x0) == pytest.approx(z0, rel=1e-9)
                best = -limit * math.copysign(1.0, z0 * gain)
                horizon = 3.0 / bound.growth_rate
                z = float(bound.row @ _linear_flow(a, b, x0, best, horizon))
                # Closed form of ż = λ1·z + gain·u: the distance to the edge grows as e^(λ1·t).
                expected = side * bound.reach + (z0 - side * bound.reach) * math.e**3
                assert z == pytest.approx(expected, rel=1e-7, abs=1e-9 * bound.reach)
                if inside:
                    assert abs(z) < abs(z0), f"{kind}: from z0={z0:.4g} the best input lost it"
                else:
                    assert abs(z) > abs(z0), f"{kind}: z0={z0:.4g} outside was caught"
                    worst = _linear_flow(a, b, x0, -best, horizon)
                    assert abs(float(bound.row @ worst)) > abs(z)


def test_a_wheel_spinning_the_wrong_way_shrinks_the_voltage_bound() -> None:
    """Back-EMF: at wheel speed ω the drive has less voltage left in one direction, so the
    slab shifts along θ by row[2]·ω; the current-source bound ignores ω."""
    params = design_study()
    bound = voltage_catching_bound(params)
    assert bound.row[2] != 0
    low0, high0 = bound.theta_limits(0.0, 0.0)
    low, high = bound.theta_limits(0.0, 50.0)
    assert high - high0 == pytest.approx(-bound.row[2] * 50.0, rel=1e-12)
    assert low - low0 == pytest.approx(high - high0, rel=1e-12)  # a shift, not a squeeze
    assert current_catching_bound(params).row[2] == 0.0


def test_bad_input_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="input limit"):
        current_catching_bound(design_study(), max_current=0.0)
    with pytest.raises(ValueError, match="input limit"):
        voltage_catching_bound(design_study(), max_voltage=math.nan)
