"""Input checks of the dashboard: ranges, whole numbers, choices, stabilising gains."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rwp_twin.controller import design_lqr
from rwp_twin.dashboard import validation as check
from rwp_twin.errors import UserError
from rwp_twin.model import linearize_current
from rwp_twin.params import design_study, rig


@pytest.mark.parametrize("value", [math.nan, math.inf, "0.1", None, True])
def test_not_a_finite_number(value):
    with pytest.raises(UserError, match=r"^bias δ: "):
        check.in_range("bias δ", value, -0.1, 0.1, "rad")


def test_range_ends_and_message():
    assert check.in_range("x", 0.1, -0.1, 0.1) == 0.1
    with pytest.raises(UserError, match=r"^R: 0 is outside \(0, 10\]$"):
        check.in_range("R", 0, 0.0, 10.0, low_open=True)
    with pytest.raises(UserError, match=r"^I: 9 A is outside \(0, 5\] A$"):
        check.in_range("I", 9, 0.0, 5.0, "A", low_open=True)


def test_whole_number_and_choice():
    assert check.whole_number("cpr", 4096.0, 0, 1 << 24) == 4096
    with pytest.raises(UserError, match="whole number"):
        check.whole_number("cpr", 10.5, 0, 100)
    with pytest.raises(UserError, match=r"^cpr: 16777217 is outside \[0, 16777216\]$"):
        check.whole_number("cpr", (1 << 24) + 1, 0, 1 << 24)
    with pytest.raises(UserError, match="'x' is not one of a, b"):
        check.choice("pick", "x", ("a", "b"))


@pytest.mark.parametrize("params", [design_study(), rig()])
def test_lqr_gains_stabilise_and_flipped_gains_do_not(params):
    k = design_lqr(params)
    eig = check.closed_loop_eigenvalues(params, k)
    # Same spectrum as A − B·K built independently.
    a, b = linearize_current(params)
    np.testing.assert_allclose(np.sort_complex(eig),
                               np.sort_complex(np.linalg.eigvals(a - np.outer(b, k))))
    assert check.stabilising_gains(params, k) == pytest.approx(tuple(k))
    with pytest.raises(UserError, match="does not stabilise"):
        check.stabilising_gains(params, tuple(-k))


def test_zero_wheel_gain_is_marginal_and_rejected():
    """With k3 = 0 the closed loop keeps the open loop's zero eigenvalue (the wheel speed
    is unobserved by the feedback): A − B·K is singular, so not Hurwitz."""
    params = design_study()
    k = design_lqr(params)
    with pytest.raises(UserError, match="real part ≥ 0"):
        check.stabilising_gains(params, (k[0], k[1], 0.0))
