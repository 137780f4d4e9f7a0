"""Cross-validation: refit without a log (or a kind of log), then predict what was left out.

A *fold* holds out one log (``group="log"``) or every log of one kind
(``group="kind"``: the free-swing chirps, or the clamped runs). The rest is
refitted by :func:`rwp_twin.identify.fit.fit` with the same prior and fixed
constants as the fit of every log, and each held-out log is predicted open
loop from its first sample with its measured current by
:func:`rwp_twin.identify.validate.predict`: exactly what ``rwp-twin identify
REST --validate HELD_OUT`` does, so the figures are the same.

A held-out log is not predicted silently wrong. Each row has a ``status``:

- ``ok``: predicted; θ and wheel-angle RMS [rad] over every sample;
- ``undetermined``: no log is left to fit, or the rest cannot determine a
  constant the held-out log's motion depends on (:data:`NEEDS`; the fit's
  ``not_identifiable``): clamped runs say nothing of gravity or the pivot,
  so a chirp held out of them has no prediction worth the name;
- ``diverged``: the prediction left the finite numbers, or an interval of the
  log is so long that the simulator's RK4 step (at most
  :data:`~rwp_twin.identify.model.MAX_SUBSTEPS` per interval) is beyond RK4's
  stability for the model's fastest rate (a gap in the log; the prediction
  then grows without meaning, 3·10⁴ rad RMS across a 1000 s gap, though finite).

The RMS fields are None unless the status is ``ok``, and ``reason`` says why.
User documentation: docs/identification.md, "Cross-validation".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import (
    LUMPED_NAMES,
    MAX_SUBSTEPS,
    STIFFNESS_STEP_FACTOR,
    Lumped,
    stable_step,
)

if TYPE_CHECKING:
    # The fit imports scipy's optimiser (seconds on a loaded machine): not at every start of
    # the command line, whose parser names GROUPS.
    from rwp_twin.identify.fit import FitResult
    from rwp_twin.identify.structure import Structure

GROUPS = ("log", "kind")
"""What a fold holds out: one log, or every log of one kind (free-swing, clamped)."""

NEEDS: dict[str, tuple[str, ...]] = {
    "free-swing": LUMPED_NAMES,
    # Clamped: θ̈_r = (b1 + b2)·(I − f_r) with f_r = (c_w·θ̇_r + F_w·σ)/b2. A fit of clamped
    # runs holds b1 at the prior and moves b2 to match b1 + b2, so b1 alone is not needed.
    "clamped": ("b2", "wheel_viscous", "wheel_coulomb", "wheel_drag"),
}
"""Constants the open-loop prediction of a log of each kind depends on (see the model)."""

Row = dict[str, Any]

RK4_STABILITY = 2.78
"""|h·λ| beyond which RK4 amplifies a mode: 2.785 on the negative real axis (friction),
2.83 on the imaginary axis (the pendulum's swing); the smaller, rounded down."""


def folds(logs: list[Log], group: str) -> list[list[int]]:
    """Indices of ``logs`` held out together, one list per fold, in the logs' order."""
    if group == "log":
        return [[i] for i in range(len(logs))]
    if group == "kind":
        kinds: dict[str, list[int]] = {}
        for i, log in enumerate(logs):
            kinds.setdefault(log.kind, []).append(i)
        return list(kinds.values())
    raise UserError(f"--group {group!r}: expected one of {', '.join(GROUPS)}")


def _undetermined(log: Log, refit: FitResult) -> list[str]:
    return [n for n in NEEDS[log.kind] if n in refit.not_identifiable]


def _unstable_interval(log: Log, p: np.ndarray) -> tuple[int, float, float] | None:
    """(first interval, its length [s], h·rate) where the simulator's RK4 step is beyond
    :data:`RK4_STABILITY`, or None. The step per interval is the one
    :func:`rwp_twin.identify.model.simulate` takes (as many sub-steps as
    :func:`stable_step` asks, at most MAX_SUBSTEPS); the rate is the steepest friction
    slope or, free to swing, √a1 [1/s], whichever is larger."""
    max_step = stable_step(p)
    # Clamped, the pendulum does not swing: gravity sets no rate there.
    swing = float(np.sqrt(abs(p[0]))) if log.kind == "free-swing" else 0.0
    rate = max(STIFFNESS_STEP_FACTOR / max_step, swing)
    dt = np.diff(log.t)
    steps = np.minimum(np.maximum(np.ceil(dt / max_step), 1.0), MAX_SUBSTEPS)
    product = dt / steps * rate
    bad = np.flatnonzero(product > RK4_STABILITY)
    if not bad.size:
        return None
    i = int(bad[0])
    return i, float(dt[i]), float(product[i])


def _first_nonfinite(log: Log, row: dict[str, Any]) -> int | None:
    bad = ~(np.isfinite(row["theta"]) & np.isfinite(row["wheel_angle"]))
    return int(np.argmax(bad)) if bad.any() else None


def _row(number: int, log: Log, refit: FitResult | None, full: Lumped | None,
         seconds: float, rest: list[Log]) -> Row:
    row: Row = {
        "fold": number,
        "held_out": log.file,
        "kind": log.kind,
        "status": "ok",
        "reason": None,
        "theta_rms": None,
        "wheel_rms": None,
        "fitted_on": list(dict.fromkeys(item.file for item in rest)),
        "lumped": None,
        "change": None,
        "not_identifiable": [],
        "fit_seconds": seconds,
    }
    if refit is None:
        row.update(status="undetermined", reason="no log is left to fit without it")
        return row
    constants = refit.lumped.as_dict()
    row.update(lumped=constants, not_identifiable=list(refit.not_identifiable))
    if full is not None:
        reference = full.as_dict()
        row["change"] = {n: constants[n] - reference[n] for n in LUMPED_NAMES}
    missing = _undetermined(log, refit)
    if missing:
        kinds = sorted({item.kind for item in rest})
        row.update(status="undetermined",
                   reason=f"the other logs ({', '.join(kinds)} only) cannot determine "
                          f"{', '.join(missing)}, which a {log.kind} log needs")
        return row
    from rwp_twin.identify.validate import predict

    unstable = _unstable_interval(log, refit.lumped.vector())
    if unstable is not None:
        i, length, product = unstable
        row.update(status="diverged",
                   reason=f"the open-loop prediction is unstable: the {length:.6g} s interval "
                          f"after sample {i} (t = {log.t[i]:.6g} s) takes RK4 steps of h·rate "
                          f"= {product:.3g}, beyond RK4's stability ({RK4_STABILITY}); a gap "
                          "in the log?")
        return row
    predicted = predict(log, refit.lumped, refit.model_lag)
    bad = _first_nonfinite(log, predicted)
    if bad is not None:
        row.update(status="diverged",
                   reason=f"the open-loop prediction left the finite numbers at sample {bad} "
                          f"of {len(log.t)} (t = {log.t[bad]:.6g} s)")
        return row
    row.update(theta_rms=predicted["theta_rms"], wheel_rms=predicted["wheel_rms"])
    return row


def cross_validate(logs: list[Log], prior: Lumped, fixed: dict[str, float] | None = None,
                   group: str = "log", full: Lumped | None = None,
                   on_row: Callable[[Row], None] | None = None,
                   fitter: Callable[..., FitResult] | None = None,
                   structure: Structure | None = None,
                   warm: FitResult | None = None,
                   tolerance: float | None = None) -> list[Row]:
    """One row per log of ``logs``: refitted without its fold, then predicted.

    ``prior`` and ``fixed`` are passed to every refit as to the fit of all logs;
    ``full`` (that fit's constants, when known) gives each row's ``change``
    (refit minus full, the constants' units). ``on_row`` is called with each row
    as soon as it is known (the command line prints it then). Rows are in the
    logs' order within each fold, folds in the order of their first log. Keys:
    fold (1-based), held_out (the file as given), kind, status, reason,
    theta_rms and wheel_rms [rad], fitted_on (the files the refit saw, from
    the fit's own inputs), lumped, change, not_identifiable, fit_seconds [s].
    ``fitter`` replaces :func:`rwp_twin.identify.fit.fit` (looked up at the call, so
    a test can watch its inputs). A KeyboardInterrupt stops it between any two
    simulations (each a few milliseconds). ``structure`` and ``warm`` go to every
    refit (:func:`rwp_twin.identify.fit.fit`; given only when not None), and so does
    ``tolerance``, the optimiser's.
    """
    if fitter is None:
        from rwp_twin.identify import fit as fit_module

        fitter = fit_module.fit
    rows: list[Row] = []
    extra: dict[str, Any] = {}
    if structure is not None:
        extra["structure"] = structure
    if warm is not None:
        extra["warm"] = warm
    if tolerance is not None:
        extra["tolerance"] = tolerance
    for number, held in enumerate(folds(logs, group), start=1):
        rest = [log for i, log in enumerate(logs) if i not in held]
        start = time.perf_counter()
        refit = fitter(rest, prior, dict(fixed or {}), **extra) if rest else None
        seconds = time.perf_counter() - start
        # What the refit really saw (its inputs cut at gaps), not what it was meant to see.
        fitted = refit.logs if refit is not None else []
        for i in held:
            row = _row(number, logs[i], refit, full, seconds, fitted)
            rows.append(row)
            if on_row is not None:
                on_row(row)
    return rows
