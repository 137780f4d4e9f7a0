"""Velocity and bias estimators of the reaction-wheel pendulum (seed §4–5, docs/design.md §4).

Compiled kernels for the closed loop (``estimator_reset``, ``estimator_step``
over flat float64 arrays whose layout is in :mod:`rwp_twin.estimators.layout`)
and thin validated classes over them for users and tests. Overview and
measured figures: docs/estimators.md.
"""

from rwp_twin.estimators.dispatch import estimator_reset, estimator_step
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
from rwp_twin.estimators.factory import ESTIMATOR_CLASSES, estimator_options, make_estimator
from rwp_twin.estimators.homogeneous import HomogeneousDifferentiator
from rwp_twin.estimators.layout import (
    BIAS_KINDS,
    ESTIMATE_SIZE,
    ESTIMATOR_NAMES,
    KIND_CANONICAL,
    KIND_CONSTANT_GAIN,
    KIND_FINITE_DIFFERENCE,
    KIND_HOMD,
    KIND_HOMD_BIAS,
    KIND_REDUCED,
    KIND_TRUE,
    PARAM_SIZE,
    STATE_SIZE,
    EstimatorBlock,
)

__all__ = [
    "BIAS_KINDS",
    "ESTIMATE_SIZE",
    "ESTIMATOR_CLASSES",
    "ESTIMATOR_NAMES",
    "KIND_CANONICAL",
    "KIND_CONSTANT_GAIN",
    "KIND_FINITE_DIFFERENCE",
    "KIND_HOMD",
    "KIND_HOMD_BIAS",
    "KIND_REDUCED",
    "KIND_TRUE",
    "PARAM_SIZE",
    "STATE_SIZE",
    "CanonicalBiasObserver",
    "ConstantGainBiasObserver",
    "Estimator",
    "EstimatorBlock",
    "FiniteDifferenceEstimator",
    "HomdBiasObserver",
    "HomdEstimator",
    "HomogeneousDifferentiator",
    "ReducedOrderBiasObserver",
    "TrueStateEstimator",
    "estimator_options",
    "estimator_reset",
    "estimator_step",
    "make_estimator",
]
