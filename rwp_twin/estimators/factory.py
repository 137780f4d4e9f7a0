"""``make_estimator``: an estimator by its CLI name with the note's default gains."""

from __future__ import annotations

import functools
import inspect
from typing import Any

from rwp_twin.errors import UserError
from rwp_twin.estimators.estimator import (
    CanonicalBiasObserver,
    ConstantGainBiasObserver,
    Estimator,
    FiniteDifferenceEstimator,
    HomdBiasObserver,
    HomdEstimator,
    ReducedOrderBiasObserver,
    TrueStateEstimator,
)
from rwp_twin.estimators.layout import ESTIMATOR_NAMES
from rwp_twin.params import Params

ESTIMATOR_CLASSES: dict[str, type[Estimator]] = {
    "true": TrueStateEstimator,
    "homd": HomdEstimator,
    "homd-bias": HomdBiasObserver,
    "constant-gain": ConstantGainBiasObserver,
    "canonical": CanonicalBiasObserver,
    "reduced": ReducedOrderBiasObserver,
    "finite-difference": FiniteDifferenceEstimator,
}
"""CLI name → class; the same keys as ESTIMATOR_NAMES."""


def estimator_options(name: str) -> list[str]:
    """The keyword options ``make_estimator`` accepts for estimator ``name``."""
    return list(_options(name))


@functools.cache
def _options(name: str) -> tuple[str, ...]:
    # inspect.signature costs ~0.2 ms; the loop validates tunables between ticks.
    signature = inspect.signature(_estimator_class(name).__init__)
    return tuple(p for p in signature.parameters if p not in ("self", "params", "dt"))


def make_estimator(name: str, params: Params, dt: float, **options: Any) -> Estimator:
    """The estimator called ``name`` for ``params``, sampled every ``dt`` [s].

    ``options`` override the defaults of the class's constructor (see
    :func:`estimator_options`); an unknown name or option is a UserError.
    """
    cls = _estimator_class(name)
    allowed = estimator_options(name)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise UserError(
            f"estimator {name!r}: unknown option {unknown[0]!r} "
            f"(expected one of {', '.join(allowed) or 'none'})"
        )
    return cls(params, dt, **options)


def _estimator_class(name: str) -> type[Estimator]:
    try:
        return ESTIMATOR_CLASSES[name]
    except KeyError:
        raise UserError(
            f"unknown estimator {name!r} (expected one of {', '.join(ESTIMATOR_NAMES)})"
        ) from None
