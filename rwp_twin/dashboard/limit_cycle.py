"""Does the twin settle, or sit in a limit cycle, and why: the check after *Use for the twin*.

An identified plant comes with Coulomb friction in the wheel's bearing. Against a linear
controller that friction makes a limit cycle: to hold the pendulum the wheel's speed
must pass through zero, where the friction torque flips sign; the LQR answers only once
θ has moved, overshoots, and the motion repeats (the identified rig: 8 mrad peak to peak
in θ and about 3 rad/s in the wheel at ~0.8 Hz; without the Coulomb term it is gone).
A twin that predicts this is right to show it; this module says so before the user
wonders, with the cause measured and the cures that exist:

- the same twin simulated with and without the bearing's Coulomb term (the cause: if
  the cycle goes with the term, the friction against the linear law makes it);
- a controller designed for the identified plant with a heavier weight on the wheel's
  speed (Q3 × 10 and × 100, and R / 10): the cycle's size with each, and which is best;
- friction compensation in the current law (I += f_r(θ̇_r̂)/k, the model's bearing law at
  the estimated wheel speed: the Controller folder's "friction compensation", `simulate
  --friction-compensation`): the twin run with it, and the cycle's size.

The bearing's Coulomb torque of the plant options is put into the model too
(:func:`rwp_twin.plant.simulated.with_coulomb`), so the estimators' model part knows it (as
``simulate --coulomb-wheel`` does).

Each run is the project's own closed loop (:func:`rwp_twin.sim.runner.simulate`: the
estimator, the sampled controller and the plant with its friction and lag) for
:data:`DURATION` seconds from a small tilt, measured over the last :data:`TAIL` seconds.
It runs in the dashboard's worker process (:mod:`rwp_twin.dashboard.worker`), never
beside the serve process's E-STOP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.params import Params

DURATION = 20.0
"""Simulated time of each run [s] (the issue's `simulate --duration 20`)."""
TAIL = 10.0
"""The last seconds measured [s]: the start-up transient is over by then."""
THETA0 = 0.02
"""Start tilt [rad]."""
CYCLE_THETA = 0.002
"""θ peak to peak [rad] above which the tail counts as a limit cycle (2 mrad: several
encoder counts of the rig's 10000 counts/rev, well above the estimator's noise)."""
RETUNES = (("Q3 × 10", (1.0, 1.0, 10.0), 1.0), ("Q3 × 100", (1.0, 1.0, 100.0), 1.0),
           ("R / 10", (1.0, 1.0, 1.0), 0.1))
"""Controllers tried on the identified plant: (label, factors on Q's diagonal, factor on R)."""


@dataclass(frozen=True)
class Cycle:
    """The tail of one run."""

    theta_pp: float
    """θ peak to peak [rad]."""
    wheel_pp: float
    """θ̇_r peak to peak [rad/s]."""
    frequency: float
    """Main frequency of θ [Hz] (NaN when it does not oscillate)."""

    @property
    def cycling(self) -> bool:
        """Whether the tail is a limit cycle (or the pendulum fell: NaN/inf counts)."""
        return not self.theta_pp < CYCLE_THETA


@dataclass(frozen=True)
class Retune:
    """One controller designed for the identified plant."""

    label: str
    Q: tuple[float, float, float]
    R: float
    cycle: Cycle | None
    """None: the design was refused (its reason in ``error``)."""
    error: str = ""


@dataclass(frozen=True)
class Verdict:
    """What the twin does, with and without the bearing's Coulomb term, and the cures."""

    coulomb_wheel: float
    """The bearing's Coulomb torque [N·m]."""
    torque_constant: float
    """k_t [N·m/A], for the compensation current."""
    twin: Cycle
    without_coulomb: Cycle
    retunes: tuple[Retune, ...]
    compensated: Cycle | None = None
    """The twin with friction compensation in the current law (None: not tried)."""

    @property
    def best(self) -> Retune | None:
        """The retune with the smallest cycle, if it is smaller than the twin's."""
        done = [r for r in self.retunes if r.cycle is not None and math.isfinite(r.cycle.theta_pp)]
        if not done:
            return None
        best = min(done, key=lambda r: r.cycle.theta_pp)  # type: ignore[union-attr]
        assert best.cycle is not None
        return best if best.cycle.theta_pp < self.twin.theta_pp else None

    def markdown(self) -> str:
        """The statement shown in the Identify folder."""
        twin, bare = self.twin, self.without_coulomb
        if not twin.cycling:
            return (f"**The twin settles**: θ varies by {_mrad(twin.theta_pp)} peak to peak "
                    f"after {DURATION - TAIL:g} s (a limit cycle would be ≥ "
                    f"{_mrad(CYCLE_THETA)}).")
        lines = [f"**The twin sits in a limit cycle**: θ {_mrad(twin.theta_pp)} and the wheel "
                 f"{twin.wheel_pp:.2g} rad/s peak to peak{_at(twin)}."]
        if self.coulomb_wheel > 0 and not bare.cycling:
            lines.append(
                f"Why: the identified Coulomb friction in the wheel's bearing "
                f"({self.coulomb_wheel:.3g} N·m) against a linear controller. To hold the "
                "pendulum the wheel's speed passes through zero, where the friction torque "
                "flips sign; the controller answers only once θ has moved, and the motion "
                f"repeats. The same twin without the Coulomb term settles "
                f"({_mrad(bare.theta_pp)} peak to peak): the prediction is the friction's, "
                "and the real rig with this controller would do it too.")
        elif self.coulomb_wheel > 0:
            lines.append(f"Without the bearing's Coulomb term it still cycles "
                         f"({_mrad(bare.theta_pp)}): the friction is not the only cause.")
        compensation = self.coulomb_wheel / self.torque_constant if self.torque_constant else 0
        cured = self.compensated
        outcome = "" if cured is None else (
            f": with it the twin {'settles' if not cured.cycling else 'still cycles'}, "
            f"θ {_mrad(cured.theta_pp)}{_at(cured)}")
        lines.append(
            f"Cures: friction compensation in the current law (I += f_r(θ̇r)/k_t, about "
            f"{compensation:.3g} A·sign θ̇r; the Controller folder's \"friction compensation\")"
            f"{outcome}.")
        best = self.best
        for retune in self.retunes:
            if retune.cycle is None:
                lines.append(f"- {retune.label}: refused ({retune.error})")
                continue
            mark = " ← smallest" if retune is best else ""
            state = "settles" if not retune.cycle.cycling else "still cycles"
            lines.append(f"- a controller designed for the identified plant with "
                         f"{retune.label} (Q = {_vec(retune.Q)}, R = {retune.R:g}): {state}, "
                         f"θ {_mrad(retune.cycle.theta_pp)}{_at(retune.cycle)}{mark}")
        if best is None or best.cycle is None or best.cycle.cycling:
            lines.append("**A limit cycle remains** with every controller tried here: "
                         "only friction compensation would remove it.")
        else:
            lines.append(f"Set Q and R in the Controller folder to {best.label}'s to remove it.")
        return "  \n".join(lines)


def _mrad(value: float) -> str:
    return f"{1e3 * value:.2g} mrad" if math.isfinite(value) else "a fall"


def _vec(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def _at(cycle: Cycle) -> str:
    return f" at {cycle.frequency:.2g} Hz" if math.isfinite(cycle.frequency) else ""


def measure(t: np.ndarray, theta: np.ndarray, wheel_speed: np.ndarray,
            tail: float = TAIL) -> Cycle:
    """Peak to peak of θ [rad] and θ̇_r [rad/s] over the last ``tail`` seconds, and θ's
    main frequency [Hz] (from its mean-crossings; NaN with fewer than two)."""
    keep = t >= t[-1] - tail
    th, w, tt = theta[keep], wheel_speed[keep], t[keep]
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(w))):
        return Cycle(math.inf, math.inf, math.nan)
    centred = th - th.mean()
    ups = np.flatnonzero((centred[:-1] < 0) & (centred[1:] >= 0))
    frequency = (len(ups) - 1) / (tt[ups[-1]] - tt[ups[0]]) if len(ups) >= 3 else math.nan
    return Cycle(float(np.ptp(th)), float(np.ptp(w)), float(frequency))


def _run(params: Params, tunables: Any, rate: float, plant_options: dict[str, float]) -> Cycle:
    from rwp_twin.plant.simulated import with_coulomb
    from rwp_twin.runtime.tunables import prepare
    from rwp_twin.sim.runner import simulate

    params = with_coulomb(params, float(plant_options.get("coulomb_pendulum", 0.0)),
                          float(plant_options.get("coulomb_wheel", 0.0)))
    prepared = prepare(tunables, params, 1.0 / rate)
    run = simulate(prepared.params, estimator=tunables.estimator,
                   controller=prepared.controller, rate=rate, duration=DURATION,
                   theta0=THETA0, **plant_options)
    return measure(run.t, run.state[:, 1], run.state[:, 2])


def analyse(params: Params, tunables: Any, rate: float,
            plant_options: dict[str, float]) -> Verdict:
    """The twin's verdict (seconds of compiled simulation: call it in a worker)."""
    from rwp_twin.errors import UserError

    twin = _run(params, tunables, rate, plant_options)
    bare_options = {**plant_options, "coulomb_wheel": 0.0}
    bare = _run(params, tunables, rate, bare_options)
    retunes: list[Retune] = []
    compensated = None
    if twin.cycling:
        compensated = _run(params, tunables.replace(friction_compensation=True), rate,
                           plant_options)
        q0, r0 = tuple(tunables.Q), float(tunables.R)
        for label, factors, r_factor in RETUNES:
            q = tuple(float(a * b) for a, b in zip(q0, factors, strict=True))
            r = r0 * r_factor
            try:
                cycle = _run(params, tunables.replace(Q=q, R=r, K=None), rate, plant_options)
            except (UserError, ValueError) as exc:
                retunes.append(Retune(label, q, r, None, str(exc)))  # type: ignore[arg-type]
                continue
            retunes.append(Retune(label, q, r, cycle))  # type: ignore[arg-type]
    return Verdict(float(plant_options.get("coulomb_wheel", 0.0)),
                   float(params.motor.torque_constant), twin, bare, tuple(retunes),
                   compensated)
