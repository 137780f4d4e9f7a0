"""``identify --model auto``: fit each candidate structure, choose by cross-validated prediction.

Each structure of :data:`rwp_twin.identify.structure.CANDIDATES` is fitted to every
log, then cross-validated (leave one log out, or one kind with ``--group kind``:
:func:`rwp_twin.identify.crossval.cross_validate`, each refit started from that
structure's fit of every log). A held-out log's error is the fit's own misfit
measure on it, the RMS of its residuals in their scales
(:data:`~rwp_twin.identify.fit.THETA_SCALE` for θ, :data:`~rwp_twin.identify.fit.WHEEL_SCALE`
for the wheel angle):

    e = √((θ RMS / 0.01 rad)² + (wheel RMS / 1 rad)²)    free swing
    e = wheel RMS / 1 rad                                 clamped (θ is clamped)

``cv_rms`` is the mean of e over the held-out logs and ``cv_se`` its standard error
(sample standard deviation / √n); ``fit_rms`` is the same mean over the fit of every
log. The refits stop at a relative tolerance of :data:`CV_TOLERANCE`.

**The one-standard-error rule** chooses: among the structures whose ``cv_rms`` is
within one ``cv_se`` of the lowest, the one with the fewest fitted constants (ties: the
lower ``cv_rms``). A structure with a held-out log that diverged has no ``cv_rms`` (None,
its ``status`` says so and ``reason`` where) and is not chosen. A held-out log the other
logs cannot determine (a chirp held out of clamped runs) is the data's limit, not the
structure's: it is left out of every candidate's ``cv_rms`` and named in ``reason``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from rwp_twin.errors import UserError
from rwp_twin.identify.crossval import Row, cross_validate
from rwp_twin.identify.fit import THETA_SCALE, WHEEL_SCALE, FitResult, fit
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import LUMPED_NAMES, Lumped
from rwp_twin.identify.structure import CANDIDATES, Structure, free_count

CV_TOLERANCE = 1e-6
"""The optimiser's relative tolerance (cost and step) in the candidates' refits, against 1e-8
for every fit that is reported: started from the structure's own fit, a refit stops within
1e-6 of its optimum's cost, which moves a held-out error by far less than the spread of the
errors over the logs that the rule compares with (and halves the refits' cost)."""


@dataclass
class Candidate:
    """One structure fitted and cross-validated."""

    structure: Structure
    result: FitResult
    rows: list[Row]
    """Its cross-validation rows (:func:`cross_validate`)."""
    parameters: list[str]
    """The constants it fitted (``model_lag`` last when it has a lag)."""
    fit_rms: float
    cv_rms: float | None
    cv_se: float | None
    status: str
    """``ok``, or the worst status of its held-out rows (``diverged``, ``undetermined``)."""
    reason: str | None
    seconds: float
    chosen: bool = False
    scores: list[float | None] = field(default_factory=list)
    """e of each held-out row, None where not predicted."""

    def as_dict(self) -> dict[str, Any]:
        """The JSON ``candidates`` entry."""
        return {
            "name": self.structure.name,
            "parameters": self.parameters,
            "fit_rms": self.fit_rms,
            "cv_rms": self.cv_rms,
            "cv_se": self.cv_se,
            "status": self.status,
            "reason": self.reason,
            "chosen": self.chosen,
            "absent": list(self.result.absent),
            "lumped": self.result.lumped.as_dict(),
            "model_lag": self.result.model_lag,
            "held_out": [{"held_out": r["held_out"], "status": r["status"],
                          "theta_rms": r["theta_rms"], "wheel_rms": r["wheel_rms"],
                          "score": e} for r, e in zip(self.rows, self.scores, strict=True)],
            "seconds": self.seconds,
        }


def score(kind: str, theta_rms: float | None, wheel_rms: float | None) -> float | None:
    """e of one log (see the module docstring); None when not predicted."""
    if wheel_rms is None or (kind == "free-swing" and theta_rms is None):
        return None
    wheel = wheel_rms / WHEEL_SCALE
    if kind != "free-swing":
        return wheel
    assert theta_rms is not None
    return math.hypot(theta_rms / THETA_SCALE, wheel)


def _mean_se(values: list[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    variance = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(variance / n)


def evaluate(structure: Structure, logs: list[Log], prior: Lumped, fixed: dict[str, float],
             group: str = "log", warm: FitResult | None = None) -> Candidate:
    """Fit ``structure`` to ``logs`` (started from ``warm``, a simpler structure's fit, when
    given) and cross-validate it (each refit started from this fit)."""
    start = time.perf_counter()
    result = fit(logs, prior, dict(fixed), structure=structure, warm=warm)
    rows = cross_validate(logs, prior, fixed, group, full=result.lumped, structure=structure,
                          warm=result, tolerance=CV_TOLERANCE)
    held = set(result.absent) | set(result.fixed)
    parameters = [n for n in LUMPED_NAMES if n not in held]
    if structure.lag:
        parameters.append("model_lag")
    fitted = [score(str(r["kind"]), float(r["theta_rms"]), float(r["wheel_rms"]))
              for r in result.rms()]
    fit_rms = sum(e for e in fitted if e is not None) / len(fitted)
    scores = [score(r["kind"], r["theta_rms"], r["wheel_rms"]) if r["status"] == "ok" else None
              for r in rows]
    diverged = [r for r in rows if r["status"] == "diverged"]
    undetermined = [r for r in rows if r["status"] == "undetermined"]
    cv_rms = cv_se = None
    status, reason = "ok", None
    if diverged:
        status = "diverged"
        reason = f"held out {diverged[0]['held_out']}: {diverged[0]['reason']}"
    elif not any(e is not None for e in scores):
        status = "undetermined"
        reason = f"held out {undetermined[0]['held_out']}: {undetermined[0]['reason']}"
    else:
        cv_rms, cv_se = _mean_se([e for e in scores if e is not None])
        if undetermined:
            # The data's limit, not the structure's: scored without them (choose() compares
            # every candidate on the same held-out logs).
            reason = "not scored: " + "; ".join(
                f"held out {r['held_out']}: undetermined ({r['reason']})" for r in undetermined)
    return Candidate(structure, result, rows, parameters, fit_rms, cv_rms, cv_se, status,
                     reason, time.perf_counter() - start, scores=scores)


def on_common_logs(candidates: list[Candidate]) -> None:
    """Recompute ``cv_rms`` and ``cv_se`` of the scored candidates over the held-out logs
    every one of them predicted, so that the rule compares like with like (a log another
    structure's refit could not determine drops out for all)."""
    scored = [c for c in candidates if c.cv_rms is not None]
    if not scored:
        return
    common = [i for i in range(len(scored[0].scores))
              if all(c.scores[i] is not None for c in scored)]
    for c in scored:
        if not common:
            c.cv_rms = c.cv_se = None
            c.status, c.reason = "undetermined", "no held-out log every structure predicted"
            continue
        c.cv_rms, c.cv_se = _mean_se([float(c.scores[i] or 0.0) for i in common])


def one_standard_error(candidates: list[Candidate],
                       fixed: dict[str, float]) -> Candidate:
    """The candidate the one-standard-error rule chooses (module docstring); UserError when
    none could be cross-validated."""
    scored = [c for c in candidates if c.cv_rms is not None]
    if not scored:
        reasons = "; ".join(f"{c.structure.name}: {c.status} ({c.reason})" for c in candidates)
        raise UserError("--model auto: no candidate structure could be cross-validated on "
                        f"these logs ({reasons}); name one with --model")
    best = min(scored, key=lambda c: c.cv_rms or 0.0)
    threshold = (best.cv_rms or 0.0) + (best.cv_se or 0.0)
    within = [c for c in scored if (c.cv_rms or 0.0) <= threshold]
    chosen = min(within, key=lambda c: (free_count(c.structure, fixed, LUMPED_NAMES),
                                        c.cv_rms or 0.0))
    chosen.chosen = True
    return chosen


def choose(logs: list[Log], prior: Lumped, fixed: dict[str, float], group: str = "log",
           candidates: tuple[Structure, ...] = CANDIDATES,
           on_candidate: Any = None) -> tuple[Candidate, list[Candidate]]:
    """(the chosen candidate, every candidate in :data:`CANDIDATES` order); at least two
    logs (the caller fits :data:`DEFAULT_STRUCTURE` to one: nothing to cross-validate)."""
    if len(logs) < 2:
        raise UserError("--model auto: cross-validation needs at least two logs; name a "
                        "structure with --model")
    done: list[Candidate] = []
    for structure in candidates:
        warm = next((c.result for c in done if c.structure.name == structure.warm_from), None)
        candidate = evaluate(structure, logs, prior, fixed, group, warm)
        done.append(candidate)
        if on_candidate is not None:
            on_candidate(candidate)
    on_common_logs(done)
    return one_standard_error(done, fixed), done
