"""Headless closed loop: plant, sensors, estimator and controller fused into one kernel.

:func:`run_steps` runs N samples of exactly what a real-time loop does per tick
(read the encoders, :func:`rwp_twin.loop.control_tick`, hold the command over
the sample) without leaving compiled code, and records every sample.
:class:`ClosedLoop` binds a :class:`~rwp_twin.plant.SimulatedPlant` and a
:class:`~rwp_twin.loop.ControlStep`; it runs on their own arrays, so a run can
be continued tick by tick (or the other way round).

Sample k covers [t_k, t_k + dt): the recorded state is the plant at t_k, the
measurement the (possibly delayed) reading available at t_k, the estimate and
command those computed at t_k, and ``current`` the mean current that then
flowed until t_k + dt.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from rwp_twin.loop import ControlStep, control_tick
from rwp_twin.plant import SimulatedPlant, advance_and_sense
from rwp_twin.plant_kernels import plant_kick
from rwp_twin.sensors import S_BIAS, ring_oldest


@njit(cache=True)
def run_steps(
    p: np.ndarray,
    s: np.ndarray,
    x: np.ndarray,
    rng: np.ndarray,
    ring: np.ndarray,
    head: np.ndarray,
    kind: int,
    est_state: np.ndarray,
    est_params: np.ndarray,
    ctrl: np.ndarray,
    estimate: np.ndarray,
    dt: float,
    applied: float,
    kick_steps: np.ndarray,
    kick_impulses: np.ndarray,
    rec_state: np.ndarray,
    rec_measurement: np.ndarray,
    rec_estimate: np.ndarray,
    rec_command: np.ndarray,
    rec_current: np.ndarray,
) -> float:
    """Run ``len(rec_command)`` samples in place; returns the last sample's mean current [A].

    ``kick_steps`` (sorted int64) and ``kick_impulses`` [N·m·s] schedule kicks
    at the start of those samples. Every ``rec_*`` array has one row per sample.
    """
    next_kick = 0
    for k in range(rec_command.shape[0]):
        while next_kick < kick_steps.shape[0] and kick_steps[next_kick] == k:
            plant_kick(p, x, kick_impulses[next_kick])
            next_kick += 1
        rec_state[k, :] = x
        y_theta, y_wheel = ring_oldest(ring, head)
        rec_measurement[k, 0] = y_theta
        rec_measurement[k, 1] = y_wheel
        command = control_tick(
            kind, est_state, est_params, ctrl, y_theta, y_wheel, applied, dt, x, estimate
        )
        rec_estimate[k, :] = estimate
        rec_command[k] = command
        applied = advance_and_sense(p, s, x, rng, ring, head, command, dt)
        rec_current[k] = applied
    return applied


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of a closed-loop run (SI units; one row per sample)."""

    t: np.ndarray
    """Sample times [s]."""
    state: np.ndarray
    """Plant state (θ_r, θ, θ̇_r, θ̇, I) at each sample, shape (n, 5)."""
    measurement: np.ndarray
    """Readings (y_θ, y_θr) [rad] the loop used, shape (n, 2)."""
    estimate: np.ndarray
    """[θ̂, θ̇̂, θ̇_r̂, d̂], shape (n, 4); d̂ NaN when not estimated."""
    command: np.ndarray
    """Current command of the controller [A] (before the driver's limit)."""
    current: np.ndarray
    """Mean current that flowed over each sample [A]."""
    bias: float
    """The true pendulum encoder bias δ [rad] during the run."""
    estimator_kind: int
    """Kind of the estimator (``rwp_twin.estimators`` KIND_*)."""

    @property
    def theta(self) -> np.ndarray:
        """θ [rad]."""
        return self.state[:, 1]

    @property
    def theta_dot(self) -> np.ndarray:
        """θ̇ [rad/s]."""
        return self.state[:, 3]

    @property
    def wheel_speed(self) -> np.ndarray:
        """θ̇_r [rad/s], relative to the pendulum."""
        return self.state[:, 2]

    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else math.nan


class ClosedLoop:
    """A :class:`SimulatedPlant` under a :class:`ControlStep`, run headless."""

    def __init__(self, plant: SimulatedPlant, step: ControlStep) -> None:
        self.plant = plant
        self.step = step

    def reset(self, **initial: float) -> None:
        """Reset the plant (keywords of :meth:`SimulatedPlant.reset`), then the estimator."""
        self.plant.reset(**initial)
        self.step.reset(*self.plant.measure())

    def tick(self) -> float:
        """One sample through the Python-level API (what a real-time loop does); the command."""
        y_theta, y_wheel = self.plant.measure()
        command = self.step.tick(y_theta, y_wheel, self.plant.applied_current, self.plant.state)
        self.plant.advance(command, self.step.dt)
        return command

    def run(self, steps: int, kicks: Sequence[tuple[float, float]] = ()) -> Trajectory:
        """Run ``steps`` samples in one compiled call; ``kicks`` are (time [s], impulse [N·m·s]).

        A kick's time is rounded to the nearest sample after the current time.
        """
        if isinstance(steps, bool) or int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a whole number >= 1, got {steps!r}")
        steps, dt, plant, step = int(steps), self.step.dt, self.plant, self.step
        kick_steps, kick_impulses = _kick_schedule(kicks, plant.time, dt, steps)
        rec = _records(steps)
        start = plant.time
        plant.applied_current = run_steps(
            plant.plant_params,
            plant.sensor_params,
            plant.state,
            plant.rng_state,
            plant.ring,
            plant.ring_head,
            step.kind,
            step.est_state,
            step.est_params,
            step.ctrl,
            step.estimate,
            dt,
            plant.applied_current,
            kick_steps,
            kick_impulses,
            *rec,
        )
        plant.time = start + steps * dt
        step._last_reading = tuple(plant.measure())
        return Trajectory(
            t=start + dt * np.arange(steps),
            state=rec[0],
            measurement=rec[1],
            estimate=rec[2],
            command=rec[3],
            current=rec[4],
            bias=float(plant.sensor_params[S_BIAS]),
            estimator_kind=step.kind,
        )


def _records(steps: int) -> tuple[np.ndarray, ...]:
    return (
        np.empty((steps, 5)),
        np.empty((steps, 2)),
        np.empty((steps, 4)),
        np.empty(steps),
        np.empty(steps),
    )


def _kick_schedule(
    kicks: Sequence[tuple[float, float]], start: float, dt: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted (sample index, impulse) arrays; a kick outside the run is an error."""
    rows = []
    for time, impulse in kicks:
        if not (math.isfinite(time) and math.isfinite(impulse)):
            raise ValueError(f"kick ({time!r}, {impulse!r}) must be finite")
        index = round((time - start) / dt)
        if not 0 <= index < steps:
            end = start + steps * dt
            raise ValueError(f"kick at t = {time!r} s is outside the run [{start}, {end})")
        rows.append((index, impulse))
    rows.sort()
    return (
        np.array([r[0] for r in rows], dtype=np.int64),
        np.array([r[1] for r in rows], dtype=np.float64),
    )


def simulate(
    params: Any,
    *,
    estimator: Any = "homd-bias",
    controller: Any = None,
    rate: float = 1000.0,
    duration: float = 10.0,
    theta0: float = 0.0,
    theta_dot0: float = 0.0,
    wheel_speed0: float = 0.0,
    kicks: Sequence[tuple[float, float]] = (),
    **plant_options: Any,
) -> Trajectory:
    """One closed-loop run of ``duration`` seconds at ``rate`` Hz from the given initial state.

    ``params`` supplies the plant, the sensors (bias, noise, counts) and the
    default LQR; ``plant_options`` go to :class:`SimulatedPlant` (``rng_seed``,
    ``current_lag``, ``coulomb_pendulum``, ``delay_samples``, ...).
    """
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be finite and > 0, got {rate!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    dt = 1.0 / rate
    plant = SimulatedPlant(params, **plant_options)
    loop = ClosedLoop(plant, ControlStep(params, estimator, controller, dt))
    loop.reset(theta0=theta0, theta_dot0=theta_dot0, wheel_speed0=wheel_speed0)
    return loop.run(max(1, round(duration * rate)), kicks)
