"""What the logs leave uncertain: the fit's covariance, its bootstrap check, plants drawn from it.

The fit (:func:`rwp_twin.identify.fit.fit`) gives the covariance of its free,
identifiable constants from the Jacobian J of the residuals at the optimum,
σ²·(JᵀJ)⁺ with σ² = rᵀr/(m − n) (:func:`rwp_twin.identify.fit.covariance_of`).
That formula holds for independent residuals of equal variance. A simulation's
residuals are correlated in time (a slightly wrong friction shows as a slow
drift, not as noise), so on measured logs it is a lower bound; the
:func:`bootstrap` over logs (refit on logs drawn with replacement, the spread of
the refits) measures what it misses. On logs whose misfit is white noise the two
agree (tests/test_identify_uncertainty.py); docs/identification.md gives both on
the shared logs.

:func:`draw_plants` turns the ``[uncertainty]`` table of a parameter file
(:class:`rwp_twin.params.Uncertainty`, written by ``identify --out``) into
parameter sets: each draws the named constants from the Gaussian of the table,
keeps the others at the file's, and maps them to the §6 parameters as
``identify`` does (:func:`rwp_twin.identify.physical.params_of`). Everything is
by name, so a fit of other constants (another friction law) needs no change here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import PHYSICAL, Lumped
from rwp_twin.params import Params, Uncertainty

MAX_REJECTED = 0.5
"""Largest fraction of draws that may describe no rig (params_of refuses them) before the
table is called too wide for a plant model: the Gaussian then says little about the rig."""
MAX_BOOTSTRAP_TRIES = 20
"""Resamples tried per bootstrap draw before giving up: a resample must hold every kind of
log the fit saw (without a free swing, the pendulum's constants would not be determined)."""


def uncertainty_of(result: Any) -> Uncertainty | None:
    """The ``[uncertainty]`` table of a fit result (None when no constant was free)."""
    if result.covariance is None or not result.covariance_names:
        return None
    values = result.lumped.as_dict()
    cov = np.asarray(result.covariance, dtype=float)
    cov = 0.5 * (cov + cov.T)  # exactly symmetric on the page, whatever the round-off
    return Uncertainty(tuple(result.covariance_names),
                       tuple(float(values[n]) for n in result.covariance_names),
                       tuple(tuple(float(v) for v in row) for row in cov))


@dataclass(frozen=True)
class Bootstrap:
    """The spread of refits on logs drawn with replacement (SI units of the constants)."""

    names: list[str]
    """Constants, in the order of the rows and columns."""
    samples: np.ndarray
    """(draws, len(names)): the refitted constants."""
    covariance: np.ndarray
    """Sample covariance of ``samples``."""
    resamples: list[list[int]]
    """Per draw, the indices of the logs fitted."""

    def stderr(self) -> dict[str, float]:
        """Standard deviation of each constant over the refits."""
        return {n: float(np.sqrt(self.covariance[i, i])) for i, n in enumerate(self.names)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: names, draws, covariance, stderr, the logs of each draw."""
        return {"names": self.names, "draws": int(self.samples.shape[0]),
                "covariance": self.covariance.tolist(), "stderr": self.stderr(),
                "resamples": self.resamples}


def bootstrap(logs: list[Log], prior: Lumped, names: list[str], draws: int, *,
              fixed: dict[str, float] | None = None, seed: int = 0,
              fitter: Callable[..., Any] | None = None,
              on_draw: Callable[[int], None] | None = None) -> Bootstrap:
    """Refit ``draws`` times on len(logs) logs drawn with replacement from ``logs``.

    Each resample holds every kind of log in ``logs`` (redrawn otherwise); ``prior``
    and ``fixed`` go to every refit as to the fit they check. ``names`` are the
    constants whose spread is kept (the fit's ``covariance_names``). ``on_draw`` is
    called with the number of refits done. ``fitter`` replaces
    :func:`rwp_twin.identify.fit.fit` (tests).
    """
    if len(logs) < 2:
        raise UserError("--bootstrap: needs two logs or more (it refits on logs drawn from them)")
    if draws < 2:
        raise UserError(f"--bootstrap: {draws} draws give no spread; need 2 or more")
    if fitter is None:
        from rwp_twin.identify.fit import fit

        fitter = fit
    rng = np.random.default_rng(seed)
    kinds = {log.kind for log in logs}
    samples, resamples = [], []
    for done in range(draws):
        for _ in range(MAX_BOOTSTRAP_TRIES):
            chosen = sorted(int(i) for i in rng.integers(0, len(logs), len(logs)))
            if {logs[i].kind for i in chosen} == kinds:
                break
        else:
            raise UserError(f"--bootstrap: {MAX_BOOTSTRAP_TRIES} resamples in a row missed a "
                            "kind of log; give more logs of the rarer kind")
        refit = fitter([logs[i] for i in chosen], prior, dict(fixed or {}))
        values = refit.lumped.as_dict()
        samples.append([float(values[n]) for n in names])
        resamples.append(chosen)
        if on_draw is not None:
            on_draw(done + 1)
    array = np.array(samples)
    return Bootstrap(list(names), array, np.atleast_2d(np.cov(array, rowvar=False)), resamples)


def draw_constants(uncertainty: Uncertainty, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, len(names)) draws from the table's Gaussian, each clipped into its
    :data:`~rwp_twin.identify.model.PHYSICAL` range (a friction at its bound 0 stays ≥ 0:
    half of its draws sit on the bound, as the fit would have put them)."""
    mean = np.array(uncertainty.values)
    cov = np.array(uncertainty.covariance)
    # eigh: a semi-definite covariance (a constant with zero variance) draws fine.
    draws = rng.multivariate_normal(mean, cov, size=count, method="eigh")
    low = np.array([PHYSICAL[n][0] for n in uncertainty.names])
    high = np.array([PHYSICAL[n][1] for n in uncertainty.names])
    return np.clip(draws, low, high)


def draw_plants(params: Params, count: int, seed: int = 0,
                uncertainty: Uncertainty | None = None) -> tuple[list[Params], np.ndarray]:
    """``count`` parameter sets drawn from ``uncertainty`` (default ``params``'), and the
    constants drawn ((count, len(names)), in the table's units).

    Constants the table does not name keep the values of ``params``; the masses and
    distances that no log determines are ``params``' (as ``identify`` keeps them). A draw
    that describes no rig (b1 + b2 ≤ 0, or nothing left for the pendulum) is drawn
    again; a UserError when more than :data:`MAX_REJECTED` of them would be.
    """
    from rwp_twin.identify.physical import lumped_of, params_of

    table = uncertainty or params.uncertainty
    if table is None:
        raise UserError("--uncertainty: the file has no [uncertainty] table (write one with "
                        "rwp-twin identify --out)")
    base = dataclasses.replace(params, uncertainty=None)
    centre = lumped_of(base)
    rng = np.random.default_rng(seed)
    plants: list[Params] = []
    kept: list[np.ndarray] = []
    tried = 0
    while len(plants) < count:
        batch = draw_constants(table, count - len(plants), rng)
        for row in batch:
            tried += 1
            lumped = dataclasses.replace(centre, **dict(zip(table.names, map(float, row),
                                                            strict=True)))
            try:
                plants.append(params_of(lumped, base))
            except UserError:
                continue
            kept.append(row)
        if tried - len(plants) > MAX_REJECTED * max(tried, count):
            raise UserError(f"--uncertainty: {tried - len(plants)} of {tried} draws describe "
                            "no rig (b1 + b2 ≤ 0, or no room for the pendulum): the table is "
                            "too wide to draw plants from")
    return plants, np.array(kept).reshape(count, len(table.names))
