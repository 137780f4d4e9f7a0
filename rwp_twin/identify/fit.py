"""Fitting the lumped model to measured logs: equation error, then output error.

1. **Equation error** (linear least squares) on smoothed derivatives
   (:mod:`rwp_twin.identify.derivatives`) gives a start cheaply: the pendulum's
   equation yields a1, b1 and the pivot friction, the wheel's equation b2
   (free swing), the clamped runs k/J_r = b1 + b2 and the bearing's friction.
2. **Output error**: every log is simulated open loop from its first sample
   with its measured current (:func:`rwp_twin.identify.model.simulate`,
   compiled) and scipy's trust-region least squares moves the constants to
   minimise the misfit of θ (free-swing logs) and of the wheel angle (all
   logs), each log weighted equally whatever its sample count.

Standard errors come from the Jacobian at the optimum, σ²·(JᵀJ)⁻¹ with σ² the
residual variance; the residuals of a simulation are correlated in time, so
they are a lower bound on the real uncertainty (docs/identification.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.optimize import least_squares, minimize_scalar
from threadpoolctl import threadpool_limits

from rwp_twin.errors import UserError
from rwp_twin.identify import model
from rwp_twin.identify.derivatives import smoothed_derivatives
from rwp_twin.identify.logs import Log, usable_pieces
from rwp_twin.identify.model import LUMPED_NAMES, PHYSICAL, Lumped, check_fixed
from rwp_twin.identify.structure import DEFAULT_STRUCTURE, LAG_BOUNDS, Structure

THETA_SCALE = 0.01
"""Residual scale of θ [rad]: the misfit weighs θ errors 100× more than wheel errors of
the same size, since the wheel angle is 0.13-rad quantised and integrates every small
speed error, while θ is what the controller and the estimators live on."""
WHEEL_SCALE = 1.0
"""Residual scale of the wheel angle [rad]."""
DIVERGED = 1e3
"""Residual that stands for a simulation that left the finite numbers."""
NOT_IDENTIFIABLE = 1e-7
"""A direction of the scaled Jacobian whose singular value is below this fraction of the
largest does not change the misfit: the files do not determine it."""
LOWER = {n: low for n, (low, _) in PHYSICAL.items()}
UPPER = {n: high for n, (_, high) in PHYSICAL.items()}
FIT_BLAS_THREADS = 1
"""BLAS threads while a fit runs (every BLAS of the process: numpy's and scipy's wheels
each bundle an OpenBLAS with a pool of its own; threadpoolctl finds and sets both). The
fit's linear algebra is on tall, narrow matrices (≈ 50 000 residuals × 8 constants: the
SVD of scipy's trust region, the J·v products of its step), which OpenBLAS's threads make
slower on a 2-core machine (the SVD of a 50 000 × 9 matrix 25 ms on one thread against
41 ms on two; ``identify --cross-validate`` 2.5× less CPU, docs/identification.md), and
one thread makes the result independent of the machine's core count."""

FIT_STEP = 1e-3
"""Samples closer than this [s] are thinned to about one per FIT_STEP for the fit: the
vise runs' 3 kHz would triple the cost for motion (a wheel spinning up over seconds)
that 1 kHz resolves."""


def thinned(log: Log, min_step: float) -> Log:
    """``log`` at the first sample at or after each multiple of ``min_step`` [s] (so one
    sample about every ``min_step``), the current averaged between them.

    The current kept at each sample is the mean of the measured current over the
    interval from the previous kept sample to the next (a trapezoid integral of
    every raw sample), so the impulse the wheel receives is unchanged.
    """
    t = log.t
    if float(np.min(np.diff(t))) >= min_step:
        return log
    targets = np.arange(t[0], t[-1], min_step)
    keep = np.unique(np.concatenate([np.searchsorted(t, targets), [len(t) - 1]]))
    charge = np.concatenate([[0.0], np.cumsum(0.5 * (log.current[1:] + log.current[:-1])
                                              * np.diff(t))])
    lo = keep[np.maximum(np.arange(len(keep)) - 1, 0)]
    hi = keep[np.minimum(np.arange(len(keep)) + 1, len(keep) - 1)]
    current = (charge[hi] - charge[lo]) / (t[hi] - t[lo])
    reference = None if log.reference is None else log.reference[keep]
    return Log(log.file, t[keep], current, log.wheel[keep], log.theta[keep], reference)


@dataclass
class Prepared:
    """A log with what every simulation of it needs, computed once."""

    log: Log
    kind: int
    x0: np.ndarray
    """Initial state (θ, θ̇, θ_r, θ̇_r): the first samples and smoothed velocities."""
    max_step: float
    lagged: tuple[float, np.ndarray] | None = field(default=None, repr=False, compare=False)
    """The last (τ, lagged current): a Jacobian's columns for the other constants ask for the
    same τ again (4 % of `identify --model auto --cross-validate` was recomputing it)."""

    @classmethod
    def of(cls, log: Log, min_step: float = 0.0) -> Prepared:
        """Prepare ``log``, thinned to about one sample per ``min_step`` [s] (see
        :func:`thinned`; 0 keeps every sample)."""
        _, theta_dot, _ = smoothed_derivatives(log.t, log.theta)
        _, wheel_speed, _ = smoothed_derivatives(log.t, log.wheel)
        kind = model.CLAMPED if log.kind == "clamped" else model.FREE
        if kind == model.CLAMPED:
            theta_dot[:] = 0.0
        x0 = np.array([log.theta[0], theta_dot[0], log.wheel[0], wheel_speed[0]])
        if min_step > 0.0:
            log = thinned(log, min_step)
        return cls(log, kind, x0, float(np.max(np.diff(log.t))))

    def simulate(self, p: np.ndarray) -> np.ndarray:
        """Rows (θ, θ̇, θ_r, θ̇_r) of the open-loop response with constants ``p``.

        A vector one longer than :data:`LUMPED_NAMES` carries a torque lag τ [s] last
        (a structure with ``lag``): the model is driven by the measured current through
        τ·İ = I_meas − I; τ ≤ 0 is none.
        """
        current = self.log.current
        constants = p
        if len(p) > len(LUMPED_NAMES):
            constants = p[: len(LUMPED_NAMES)]
            tau = float(p[len(LUMPED_NAMES)])
            if tau > 0.0:
                if self.lagged is None or self.lagged[0] != tau:
                    self.lagged = (tau, lag_response(self.log.t, current, current[0], tau))
                current = self.lagged[1]
        return model.simulate(constants, self.kind, self.log.t, current, self.x0, 1,
                              model.stable_step(constants))


@dataclass
class FitResult:
    """What a fit found (SI units)."""

    lumped: Lumped
    stderr: dict[str, float | None]
    """Standard error per constant; None when fixed or not identifiable."""
    fixed: dict[str, float]
    """Constants held fixed (by the user or because the files do not determine them)."""
    not_identifiable: list[str]
    at_bound: list[str]
    current_lag: float | None
    """First-order lag reference → measured current [s], when the logs have a reference."""
    current_lag_stderr: float | None
    logs: list[Log] = field(repr=False)
    """The logs fitted: the given ones, cut at gaps (:func:`usable_pieces`)."""
    evaluations: int = 0
    warnings: list[str] = field(default_factory=list)
    """Lines to show the user: gaps cut, samples left out, doubtful kinds and time units."""
    covariance: np.ndarray | None = field(default=None, repr=False)
    """Covariance of the constants in :attr:`covariance_names` (Jacobian at the optimum,
    residual variance scaled; :func:`covariance_of`); None without a free constant."""
    covariance_names: list[str] = field(default_factory=list)
    """The constants of :attr:`covariance` in its row order: the free, identifiable ones."""
    structure: str = DEFAULT_STRUCTURE.name
    """The model structure fitted (:mod:`rwp_twin.identify.structure`)."""
    absent: list[str] = field(default_factory=list)
    """Constants held at 0 because the structure has no such term (not in ``fixed``)."""
    model_lag: float | None = None
    """Torque lag behind the measured current [s], fitted when the structure has ``lag``."""
    model_lag_stderr: float | None = None

    def vector(self) -> np.ndarray:
        """What :meth:`Prepared.simulate` takes: the constants, and the lag when fitted."""
        p = self.lumped.vector()
        return p if self.model_lag is None else np.append(p, self.model_lag)

    def rms(self) -> list[dict[str, float | str]]:
        """Per log: kind, θ RMS and wheel-angle RMS of the open-loop fit [rad], every sample."""
        return [misfit(Prepared.of(log), self.vector()) for log in self.logs]


def misfit(prepared: Prepared, p: np.ndarray) -> dict[str, float | str]:
    """θ and wheel-angle RMS [rad] of the simulated ``prepared`` log with constants ``p``."""
    x = prepared.simulate(p)
    log = prepared.log
    theta = float(np.sqrt(np.mean((x[:, 0] - log.theta) ** 2)))
    wheel = float(np.sqrt(np.mean((x[:, 2] - log.wheel) ** 2)))
    return {"file": log.file, "kind": log.kind, "theta_rms": theta, "wheel_rms": wheel}


Simulator = Callable[[Prepared, np.ndarray], np.ndarray]
"""(prepared log, constants) → rows (θ, θ̇, θ_r, θ̇_r) on the log's time stamps."""


def compiled_simulator(prepared: Prepared, p: np.ndarray) -> np.ndarray:
    """The compiled RK4 simulator (:meth:`Prepared.simulate`)."""
    return prepared.simulate(p)


def residuals(p: np.ndarray, prepared: list[Prepared],
              simulator: Simulator = compiled_simulator) -> np.ndarray:
    """Scaled output-error residuals of every log, each log weighted equally."""
    parts = []
    for item in prepared:
        x = simulator(item, p)
        weight = 1.0 / math.sqrt(len(item.log.t))
        if item.kind == model.FREE:
            parts.append((x[:, 0] - item.log.theta) * (weight / THETA_SCALE))
        parts.append((x[:, 2] - item.log.wheel) * (weight / WHEEL_SCALE))
    r = np.concatenate(parts)
    return np.where(np.isfinite(r), r, DIVERGED)


def _lstsq(columns: list[np.ndarray], target: np.ndarray) -> np.ndarray:
    solution, *_ = np.linalg.lstsq(np.column_stack(columns), target, rcond=None)
    return solution


def equation_error_start(logs: list[Log], prior: Lumped) -> Lumped:
    """Linear least-squares estimates on smoothed derivatives (the output-error start)."""
    vp, vw = model.PENDULUM_COULOMB_SPEED, model.WHEEL_COULOMB_SPEED
    start = prior.as_dict()
    free = [log for log in logs if log.kind == "free-swing"]
    clamped = [log for log in logs if log.kind == "clamped"]
    if free:
        rows_t, target_t, rows_w, data = [], [], [], []
        for log in free:
            th, thd, thdd = smoothed_derivatives(log.t, log.theta)
            _, wd, wdd = smoothed_derivatives(log.t, log.wheel)
            # The bearing's coupling into θ̈ enters as two free regressors here.
            rows_t.append(np.column_stack([np.sin(th), log.current, -thd, -np.tanh(thd / vp),
                                           wd, np.tanh(wd / vw)]))
            target_t.append(thdd)
            data.append((th, thd, wd, wdd, log.current))
        a1, b1, pv, pc = _lstsq([np.vstack(rows_t)[:, i] for i in range(6)],
                                np.concatenate(target_t))[:4]
        start.update(a1=a1, b1=b1, pendulum_viscous=max(pv, 0.0), pendulum_coulomb=max(pc, 0.0))
        for th, thd, wd, wdd, current in data:
            rows_w.append((np.column_stack([current, -wd, -np.tanh(wd / vw)]),
                           wdd + a1 * np.sin(th) - pv * thd - pc * np.tanh(thd / vp)))
        b2, wv, wc = _lstsq([np.vstack([r[0] for r in rows_w])[:, i] for i in range(3)],
                            np.concatenate([r[1] for r in rows_w]))
        start.update(b2=b2, wheel_viscous=max(wv, 0.0), wheel_coulomb=max(wc, 0.0))
    if clamped:
        columns, target = [], []
        for log in clamped:
            _, wd, wdd = smoothed_derivatives(log.t, log.wheel)
            columns.append(np.column_stack([log.current, -wd, -np.tanh(wd / vw)]))
            target.append(wdd)
        ratio, gv, gc = _lstsq([np.vstack(columns)[:, i] for i in range(3)],
                               np.concatenate(target))
        b2 = start["b2"] if free else ratio - start["b1"]
        if b2 > 0 and ratio > 0:
            start.update(b2=b2, wheel_viscous=max(gv * b2 / ratio, 0.0),
                         wheel_coulomb=max(gc * b2 / ratio, 0.0))
    return Lumped(**start)


@njit(cache=True)
def lag_response(t: np.ndarray, reference: np.ndarray, start: float, tau: float) -> np.ndarray:
    """Current [A] of a first-order loop of time constant ``tau`` [s] following ``reference``.

    The reference is held between samples; the solution is exact on uneven steps.
    """
    out = np.empty_like(reference)
    out[0] = start
    for i in range(len(t) - 1):
        decay = math.exp(-(t[i + 1] - t[i]) / tau)
        out[i + 1] = reference[i] + (out[i] - reference[i]) * decay
    return out


def fit_current_lag(logs: list[Log]) -> tuple[float | None, float | None]:
    """First-order time constant [s] of the current loop and its standard error.

    I_meas follows I_ref through τ·İ = I_ref − I, integrated exactly on the
    log's own steps with the reference held between samples. None without a
    log whose reference current moves.
    """
    usable = [log for log in logs if log.reference is not None
              and float(np.max(np.abs(log.reference - log.current))) > 1e-3]
    if not usable:
        return None, None

    def response(tau: float, log: Log) -> np.ndarray:
        assert log.reference is not None  # only usable logs get here
        return lag_response(log.t, log.reference, log.current[0], tau)

    def cost(log_tau: float) -> float:
        tau = math.exp(log_tau)
        return sum(float(np.sum((response(tau, log) - log.current) ** 2)) for log in usable)

    best = minimize_scalar(cost, bounds=(math.log(1e-5), math.log(1.0)), method="bounded",
                           options={"xatol": 1e-4})
    tau = math.exp(best.x)
    n = sum(len(log.t) for log in usable)
    h = 1e-3 * tau
    jac = np.concatenate([(response(tau + h, log) - response(tau - h, log)) / (2 * h)
                          for log in usable])
    sigma2 = best.fun / max(n - 1, 1)
    stderr = math.sqrt(sigma2 / float(jac @ jac)) if float(jac @ jac) > 0 else None
    return tau, stderr


def covariance_of(jac: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(covariance σ²·(JᵀJ)⁺, singular values relative to the largest) of the constants at
    the optimum: ``jac`` the Jacobian of the residuals ``r`` there, σ² = rᵀr/(m − n) the
    residual variance; the pseudo-inverse drops the directions no log determines
    (:data:`NOT_IDENTIFIABLE`). Units: products of the constants' units."""
    dof = max(len(r) - jac.shape[1], 1)
    sigma2 = float(r @ r) / dof
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    keep = s > NOT_IDENTIFIABLE * s[0]
    inverse = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    return inverse * sigma2, s / s[0]


def fit(logs: list[Log], prior: Lumped, fixed: dict[str, float] | None = None,
        simulator: Simulator = compiled_simulator, structure: Structure | None = None,
        warm: FitResult | None = None, tolerance: float = 1e-8) -> FitResult:
    """Fit the lumped constants to ``logs`` jointly; ``fixed`` holds named constants.

    ``prior`` supplies the constants no log determines (reported as not
    identifiable) and the fixed ones not in ``fixed``. ``simulator`` is
    replaceable so that the benchmark can run the same fit on scipy's solve_ivp.
    ``structure`` (default :data:`DEFAULT_STRUCTURE`, viscous + Coulomb, the model
    before structures were chosen) holds its absent terms at 0 and may add a torque
    lag. ``warm``, a fit of the same structure on other logs, starts the optimiser
    from its constants (a cross-validation refit: the same optimum, fewer steps).
    ``tolerance`` is the optimiser's relative tolerance on the cost and the step
    (scipy's ``ftol`` and ``xtol``; its default 1e-8). The BLAS runs on one thread meanwhile
    (see :data:`FIT_BLAS_THREADS` why), put back after the fit.
    """
    with threadpool_limits(limits=FIT_BLAS_THREADS, user_api="blas"):
        return _fit(logs, prior, fixed, simulator, structure, warm, tolerance)


def _fit(logs: list[Log], prior: Lumped, fixed: dict[str, float] | None,
         simulator: Simulator, structure: Structure | None, warm: FitResult | None,
         tolerance: float) -> FitResult:
    """:func:`fit`'s work."""
    if not logs:
        raise UserError("no logs to fit")
    structure = structure or DEFAULT_STRUCTURE
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed) - set(LUMPED_NAMES))
    if unknown:
        raise UserError(f"--fix {unknown[0]}: not a lumped constant "
                        f"(one of {', '.join(LUMPED_NAMES)})")
    check_fixed(fixed)
    absent = [n for n in structure.absent if n not in fixed]
    # A gap in a log is no interval to integrate across (one late row cost minutes), and a
    # few samples identify nothing: cut and drop here, for every caller of the fit.
    logs, warnings = usable_pieces(logs)
    not_identifiable: list[str] = []
    if not any(log.kind == "free-swing" for log in logs):
        # Clamped runs only: the pendulum never moves, so gravity and the pivot are invisible,
        # and the wheel sees only b1 + b2: b1 stays at the prior (the datasheet k and J).
        for name in ("a1", "b1", "pendulum_viscous", "pendulum_coulomb", "pendulum_drag"):
            if name not in fixed and name not in absent:
                fixed[name] = getattr(prior, name)
                not_identifiable.append(name)
    start = equation_error_start(logs, prior).as_dict()
    if warm is not None:
        start.update({n: v for n, v in warm.lumped.as_dict().items() if n not in fixed})
    start.update({n: 0.0 for n in absent})
    start.update(fixed)
    held = {**fixed, **{n: 0.0 for n in absent}}
    prepared = [Prepared.of(log, FIT_STEP) for log in logs]
    free_names = [n for n in LUMPED_NAMES if n not in held]
    base = Lumped(**start).vector()
    index = [LUMPED_NAMES.index(n) for n in free_names]
    lower = np.array([LOWER[n] for n in free_names])
    upper = np.array([UPPER[n] for n in free_names])
    lag0 = None
    if structure.lag:
        tau, _ = fit_current_lag(logs)
        # The measured current already carries the drive's lag (5.9 ms on the authors' rig):
        # what is left to fit is small, so start at 1 ms rather than at that lag.
        lag0 = warm.model_lag if warm is not None and warm.model_lag else 1e-3
        lower, upper = np.append(lower, LAG_BOUNDS[0]), np.append(upper, LAG_BOUNDS[1])

    def full(q: np.ndarray) -> np.ndarray:
        p = base.copy()
        p[index] = q[: len(index)]
        return p if lag0 is None else np.append(p, q[len(index)])

    # The prior's own constants (a --params file) may lie outside: the start is clipped in.
    q0 = base[index] if lag0 is None else np.append(base[index], lag0)
    q0 = np.clip(q0, lower, upper)
    evaluations = 0
    names = free_names + (["model_lag"] if lag0 is not None else [])
    if names:
        solution = least_squares(lambda q: residuals(full(q), prepared, simulator), q0,
                                 bounds=(lower, upper), x_scale="jac", method="trf",
                                 ftol=tolerance, xtol=tolerance)
        q, jac, r = solution.x, solution.jac, solution.fun
        evaluations = int(solution.nfev + (solution.njev or 0) * len(q))
        covariance, singular = covariance_of(jac, r)
        errors = np.sqrt(np.maximum(np.diag(covariance), 0.0))
        at_bound = [n for n, active in zip(names, solution.active_mask, strict=True)
                    if active != 0]
        # The direction of the smallest singular value names the constants it mixes.
        if singular[-1] < NOT_IDENTIFIABLE:
            _, _, vt = np.linalg.svd(jac, full_matrices=False)
            weak = np.abs(vt[-1]) > 0.3
            not_identifiable += [n for n, w in zip(names, weak, strict=True) if w]
    else:
        q, errors, at_bound, covariance = q0, np.zeros(0), [], np.zeros((0, 0))
    # The covariance of what the logs determine: the free constants minus the undetermined.
    # (the lag, when fitted, is not one of the table's constants: docs/design.md §6)
    kept = [i for i, n in enumerate(names) if n in free_names and n not in not_identifiable]
    stderr: dict[str, float | None] = {n: None for n in LUMPED_NAMES}
    for n, e in zip(names, errors, strict=True):
        stderr[n] = None if n in not_identifiable else float(e)
    tau, tau_err = fit_current_lag(logs)
    p = full(q)
    return FitResult(
        lumped=Lumped.from_vector(p[: len(LUMPED_NAMES)]),
        stderr={n: stderr[n] for n in LUMPED_NAMES},
        fixed={n: start[n] for n in fixed},
        not_identifiable=not_identifiable,
        at_bound=at_bound,
        current_lag=tau,
        current_lag_stderr=tau_err,
        logs=logs,
        evaluations=evaluations,
        warnings=warnings,
        covariance=covariance[np.ix_(kept, kept)] if kept else None,
        covariance_names=[names[i] for i in kept],
        structure=structure.name,
        absent=absent,
        model_lag=None if lag0 is None else float(p[len(LUMPED_NAMES)]),
        model_lag_stderr=stderr.get("model_lag") if lag0 is not None else None,
    )
