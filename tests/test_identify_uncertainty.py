"""The fit's covariance (Jacobian against a bootstrap over logs), the [uncertainty] table of a
parameter file, and plants drawn from it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rwp_twin import params as P
from rwp_twin.identify import model
from rwp_twin.identify.fit import THETA_SCALE, WHEEL_SCALE, fit
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import LUMPED_NAMES, Lumped
from rwp_twin.identify.physical import lumped_of, params_of
from rwp_twin.identify.uncertainty import bootstrap, draw_plants, uncertainty_of
from tests.identify_helpers import no_fit  # noqa: F401 - a fixture, used by name

TRUE = Lumped(a1=48.9, b1=-1.49, b2=30.6, pendulum_viscous=0.044, pendulum_coulomb=0.05,
              wheel_viscous=0.012, wheel_coulomb=2.4)
FIXED = {"pendulum_coulomb": TRUE.pendulum_coulomb, "wheel_coulomb": TRUE.wheel_coulomb}
"""Held: five free constants keep the bootstrap's refits short."""
NOISE = 0.1
"""Standard deviation of the scaled residuals: θ noise 0.1·THETA_SCALE = 1 mrad, wheel
0.1·WHEEL_SCALE = 0.1 rad. In the ratio of the fit's own scales, so every scaled residual
has one variance, which is what σ²·(JᵀJ)⁻¹ assumes."""
LOGS, DRAWS = 10, 24
"""Ten logs, 24 bootstrap refits: a refit takes about 1.4 s here (most of it the smoothed
derivatives of the start), so the check costs half a minute."""


CLEAN = 0.1
"""Seconds at the start of each log without noise: the fit starts its simulation from the
first samples and their smoothed velocities (a 60 ms local cubic), which the Jacobian holds
as known; noise there is an error of the initial state, outside the formula (a wheel-speed
error of 1 rad/s drifts the wheel angle 2 rad over a log), which the bootstrap would see."""


def noisy_chirp(rng: np.random.Generator, name: str) -> Log:
    """A 2 s free swing from hanging under a random-phase chirp, white noise on both angles
    after the first :data:`CLEAN` seconds."""
    t = np.arange(0.0, 2.0, 0.005)
    phase = rng.uniform(0, 2 * math.pi)
    current = 3.0 * np.sin(2 * math.pi * (0.6 * t + 0.6 * t**2) + phase)
    x = model.simulate(TRUE.vector(), model.FREE, t, current, np.array([-math.pi, 0, 0, 0]),
                       8)
    theta = x[:, 0] + rng.normal(0, NOISE * THETA_SCALE, len(t))
    wheel = x[:, 2] + rng.normal(0, NOISE * WHEEL_SCALE, len(t))
    start = t < CLEAN
    theta[start], wheel[start] = x[start, 0], x[start, 2]
    return Log(file=name, t=t, current=current, wheel=wheel, theta=theta)


@pytest.fixture(scope="module")
def white_logs() -> list[Log]:
    rng = np.random.default_rng(11)
    return [noisy_chirp(rng, f"chirp-{i}") for i in range(LOGS)]


@pytest.fixture(scope="module")
def white_fit(white_logs):
    return fit(white_logs, TRUE, FIXED)


def test_the_covariance_holds_the_standard_errors_of_the_free_constants(white_fit):
    names = white_fit.covariance_names
    assert names == [n for n in LUMPED_NAMES if n not in FIXED and n not in white_fit.absent]
    cov = white_fit.covariance
    assert cov.shape == (len(names), len(names))
    np.testing.assert_allclose(cov, cov.T, rtol=1e-12, atol=0)
    assert np.linalg.eigvalsh(cov).min() > 0
    for i, name in enumerate(names):
        assert math.sqrt(cov[i, i]) == pytest.approx(white_fit.stderr[name], rel=1e-12)


def test_the_jacobian_covariance_agrees_with_a_bootstrap_over_logs(white_logs, white_fit):
    """With white residuals the Jacobian's σ²·(JᵀJ)⁻¹ is the estimator's covariance, and
    the bootstrap over the logs estimates the same. How well: a bootstrap standard
    deviation from K = 10 logs carries a relative error of about √(1/(2K)) = 0.22 (its
    variance √(2/K)), and B = 24 refits add 1/√(2B) = 0.14, together 0.26: each ratio
    bootstrap/Jacobian within exp(±2.5·0.26) = [0.52, 1.9], and their geometric mean over
    the five constants (correlated through the same resamples, so not √5 tighter) within
    [0.7, 1.4]. A covariance without the residual variance would be 10× off (σ = 0.1);
    one that ignored the logs' weights 1/√N, 20× (N = 400): both fail. (Measured: 0.80 to
    1.17 with ten refits.)"""
    names = white_fit.covariance_names
    found = bootstrap(white_logs, TRUE, names, DRAWS, fixed=FIXED, seed=5)
    ratios = np.array([found.stderr()[n] / white_fit.stderr[n] for n in names])
    assert ((ratios > 0.52) & (ratios < 1.9)).all(), dict(zip(names, ratios, strict=True))
    geometric = float(np.exp(np.mean(np.log(ratios))))
    assert 0.7 < geometric < 1.4, geometric
    # And the fit is unbiased: the truth within 3 standard errors of the estimate.
    for name in names:
        error = getattr(white_fit.lumped, name) - getattr(TRUE, name)
        assert abs(error) < 3 * white_fit.stderr[name], name


def test_the_bootstrap_refuses_what_it_cannot_resample(white_logs):
    with pytest.raises(P.UserError, match="--bootstrap: needs two logs"):
        bootstrap(white_logs[:1], TRUE, ["a1"], 10)


def test_the_table_names_what_the_fit_can_name():
    # params.py cannot import identify (a lower layer): the two lists are held equal here.
    assert set(LUMPED_NAMES) <= set(P.UNCERTAINTY_NAMES)


@pytest.fixture(scope="module")
def identified(white_fit):
    base = P.rig()
    params = params_of(white_fit.lumped, base)
    return dataclasses.replace(params, uncertainty=uncertainty_of(white_fit))


def test_the_table_reads_back_from_the_parameter_file(identified):
    text = P.params_to_toml(identified)
    back = P.params_from_toml(text, "x.toml")
    assert back == identified
    assert back.uncertainty is not None
    # The free constants of the fitted structure (viscous + Coulomb: no drag terms).
    assert back.uncertainty.names == tuple(n for n in LUMPED_NAMES
                                           if n not in FIXED and "drag" not in n)


def _table(text: str) -> str:
    return P.params_to_toml(P.rig()) + "[uncertainty]\n" + text


@pytest.mark.parametrize("text, message", [
    ('names = ["a1", "b1"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0, 0.5], [0.4, 1.0]]\n',
     r"x.toml: \[uncertainty\] covariance: not symmetric \(b1, a1: 0.4 against 0.5\)"),
    ('names = ["a1", "b1"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0, 2.0], [2.0, 1.0]]\n',
     r"x.toml: \[uncertainty\] covariance: not positive semi-definite \(smallest "
     r"eigenvalue -1"),
    ('names = ["a1", "gravity"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0, 0], [0, 1.0]]\n',
     r"x.toml: \[uncertainty\] names: unknown constant 'gravity' \(expected some of a1, "),
    ('names = ["a1", "a1"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0, 0], [0, 1.0]]\n',
     r"\[uncertainty\] names: 'a1' is named twice"),
    ('names = ["a1"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0]]\n',
     r"\[uncertainty\] values: expected 1 numbers \(one per name\)"),
    ('names = ["a1", "b1"]\nvalues = [1.0, 2.0]\ncovariance = [[1.0, 0.0]]\n',
     r"\[uncertainty\] covariance: expected 2 rows of 2 numbers"),
    ('names = ["a1"]\nvalues = [1.0]\ncovariance = [[-1.0]]\n',
     r"\[uncertainty\] covariance: the variance of a1 is -1.0, negative"),
    ('names = ["a1"]\nvalues = [1.0]\ncovariance = [[nan]]\n',
     r"\[uncertainty\] covariance row 1: expected finite numbers, got nan"),
    ('names = ["a1"]\nvalues = [1.0]\n', r"\[uncertainty\] covariance: missing key"),
    ('names = ["a1"]\nvalues = [1.0]\ncovariance = [[1.0]]\nmean = 2\n',
     r"\[uncertainty\] mean: unknown key"),
])
def test_a_bad_table_is_one_line_naming_what_is_wrong(text, message):
    with pytest.raises(P.ParameterError, match=message) as info:
        P.params_from_toml(_table(text), "x.toml")
    assert "\n" not in str(info.value)


def test_the_cli_says_a_bad_table_in_one_line(tmp_path, capsys):
    from rwp_twin.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(_table('names = ["a1", "b1"]\nvalues = [1.0, 2.0]\n'
                           'covariance = [[1.0, 0.5], [0.4, 1.0]]\n'))
    assert main(["params", "--params", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not symmetric" in err and str(path) in err


def test_plants_are_drawn_from_the_table(identified):
    """The drawn constants have the table's mean and covariance (2000 draws: a mean within
    4 standard errors σ/√2000, a standard deviation within 10 %, ±4.5 of its own error
    1/√(2·2000) = 1.6 %), and each plant has exactly the constants drawn."""
    table = identified.uncertainty
    plants, draws = draw_plants(identified, 2000, seed=3)
    assert len(plants) == 2000 and draws.shape == (2000, len(table.names))
    sigma = np.sqrt(np.diag(np.array(table.covariance)))
    assert (np.abs(draws.mean(axis=0) - np.array(table.values)) < 4 * sigma / math.sqrt(2000)).all()
    np.testing.assert_allclose(draws.std(axis=0), sigma, rtol=0.1)
    for plant, row in zip(plants[:20], draws[:20], strict=True):
        back = lumped_of(plant).as_dict()
        for name, value in zip(table.names, row, strict=True):
            if name in ("a1", "b1", "b2", "pendulum_viscous", "wheel_viscous"):
                assert back[name] == pytest.approx(value, rel=1e-9)
        assert plant.uncertainty is None
        assert plant.flywheel.total_mass == identified.flywheel.total_mass  # weighed, kept


def test_a_file_without_a_table_draws_nothing():
    with pytest.raises(P.UserError, match=r"--uncertainty: the file has no \[uncertainty\]"):
        draw_plants(P.rig(), 3)


@pytest.mark.usefixtures("no_fit")
@pytest.mark.parametrize("extra, message", [
    (["--bootstrap", "1"], "--bootstrap"),
    (["--bootstrap", "5"], "--bootstrap: needs two logs or more"),
])
def test_identify_refuses_a_bootstrap_it_cannot_run_before_the_fit(capsys, extra, message):
    from pathlib import Path

    from rwp_twin.cli import main

    log = Path(__file__).parent / "data" / "rig-2018" / "chirp-a.csv"
    assert main(["identify", str(log), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0
