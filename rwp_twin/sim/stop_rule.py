"""A proved early decision for one closed-loop scenario: caught for good, or lost for good.

The batch (:mod:`rwp_twin.sim.batch`) can stop a scenario as soon as its outcome is
certain. :func:`design_stop_rule` derives the two tests for one design
(parameters, controller, rate, estimator kind, sensors) and packs them into a
flat vector; :func:`stop_verdict` evaluates them inside the compiled loop, once
a sample, from the plant state and the estimate. The proofs are in
``docs/region.md``; in short:

**Caught.** About the equilibrium X* of the sampled loop (θ* = 0, wheel at
ω* = −k1·e_c/k3 for a constant angle offset e_c of the estimate), the deviation
x obeys, while the clamp is inactive,

    x_{k+1} = A_cl·x_k − Γ·K·ẽ_k + d_k,    A_cl = Φ − Γ·K (zero-order hold),

with ẽ_k the estimate's error beyond e_c (|ẽ_i| ≤ ē_i) and d_k the sin θ − θ
remainder of one sample (|sin θ − θ| ≤ θ_sup³/6). By superposition every output
c·x_k (the tilt, the command, the speeds) is bounded for all k ≥ 0 by

    |c·x_k| ≤ ‖c‖_{P⁻¹}·√(x_0ᵀ P x_0) + β_c,

P the Lyapunov matrix of A_cl (A_clᵀPA_cl − P = −I, so ‖A_cl^k x‖_P ≤ ‖x‖_P)
and β_c the ℓ1 sum of the output's response to the bounded disturbances. The
radius r is the largest for which these bounds keep |θ| in the settling band,
the command inside the clamp and the tilt inside θ_sup between samples; by
induction on k the loop then stays linear and inside the band for ever.
So x_0ᵀPx_0 ≤ r² is a certificate that the scenario succeeds.

**Lost.** The supervisor trips, and stays disarmed, once the tilt passes the
cut-off, so a scenario is lost at the first sample with |θ| > tilt_limit. It is
lost earlier, whatever the current does, once |θ| > θ_h = asin(|b1|·I_max/a1)
with θ·θ̇ ≥ 0: there θ̈·sign θ ≥ a1·sin|θ| − |b1|·I_max > 0, so |θ| grows
monotonically up to the cut-off (pivot friction only delays it; the test is off
with wheel friction, which couples the wheel speed in).

What is assumed (not proved) is stated with each estimator's error budget in
:func:`estimator_budget`: for the ``true`` estimator the budget is the encoder's
half count plus 6σ of noise, exact; for the others, the estimate's error is
measured against the plant and must stay inside the budget for a dwell time
before a decision, and is assumed to stay there afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.estimators import KIND_TRUE
from rwp_twin.estimators.layout import BIAS_KINDS
from rwp_twin.model import linearize_current
from rwp_twin.params import Params
from rwp_twin.plant.kernels import X_THETA, X_THETA_DOT, X_WHEEL_SPEED

R_ENABLED, R_CAUGHT_ON, R_CENTRE_THETA, R_CENTRE_WHEEL, R_OFFSET = range(5)
"""Rule on; caught test on; X* = (θ*, 0, ω*) [rad, rad/s]; e_c, the estimate's constant
angle offset [rad]."""
R_BUDGET = 5
"""Three entries: the estimate's error budget ē on (θ, θ̇, θ̇_r) [rad, rad/s, rad/s]."""
R_DWELL = R_BUDGET + 3
"""Samples the error must stay inside the budget before any decision."""
R_TILT_LIMIT, R_HOLD = R_DWELL + 1, R_DWELL + 2
"""The tilt cut-off [rad]; θ_h = asin(|b1|·I_max/a1), the largest tilt the clamped current
can hold [rad] (inf: the escape test is off)."""
R_STRIDE, R_HORIZON = R_HOLD + 1, R_HOLD + 2
"""Samples between two caught tests; N, the samples of future the test reads explicitly."""
R_POWER = R_HORIZON + 1
"""Nine entries: A_cl^N, row major."""
R_SUP = R_POWER + 9
"""OUTPUTS×3 entries: s[c, i] = sup_{m≥0} |(c·A_cl^m)_i| (the tail beyond N)."""
R_LIMITS = R_SUP + 3 * 4
"""OUTPUTS entries: what each output's free response may use, β_c already taken off."""
R_RESPONSE = R_LIMITS + 4
"""N·OUTPUTS·3 entries: c·A_cl^k for k < N (k major, then output, then state)."""
OUTPUTS = 4
"""Outputs bounded by the caught test: θ, θ̇, θ̇_r and K·x (the command)."""
HEADER_SIZE = R_RESPONSE
"""Length of the rule vector before the response block."""

UNDECIDED, CAUGHT, LOST = 0, 1, -1
"""Verdicts of :func:`stop_verdict`."""

NOISE_SIGMAS = 6.0
"""Gaussian noise is taken as bounded by this many σ (P(|n| > 6σ) ≈ 2·10⁻⁹ a draw)."""
SUP_FACTOR = 1.5
"""θ_sup, the tilt bound between samples, as a multiple of the settling band."""
LIMIT_SHARE = 0.9
"""Share of each limit the certificate may use (the rest covers the RK4 error, ~1e-11)."""
ESTIMATOR_DWELL = 0.2
"""Time the error of an estimator other than ``true`` must stay in budget first [s]."""
MAX_POWERS = 200_000
"""Most powers of A_cl formed (a loop slower than this many samples per decade is refused)."""
HORIZON_DECAY = 0.05
"""N, the future the caught test reads sample by sample, ends where ‖A_cl^N‖_∞ ≤ this."""
CHECK_PERIOD = 0.02
"""Time between two full caught tests of one scenario [s] (the cheap part runs every sample)."""
WHEEL_ROOM = 1e3
"""Room given to the wheel speed's deviation from ω* [rad/s] (it only bounds the friction)."""


@dataclass(frozen=True)
class StopRule:
    """The two tests for one design, packed for :func:`stop_verdict` (SI units)."""

    vector: np.ndarray
    """The rule vector (R_* layout), float64."""
    caught_limits: tuple[float, float, float, float]
    """What the free response of θ, θ̇, θ̇_r and K·x may use [rad, rad/s, rad/s, A]; the
    caught test is off (all 0) when no certificate exists."""
    budget: tuple[float, float, float]
    """ē on (θ, θ̇, θ̇_r): the estimate's error allowed beyond its constant offset."""
    centre: tuple[float, float, float]
    """X* = (θ*, 0, ω*) [rad, rad/s, rad/s], the equilibrium the test is centred on."""
    why_no_certificate: str
    """Why the caught test is off (empty when it is on)."""

    @property
    def caught_on(self) -> bool:
        """Whether the caught test can ever fire."""
        return bool(self.vector[R_CAUGHT_ON] > 0)


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    m = np.zeros((4, 4))
    m[:3, :3], m[:3, 3] = a, b
    e = scipy.linalg.expm(m * dt)
    return e[:3, :3], e[:3, 3]


def _remainder_gain(a: np.ndarray, g: np.ndarray, dt: float) -> np.ndarray:
    """An upper bound on ∫₀^dt |e^{As}·g| ds per component.

    |e^{As}g − g|_∞ ≤ (e^{‖A‖_∞·s} − 1)·‖g‖_∞, so each component's integrand is at most
    |g_i| + (e^{‖A‖_∞·dt} − 1)·‖g‖_∞ over the sample.
    """
    norm = float(np.max(np.abs(a).sum(axis=1)))
    return dt * (np.abs(g) + math.expm1(norm * dt) * float(np.max(np.abs(g))))


@dataclass(frozen=True)
class _Powers:
    """A_cl^m for m < count, and a block length B with ‖A_cl^B‖_∞ ≤ ½."""

    powers: np.ndarray
    block: int


@njit(cache=True)
def _power_table(a_cl: np.ndarray, decay: float, most: int) -> tuple[np.ndarray, int, int]:
    """(A_cl^m for m < 8N + 2B, B, N): B the first m with ‖A_cl^m‖_∞ ≤ ½, N with ≤ decay."""
    table = np.empty((most, 3, 3))
    table[0] = np.eye(3)
    block = horizon = 0
    m = 1
    while m < most:
        table[m] = table[m - 1] @ a_cl
        norm = np.max(np.sum(np.abs(table[m]), axis=1))
        if block == 0 and norm <= 0.5:
            block = m
        if horizon == 0 and norm <= decay:
            horizon = m
        m += 1
        if block > 0 and horizon > 0 and m >= 8 * horizon + 2 * block:
            break
    return table[:m], block, horizon


def _powers(a_cl: np.ndarray, decay: float) -> tuple[_Powers, int]:
    """Enough powers of A_cl for :func:`_l1_sums`; N, the first m with ‖A_cl^m‖_∞ ≤ decay."""
    table, block, horizon = _power_table(np.ascontiguousarray(a_cl), decay, MAX_POWERS)
    if block == 0 or horizon == 0:
        raise ValueError("the sampled loop decays too slowly for a catching certificate")
    return _Powers(table.copy(), block), horizon


def _l1_sums(p: _Powers, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """S[c, i] = Σ_{m≥0} |rows[c]·A_cl^m·columns[:, i]|, an upper bound.

    Exact up to M = len − B; beyond, with ‖A^B‖_∞ ≤ ½, the sum over m ≥ M is at most
    2·Σ_{M≤m<M+B} ‖rows[c]·A^m‖₁·‖columns[:, i]‖_∞.
    """
    cut = p.powers.shape[0] - p.block
    left = np.einsum("cj,mjk->mck", rows, p.powers)  # rows·A^m
    total = np.abs(np.einsum("mck,ki->mci", left[:cut], columns)).sum(axis=0)
    tail = 2.0 * np.abs(left[cut:]).sum(axis=(0, 2))
    return total + np.outer(tail, np.abs(columns).max(axis=0))


def _sup_rows(p: _Powers, rows: np.ndarray) -> np.ndarray:
    """s[c, i] ≥ sup_{m≥0} |(rows[c]·A_cl^m)_i| (beyond the stored powers: the ℓ1 bound)."""
    cut = p.powers.shape[0] - p.block
    left = np.abs(np.einsum("cj,mjk->mck", rows, p.powers))
    tail = left[cut:].sum(axis=2).max(axis=0)
    return np.maximum(left[:cut].max(axis=0), tail[:, None])


def holdable_tilt(params: Params, limit: float, settle_band: float, tilt_limit: float) -> float:
    """θ_h = asin(|b1|·I_max/a1) [rad], beyond which a pendulum moving outwards cannot be
    stopped short of the cut-off; inf where the escape test does not hold (wheel friction
    couples the wheel speed in, or θ_h is not between the settling band and the cut-off)."""
    push = abs(params.b1) * limit
    if params.flywheel.friction > 0 or push >= params.a1:
        return math.inf
    hold = math.asin(push / params.a1)
    if not settle_band < hold < tilt_limit < math.pi - hold:
        return math.inf
    return hold


def reading_error(params: Params) -> float:
    """|y_θ − θ − δ| ≤ π/cpr + 6σ [rad]: the pendulum encoder's half count and its noise."""
    sensors = params.sensors
    half_count = math.pi / sensors.pendulum_cpr if sensors.pendulum_cpr > 0 else 0.0
    return half_count + NOISE_SIGMAS * sensors.noise_std


BUDGET_SHAPE = (1.0, 10.0, 300.0)
"""Relative error budget on (θ, θ̇, θ̇_r) of an estimator other than ``true`` (the shape of
the HOMD family: its rate error settles near 10× its angle error)."""
BUDGET_SHARE = 0.7
"""Largest share of any bound of the caught test that the estimate's error may take."""

def design_stop_rule(
    params: Params,
    controller: ControllerConfig,
    dt: float,
    kind: int,
    settle_band: float,
    plant_max_current: float | None = None,
) -> StopRule:
    """The caught and lost tests of the loop sampled every ``dt`` [s] with estimator ``kind``.

    ``settle_band`` [rad] is the |θ| band of success (``Tolerances.settle_theta``);
    ``plant_max_current`` the plant's own clamp [A] (default the motor's). Friction is
    viscous (as in ``params``); Coulomb friction, a current lag and a measurement delay
    are outside the proof (the batch refuses a stop rule with them).
    """
    if (controller.start_mode, controller.after_fall) != ("balance", "stay"):
        raise ValueError(
            "stop rule: the proof is for the balance controller (start_mode 'balance', "
            f"after_fall 'stay'), got {controller.start_mode!r}, {controller.after_fall!r}"
        )
    a, b = linearize_current(params)
    phi, gamma = _zoh(a, b, dt)
    k = np.asarray(controller.K, dtype=float)
    a_cl = phi - np.outer(gamma, k)
    limit = min(controller.max_current, plant_max_current or params.motor.max_current)
    reading = reading_error(params)
    dwell = kind != KIND_TRUE
    bias = params.sensors.pendulum_bias
    # The constant part of the angle error: the bias, unless the estimator removes it.
    offset = 0.0 if kind in BIAS_KINDS else bias
    # Equilibrium with θ̇* = 0: rows 2 and 3 of A·X* + B·u* = 0, u* = −K·(X* + (e_c, 0, 0)).
    feedback = np.outer(b, k)
    theta_c, wheel_c = np.linalg.solve((a - feedback)[1:, [0, 2]], feedback[1:, 0] * offset)
    centre = np.array([theta_c, 0.0, wheel_c])
    u_centre = -float(k @ (centre + np.array([offset, 0.0, 0.0])))
    header = np.zeros(HEADER_SIZE)
    header[R_ENABLED] = 1.0
    header[R_CENTRE_THETA], header[R_CENTRE_WHEEL], header[R_OFFSET] = theta_c, wheel_c, offset
    header[R_DWELL] = max(1, round(ESTIMATOR_DWELL / dt)) if dwell else 0
    header[R_TILT_LIMIT] = controller.tilt_limit
    header[R_HOLD] = holdable_tilt(params, limit, settle_band, controller.tilt_limit)
    header[R_STRIDE] = max(1, round(CHECK_PERIOD / dt))
    # The true kind's error is the reading's, exactly; another kind gets the largest budget
    # of BUDGET_SHAPE that leaves every bound at least half its room.
    budget = (reading, 0.0, 0.0)
    if not np.max(np.abs(np.linalg.eigvals(a_cl))) < 1.0:
        return StopRule(header, (0.0,) * 4, budget, _triple(centre), "the sampled loop is unstable")
    powers, horizon = _powers(a_cl, HORIZON_DECAY)
    rows = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], k])

    # Response sums to the input (Γ) and to the three unit directions of the remainder.
    sums = _l1_sums(powers, rows, np.column_stack([gamma, np.eye(3)]))

    def bounds(errors: tuple[float, float, float]) -> tuple[np.ndarray, str]:
        return _caught_limits(
            params, a, sums, rows, dt, limit, errors, centre, u_centre, offset,
            settle_band, controller.tilt_limit,
        )

    if kind != KIND_TRUE:
        room, _ = bounds((0.0, 0.0, 0.0))
        tiny = 1e-6
        unit, _ = bounds((tiny * BUDGET_SHAPE[0], tiny * BUDGET_SHAPE[1], tiny * BUDGET_SHAPE[2]))
        cost = (room - unit) / tiny
        share = np.where(cost > 0, BUDGET_SHARE * room / np.maximum(cost, 1e-300), np.inf)
        scale = float(np.min(share))
        scale = max(scale, 2.0 * reading) if math.isfinite(scale) else 2.0 * reading
        budget = (scale * BUDGET_SHAPE[0], scale * BUDGET_SHAPE[1], scale * BUDGET_SHAPE[2])
    header[R_BUDGET : R_BUDGET + 3] = budget
    limits, why = bounds(budget)
    if why:
        return StopRule(header, (0.0,) * 4, budget, _triple(centre), why)
    header[R_CAUGHT_ON] = 1.0
    header[R_HORIZON] = horizon
    header[R_POWER : R_POWER + 9] = powers.powers[horizon].ravel()
    header[R_SUP : R_SUP + 3 * OUTPUTS] = _sup_rows(powers, rows).ravel()
    header[R_LIMITS : R_LIMITS + OUTPUTS] = limits
    response = np.einsum("cj,mjk->mck", rows, powers.powers[:horizon]).ravel()
    vector = np.concatenate([header, response])
    return StopRule(vector, tuple(limits.tolist()), budget, _triple(centre), "")


def cutoff_rule(tilt_limit: float) -> np.ndarray:
    """A rule vector with the cut-off test alone: LOST at the first sample with |θ| >
    ``tilt_limit`` [rad] or a non-finite state, never CAUGHT (the caught test and the
    escape test off).

    It needs no proof, so it holds for any plant, friction law, delay, jitter or pendulum
    sensor: the scenario it stops is one the supervisor trips on (|θ| past the cut-off),
    and its largest |θ| is then already past the cut-off, as over the full horizon; a
    non-finite state stays non-finite. Whether a scenario is caught (success and largest
    |θ| within the cut-off) is the same with it as over the full horizon, to the bit.
    """
    if not (math.isfinite(tilt_limit) and tilt_limit > 0.0):
        raise ValueError(f"tilt_limit must be finite and > 0, got {tilt_limit!r}")
    header = np.zeros(HEADER_SIZE)
    header[R_ENABLED] = 1.0
    header[R_BUDGET : R_BUDGET + 3] = math.inf
    header[R_TILT_LIMIT] = tilt_limit
    header[R_HOLD] = math.inf
    header[R_STRIDE] = 1.0
    return header


def needs_proof(rule: np.ndarray) -> bool:
    """Whether the rule vector ``rule`` makes a proved decision (its caught test or its
    escape test is on), valid only for the design it was derived for; False for
    :func:`cutoff_rule`'s, which holds for any plant (a vector shorter than a rule's
    header is no cut-off rule: True)."""
    if rule.shape[0] < HEADER_SIZE:
        return True
    return bool(rule[R_CAUGHT_ON] > 0.0 or math.isfinite(rule[R_HOLD]))


def _triple(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def _caught_limits(
    params: Params,
    a: np.ndarray,
    sums: np.ndarray,
    rows: np.ndarray,
    dt: float,
    limit: float,
    budget: tuple[float, float, float],
    centre: np.ndarray,
    u_centre: float,
    offset: float,
    band: float,
    tilt_limit: float,
) -> tuple[np.ndarray, str]:
    """The free response's share of each output's limit, or a reason there is none."""
    e_theta, e_rate, e_wheel = budget
    if band + abs(offset) + e_theta >= tilt_limit:
        return np.zeros(OUTPUTS), "the settling band plus the estimate's error reach the cut-off"
    theta_sup = SUP_FACTOR * band
    # |sin θ − θ| ≤ θ_sup³/6 enters both accelerations through (0, a1, −a1).
    g = np.array([0.0, params.a1, -params.a1])
    d_bound = theta_sup**3 / 6.0 * _remainder_gain(a, g, dt)
    gains = np.abs(rows[3])
    u_error = gains[0] * e_theta + gains[1] * e_rate + gains[2] * e_wheel
    beta = sums[:, 0] * u_error + sums[:, 1:] @ d_bound
    j, c_p, c_r = params.J, params.pendulum.friction, params.flywheel.friction
    wheel_bound = abs(centre[2]) + WHEEL_ROOM
    # Between samples |θ(t)| ≤ |θ_k| + dt·|θ̇_k| + ½dt²·max|θ̈| must stay below θ_sup.
    accel = params.a1 * theta_sup + abs(params.b1) * limit + c_r * wheel_bound / j
    rate_limit = (theta_sup - band - 0.5 * dt * dt * accel) / (dt + 0.5 * dt * dt * c_p / j)
    limits = np.array([
        LIMIT_SHARE * band - abs(centre[0]),
        LIMIT_SHARE * rate_limit,
        WHEEL_ROOM,
        LIMIT_SHARE * limit - abs(u_centre) - u_error,
    ]) - beta
    if np.any(limits <= 0):
        names = ("tilt band", "tilt rate", "wheel speed", "current clamp")
        worst = names[int(np.argmin(limits))]
        return limits, f"the estimate's error budget and the remainder use up the {worst}"
    return limits, ""


@njit(cache=True)
def _free_response_fits(rule: np.ndarray, d0: float, d1: float, d2: float) -> bool:
    """Whether |c·A_cl^k·x| ≤ limit_c for every output c and every k ≥ 0 (x = (d0, d1, d2))."""
    horizon = int(rule[R_HORIZON])
    for k in range(horizon):
        base = R_RESPONSE + k * OUTPUTS * 3
        for c in range(OUTPUTS):
            r = base + 3 * c
            if abs(rule[r] * d0 + rule[r + 1] * d1 + rule[r + 2] * d2) > rule[R_LIMITS + c]:
                return False
    p = R_POWER
    z0 = rule[p] * d0 + rule[p + 1] * d1 + rule[p + 2] * d2
    z1 = rule[p + 3] * d0 + rule[p + 4] * d1 + rule[p + 5] * d2
    z2 = rule[p + 6] * d0 + rule[p + 7] * d1 + rule[p + 8] * d2
    for c in range(OUTPUTS):
        s = R_SUP + 3 * c
        if rule[s] * abs(z0) + rule[s + 1] * abs(z1) + rule[s + 2] * abs(z2) > rule[R_LIMITS + c]:
            return False
    return True


@njit(cache=True)
def stop_verdict(
    rule: np.ndarray, x: np.ndarray, estimate: np.ndarray, dwell: int, k: int
) -> tuple[int, int]:
    """(verdict, dwell) after sample ``k``: CAUGHT, LOST or UNDECIDED, and the samples in a
    row the estimate's error has been inside the budget. ``x`` is the plant state (θ_r, θ,
    θ̇_r, θ̇, I) the estimate ``estimate`` (θ̂, θ̇̂, θ̇_r̂, …) was made of."""
    theta, rate, wheel = x[X_THETA], x[X_THETA_DOT], x[X_WHEEL_SPEED]
    if not (math.isfinite(theta) and math.isfinite(rate) and math.isfinite(wheel)):
        return LOST, 0
    inside = (
        abs(estimate[0] - theta - rule[R_OFFSET]) <= rule[R_BUDGET]
        and abs(estimate[1] - rate) <= rule[R_BUDGET + 1]
        and abs(estimate[2] - wheel) <= rule[R_BUDGET + 2]
    )
    dwell = dwell + 1 if inside else 0
    tilt = abs(theta)
    if tilt > rule[R_TILT_LIMIT] or (tilt > rule[R_HOLD] and theta * rate >= 0.0):
        return LOST, dwell
    if rule[R_CAUGHT_ON] > 0.0 and inside and dwell >= rule[R_DWELL]:
        d0 = theta - rule[R_CENTRE_THETA]
        d2 = wheel - rule[R_CENTRE_WHEEL]
        # k = 0 of the free response first: a cheap necessary condition, every sample.
        cheap = abs(d0) <= rule[R_LIMITS] and abs(rate) <= rule[R_LIMITS + 1]
        if cheap and k % int(rule[R_STRIDE]) == 0 and _free_response_fits(rule, d0, rate, d2):
            return CAUGHT, dwell
    return UNDECIDED, dwell
