"""Identification experiments: open-loop current profiles run through the loop.

:mod:`rwp_twin.experiments.profile` is the pure part (what current at what time);
the loop engine runs a profile in place of the controller when its
:class:`~rwp_twin.runtime.config.LoopConfig` carries an :class:`ExperimentSpec`
(:mod:`rwp_twin.runtime.experiment`).
"""

from rwp_twin.experiments.profile import (
    EXPERIMENT_KINDS,
    ExperimentSpec,
    experiment_current,
    profile_current,
)

__all__ = ["EXPERIMENT_KINDS", "ExperimentSpec", "experiment_current", "profile_current"]
