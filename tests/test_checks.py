"""The one module of value checks: wording, bounds, and the discrete-time stability test."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from rwp_twin import checks
from rwp_twin.cli import build_parser, glue_negative_values
from rwp_twin.control.lqr import design_lqr
from rwp_twin.errors import UserError
from rwp_twin.params import ParameterError, design_study, rig


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (math.nan, "must be finite, got nan"),
        (math.inf, "must be finite, got inf"),
        (10**400, "must be finite"),
        ("0.1", r"expected a number, got '0\.1'"),
        (None, "expected a number, got None"),
        (True, "expected a number, got True"),
        ([0.1], r"expected a number, got \[0\.1\]"),
    ],
)
def test_not_a_finite_number(value, reason):
    with pytest.raises(checks.InvalidValue, match=rf"^bias δ: {reason}"):
        checks.in_range("bias δ", value, -0.1, 0.1, "rad")


def test_numpy_scalars_are_numbers_and_shown_plainly():
    assert checks.number("x", np.float32(0.5)) == 0.5
    with pytest.raises(checks.InvalidValue, match=r"^x: must be positive, got -1\.0$"):
        checks.positive("x", np.float64(-1.0))


def test_range_ends_and_message():
    assert checks.in_range("x", 0.1, -0.1, 0.1) == 0.1
    with pytest.raises(UserError, match=r"^R: 0 is outside \(0, 10\]$"):
        checks.in_range("R", 0, 0.0, 10.0, low_open=True)
    with pytest.raises(UserError, match=r"^I: 9 A is outside \(0, 5\] A$"):
        checks.in_range("I", 9, 0.0, 5.0, "A", low_open=True)
    with pytest.raises(UserError, match=r"^t: 2 s is outside \[0, 2\) s$"):
        checks.in_range("t", 2.0, 0.0, 2.0, "s", high_open=True)


def test_sign_rules_come_before_the_bound():
    with pytest.raises(UserError, match=r"^m: must be positive, got -0\.578$"):
        checks.positive("m", -0.578, 1000.0, "kg")
    with pytest.raises(UserError, match=r"^m: 2000 kg is outside \(0, 1000\] kg$"):
        checks.positive("m", 2000.0, 1000.0, "kg")
    with pytest.raises(UserError, match=r"^f: must not be negative, got -1$"):
        checks.non_negative("f", -1)


def test_whole_numbers_compare_exactly():
    assert checks.whole_number("cpr", 4096.0, 0, 1 << 24) == 4096
    with pytest.raises(UserError, match="whole number"):
        checks.whole_number("cpr", 10.5, 0, 100)
    with pytest.raises(UserError, match=r"^cpr: 16777217 is outside \[0, 16777216\]$"):
        checks.whole_number("cpr", (1 << 24) + 1, 0, 1 << 24)
    # 2**63 would wrap in int64 (probe: wrong results); as a float it would round.
    with pytest.raises(UserError, match=r"^cpr: 9223372036854775808 is outside"):
        checks.whole_number("cpr", 2**63, 0, 2**63 - 1)


def test_choice_vector_and_float32():
    with pytest.raises(UserError, match="'x' is not one of a, b"):
        checks.choice("pick", "x", ("a", "b"))
    assert checks.vector("K", [1, 2, 3], 3, 10.0) == (1.0, 2.0, 3.0)
    for bad in ("123", {"a": 1}, [1, 2], 5):
        with pytest.raises(UserError, match=r"^K: expected 3 numbers"):
            checks.vector("K", bad, 3)
    with pytest.raises(UserError, match=r"^K\[1\]: 11 is outside \[-10, 10\]$"):
        checks.vector("K", [1, 11, 3], 3, 10.0)
    assert checks.float32("v", 3.4e38) == 3.4e38
    with pytest.raises(UserError, match=r"^v: 1e\+39 A is outside"):
        checks.float32("v", 1e39, "A")


def test_number_lists():
    assert checks.number_list("--gains", "-1,2.5,-3e2", 3) == [-1.0, 2.5, -300.0]
    with pytest.raises(UserError, match=r"^--gains: expected 3 comma-separated numbers"):
        checks.number_list("--gains", "1,2", 3)
    with pytest.raises(UserError, match=r"^--q: value 2 must be finite"):
        checks.number_list("--q", "1,nan,0", 3)


def test_as_error_keeps_the_message_and_changes_the_class():
    with pytest.raises(ParameterError, match=r"^f: \[pendulum\] mass: must be positive"):
        with checks.as_error(ParameterError):
            checks.positive("f: [pendulum] mass", 0)


@pytest.mark.parametrize("params", [design_study(), rig()], ids=["design-study", "rig"])
@pytest.mark.parametrize("dt", [1e-4, 1e-3, 1e-2, 5e-2])
def test_closed_form_zoh_equals_the_matrix_exponential(params, dt):
    """Φ, Γ from the closed form against expm of the augmented [[A, B], [0, 0]]·dt."""
    phi, gamma = checks.zoh_current_model(params.a1, params.b1, params.b2, dt)
    augmented = np.zeros((4, 4))
    augmented[:3, :3] = [[0, 1, 0], [params.a1, 0, 0], [-params.a1, 0, 0]]
    augmented[:3, 3] = (0.0, params.b1, params.b2)
    exact = scipy.linalg.expm(augmented * dt)
    np.testing.assert_allclose(phi, exact[:3, :3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gamma, exact[:3, 3], rtol=1e-12, atol=1e-14 * abs(params.b2))


def test_the_probes_gains_are_unstable_at_100_hz_and_the_lqr_design_is_not():
    """Probe: K = (-16570, -3620, -7.586) on design-study is Hurwitz in continuous time but
    has spectral radius 3.19 under ZOH at 100 Hz."""
    p = design_study()
    radius = checks.spectral_radius(p.a1, p.b1, p.b2, (-16570, -3620, -7.586), 0.01)
    assert radius == pytest.approx(3.19, abs=0.005)
    with pytest.raises(UserError, match=r"unstable at 100 Hz .*spectral radius 3\.18948"):
        checks.stable_gains("--gains", (-16570, -3620, -7.586), p.a1, p.b1, p.b2, 100.0)
    for rate in (100.0, 1000.0):
        k = design_lqr(p, dt=1 / rate)
        assert checks.stable_gains("K", k, p.a1, p.b1, p.b2, rate) == pytest.approx(tuple(k))


def test_marginal_and_unbounded_gains_are_refused():
    p = design_study()
    k = design_lqr(p, dt=1e-3)
    # k3 = 0 keeps the open loop's eigenvalue 1 (the wheel speed is not fed back).
    with pytest.raises(UserError, match="spectral radius 1,"):
        checks.stable_gains("K", (k[0], k[1], 0.0), p.a1, p.b1, p.b2, 1000.0)
    with pytest.raises(UserError, match=r"^K\[0\]: 1e\+308 is outside \[-1e\+06, 1e\+06\]$"):
        checks.stable_gains("K", (1e308, 1e308, 1e308), p.a1, p.b1, p.b2, 1000.0)


def test_output_paths(tmp_path):
    assert checks.output_file("--json", tmp_path / "x.json") == tmp_path / "x.json"
    with pytest.raises(UserError, match=r"^--json: /nonexistent is not an existing directory"):
        checks.output_file("--json", "/nonexistent/x.json")
    with pytest.raises(UserError, match="is a directory"):
        checks.output_file("--csv", tmp_path)
    with pytest.raises(UserError, match="already exists"):
        checks.new_directory("--record", tmp_path)


@pytest.mark.parametrize(
    ("argv", "glued"),
    [
        (["run", "--gains", "-16570,-3620,-7.586"], ["run", "--gains=-16570,-3620,-7.586"]),
        (["size", "--diameters", "-1:1:3"], ["size", "--diameters=-1:1:3"]),
        (["simulate", "--kick", "-1:0.1", "--q", "1"], ["simulate", "--kick=-1:0.1", "--q", "1"]),
        (["run", "--q", "-.5,0,0"], ["run", "--q=-.5,0,0"]),
        # Not a value option, or not a number: left for argparse to judge.
        (["run", "--no-status", "-1"], ["run", "--no-status", "-1"]),
        (["run", "--gains", "--q"], ["run", "--gains", "--q"]),
        (["run", "--", "--gains", "-1"], ["run", "--", "--gains", "-1"]),
    ],
)
def test_negative_values_are_glued_to_their_option(argv, glued):
    assert glue_negative_values(build_parser(), argv) == glued


def test_jury_test_agrees_with_the_eigenvalues():
    """The loop's pure-arithmetic stability test against numpy's eigenvalues, 2000 matrices
    spread around the unit circle (including the design's own closed loops)."""
    rng = np.random.default_rng(12)
    for _ in range(2000):
        m = rng.normal(size=(3, 3)) * rng.uniform(0.1, 1.0)
        radius = float(np.max(np.abs(np.linalg.eigvals(m))))
        if abs(radius - 1.0) < 1e-6:
            continue  # too close to call in floating point either way
        assert checks._schur_stable(m, 1.0) == (radius < 1.0), (m, radius)
