"""Closed-loop simulation as fast as the CPU allows: one run, batches, metrics, trials.

The fused runner (:mod:`~rwp_twin.sim.runner`), the parallel batch
(:mod:`~rwp_twin.sim.batch`), the metrics (:mod:`~rwp_twin.sim.metrics`), the
catching region's proved early stop the batch calls (:mod:`~rwp_twin.sim.stop_rule`)
and the swing-up trials (:mod:`~rwp_twin.sim.trials`). Docs: docs/simulation.md. The
pendulum on the accelerometers: ``pendulum_sensor="accelerometers"`` of the runner and the
batch (:mod:`rwp_twin.control.pendulum_sensor`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rwp_twin.sim.batch import BatchResult as BatchResult
    from rwp_twin.sim.batch import Scenarios as Scenarios
    from rwp_twin.sim.batch import Schedule as Schedule
    from rwp_twin.sim.batch import advance_scenario as advance_scenario
    from rwp_twin.sim.batch import finish_scenario as finish_scenario
    from rwp_twin.sim.batch import run_batch as run_batch
    from rwp_twin.sim.batch import run_scenarios as run_scenarios
    from rwp_twin.sim.batch import start_scenario as start_scenario
    from rwp_twin.sim.metrics import LoopMetrics as LoopMetrics
    from rwp_twin.sim.metrics import Tolerances as Tolerances
    from rwp_twin.sim.metrics import estimation_errors as estimation_errors
    from rwp_twin.sim.metrics import loop_metrics as loop_metrics
    from rwp_twin.sim.metrics import time_within as time_within
    from rwp_twin.sim.runner import ClosedLoop as ClosedLoop
    from rwp_twin.sim.runner import Kicks as Kicks
    from rwp_twin.sim.runner import Records as Records
    from rwp_twin.sim.runner import Trajectory as Trajectory
    from rwp_twin.sim.runner import run_steps as run_steps
    from rwp_twin.sim.runner import sample_intervals as sample_intervals
    from rwp_twin.sim.runner import simulate as simulate
    from rwp_twin.sim.stop_rule import StopRule as StopRule
    from rwp_twin.sim.stop_rule import design_stop_rule as design_stop_rule
    from rwp_twin.sim.stop_rule import holdable_tilt as holdable_tilt
    from rwp_twin.sim.stop_rule import reading_error as reading_error
    from rwp_twin.sim.stop_rule import stop_verdict as stop_verdict
    from rwp_twin.sim.trials import MonteCarloResult as MonteCarloResult
    from rwp_twin.sim.trials import balanced_from as balanced_from
    from rwp_twin.sim.trials import perturbed as perturbed
    from rwp_twin.sim.trials import swing_up_monte_carlo as swing_up_monte_carlo
    from rwp_twin.sim.trials import wrapped as wrapped

_EXPORTS = {
    "BatchResult": "rwp_twin.sim.batch",
    "ClosedLoop": "rwp_twin.sim.runner",
    "Kicks": "rwp_twin.sim.runner",
    "LoopMetrics": "rwp_twin.sim.metrics",
    "MonteCarloResult": "rwp_twin.sim.trials",
    "Records": "rwp_twin.sim.runner",
    "Scenarios": "rwp_twin.sim.batch",
    "Schedule": "rwp_twin.sim.batch",
    "StopRule": "rwp_twin.sim.stop_rule",
    "Tolerances": "rwp_twin.sim.metrics",
    "Trajectory": "rwp_twin.sim.runner",
    "advance_scenario": "rwp_twin.sim.batch",
    "balanced_from": "rwp_twin.sim.trials",
    "design_stop_rule": "rwp_twin.sim.stop_rule",
    "estimation_errors": "rwp_twin.sim.metrics",
    "finish_scenario": "rwp_twin.sim.batch",
    "holdable_tilt": "rwp_twin.sim.stop_rule",
    "loop_metrics": "rwp_twin.sim.metrics",
    "perturbed": "rwp_twin.sim.trials",
    "reading_error": "rwp_twin.sim.stop_rule",
    "run_batch": "rwp_twin.sim.batch",
    "run_scenarios": "rwp_twin.sim.batch",
    "run_steps": "rwp_twin.sim.runner",
    "sample_intervals": "rwp_twin.sim.runner",
    "simulate": "rwp_twin.sim.runner",
    "start_scenario": "rwp_twin.sim.batch",
    "stop_verdict": "rwp_twin.sim.stop_rule",
    "swing_up_monte_carlo": "rwp_twin.sim.trials",
    "time_within": "rwp_twin.sim.metrics",
    "wrapped": "rwp_twin.sim.trials",
}
"""Re-exported name -> the module that defines it."""

__all__ = [
    "BatchResult",
    "ClosedLoop",
    "Kicks",
    "LoopMetrics",
    "MonteCarloResult",
    "Records",
    "Scenarios",
    "Schedule",
    "StopRule",
    "Tolerances",
    "Trajectory",
    "advance_scenario",
    "balanced_from",
    "design_stop_rule",
    "estimation_errors",
    "finish_scenario",
    "holdable_tilt",
    "loop_metrics",
    "perturbed",
    "reading_error",
    "run_batch",
    "run_scenarios",
    "run_steps",
    "sample_intervals",
    "simulate",
    "start_scenario",
    "stop_verdict",
    "swing_up_monte_carlo",
    "time_within",
    "wrapped",
]

_SUBMODULES = ("batch", "metrics", "runner", "stop_rule", "trials")

if not TYPE_CHECKING:  # mypy sees the imports above; an unknown name stays an error for it

    def __getattr__(name: str) -> Any:
        """Import a re-exported name's module on first use (a light module of this package
        does not pull in the heavy ones)."""
        module = _EXPORTS.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted([*globals(), *__all__, *_SUBMODULES])
