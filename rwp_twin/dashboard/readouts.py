"""Numbers a newcomer can read: the tilt budget, and what a gain change does to the loop.

**The tilt budget.** Four different "largest tilt" figures used to sit on the first screen
(the sizing's recoverable tilt, the clamp's holdable tilt, the cut-off, the reset bound).
They answer four different questions, and they are ordered: what this controller is
known to catch ≤ what the current clamp can hold at all ≤ where the loop gives up ≤ what
the wheel could catch with the motor's whole supply voltage. :func:`tilt_budget` states
them once, in that order, each with its question.

**Closed-loop poles.** For the gains in force, the poles of the sampled linear loop
(current input, zero-order hold at the loop's rate, the model's a1, b1, b2), given as
their continuous-time equivalents s = ln(z)/T [1/s], and the 2 % settling time of the
slowest one, 4/|Re s| [s]: what a change of Q or R does, beside the K it gives. It is the
small-signal answer: the clamp, the estimator and friction are not in it.
"""

from __future__ import annotations

import math

import numpy as np

from rwp_twin.checks import zoh_current_model
from rwp_twin.params import Params

SETTLING_FACTOR = 4.0
"""2 % settling of a first-order mode: e^(−4) ≈ 1.8 % after 4 time constants."""


def closed_loop_poles(params: Params, gains: tuple[float, float, float], rate: float) -> np.ndarray:
    """Continuous-time equivalents s = ln(z)·rate [1/s] of the poles z of the sampled loop
    x⁺ = (Φ − Γ·K)·x, slowest (largest real part) first."""
    phi, gamma = zoh_current_model(params.a1, params.b1, params.b2, 1.0 / rate)
    z = np.linalg.eigvals(phi - np.outer(gamma, np.asarray(gains, dtype=float)))
    with np.errstate(divide="ignore"):
        s = np.log(z.astype(complex)) * rate
    return s[np.argsort(-s.real)]


def settling_time(poles: np.ndarray) -> float:
    """2 % settling time [s] of the slowest pole (inf when a pole is not in the left half)."""
    slowest = float(np.max(poles.real))
    return SETTLING_FACTOR / -slowest if slowest < 0 else math.inf


def _pole(s: complex) -> str:
    if abs(s.imag) < 1e-9 * max(1.0, abs(s.real)):
        return f"{s.real:.3g}"
    return f"{s.real:.3g} ± {abs(s.imag):.3g}j"


def poles_line(params: Params, gains: tuple[float, float, float], rate: float) -> str:
    """'closed-loop poles … 1/s; settles (2 %) in ≈ … s' for the gains in force."""
    poles = closed_loop_poles(params, gains, rate)
    shown: list[str] = []
    for s in poles:  # a conjugate pair once
        if s.imag < -1e-9 * max(1.0, abs(s.real)):
            continue
        shown.append(_pole(complex(s)))
    settle = settling_time(poles)
    when = f"≈ {settle:.2g} s" if math.isfinite(settle) else "never (unstable)"
    return (f"closed-loop poles {', '.join(shown)} 1/s; a small disturbance settles (2 %) "
            f"in {when} (linear, without the clamp)")


def tilt_budget(*, caught: float, holdable: float, max_current: float, cutoff: float,
                supervisor_cutoff: float, recoverable: float) -> str:
    """The four tilt figures [rad] as one explained budget (markdown), smallest first."""
    supervisor = (f" (the supervisor's own, fixed for this loop: {supervisor_cutoff:.3g} rad)"
                  if not math.isclose(supervisor_cutoff, cutoff) else
                  " (the supervisor's, fixed for this loop)")
    items = [
        (caught, "the largest reset tilt this controller is known to catch (simulated with "
                 "its gains and clamp, with a margin): Reset and Kick are held within it"),
        (holdable, f"the most tilt {max_current:g} A can hold at all: beyond it gravity "
                   "outweighs the motor, whatever the controller"),
        (cutoff, f"the tilt cut-off, where the loop gives up and cuts the current{supervisor}"),
        (recoverable, "what this wheel could catch with the motor's whole supply voltage and "
                      "the best controller (the Sizing folder): a bound for design, not for "
                      "this controller"),
    ]
    lines = ["**Tilt budget**, smallest first:"]
    lines += [f"{n}. **{value:.3g} rad**: {text}." for n, (value, text)
              in enumerate(sorted(items, key=lambda item: item[0]), start=1)]
    return "  \n".join(lines)
