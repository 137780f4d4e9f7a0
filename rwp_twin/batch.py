"""The closed loop over many scenarios at once: Monte Carlo runs and catching-region maps.

Each scenario has its own plant parameters, sensor settings, noise seed,
initial state, estimator parameters and controller. A compiled loop over the
scenarios runs each one with the very kernels of the single-run loop
(:func:`rwp_twin.loop.control_tick`, :func:`rwp_twin.plant.advance_and_sense`)
and keeps running figures instead of time series, so memory stays O(N):
largest |θ|, the last sample with |θ| above the settling band, the mean wheel
speed over the final window, the RMS current and the largest |θ̇_r|. The scenarios are spread over
the CPU cores (numba ``prange``); each scenario is sequential and its result
does not depend on the number of threads.

Success of a scenario: |θ| stayed within the settling band over the whole
final window (``Tolerances.steady_window``) and the state is finite.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

from rwp_twin.controller import ControllerConfig
from rwp_twin.estimators import ESTIMATE_SIZE, STATE_SIZE
from rwp_twin.loop import control_reset, control_tick, resolve_estimator
from rwp_twin.metrics import Tolerances
from rwp_twin.params import Params
from rwp_twin.plant import advance_and_sense, plant_params
from rwp_twin.plant_kernels import PLANT_STATE_SIZE
from rwp_twin.sensors import ring_fill, ring_oldest, sense, sensor_params


@njit(cache=True)
def run_scenario(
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
    steps: int,
    settle_band: float,
    window_steps: int,
) -> tuple[float, int, float, float, float]:
    """Reset and run one scenario in place.

    Returns (max |θ| [rad], index of the last sample with |θ| > band or −1,
    mean θ̇_r over the last ``window_steps`` samples [rad/s], RMS current [A],
    max |θ̇_r| [rad/s]).
    """
    y_theta, y_wheel = sense(s, x, rng)
    ring_fill(ring, head, y_theta, y_wheel)
    control_reset(kind, est_state, est_params, y_theta, y_wheel, estimate)
    applied = x[4]
    max_theta, last_outside, wheel_sum, square_sum = 0.0, -1, 0.0, 0.0
    max_wheel = 0.0
    for k in range(steps):
        magnitude = abs(x[1])
        if not magnitude <= settle_band:
            last_outside = k
        if magnitude > max_theta or math.isnan(magnitude):
            max_theta = magnitude
        wheel = abs(x[2])
        if wheel > max_wheel or math.isnan(wheel):
            max_wheel = wheel
        if k >= steps - window_steps:
            wheel_sum += x[2]
        y_theta, y_wheel = ring_oldest(ring, head)
        command = control_tick(
            kind, est_state, est_params, ctrl, y_theta, y_wheel, applied, dt, x, estimate
        )
        applied = advance_and_sense(p, s, x, rng, ring, head, command, dt)
        square_sum += applied * applied
    wheel = abs(x[2])
    if wheel > max_wheel or math.isnan(wheel):
        max_wheel = wheel
    wheel_mean = wheel_sum / window_steps
    return max_theta, last_outside, wheel_mean, math.sqrt(square_sum / steps), max_wheel


@njit(cache=True, parallel=True)
def run_scenarios(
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
    steps: int,
    settle_band: float,
    window_steps: int,
    figures: np.ndarray,
) -> None:
    """:func:`run_scenario` for every row i of the (N, ...) arrays; figures[i] = its result."""
    for i in prange(x.shape[0]):
        max_theta, last_outside, wheel_mean, rms, max_wheel = run_scenario(
            p[i],
            s[i],
            x[i],
            rng[i],
            ring[i],
            head[i],
            kind,
            est_state[i],
            est_params[i],
            ctrl[i],
            estimate[i],
            dt,
            steps,
            settle_band,
            window_steps,
        )
        figures[i, 0] = max_theta
        figures[i, 1] = last_outside
        figures[i, 2] = wheel_mean
        figures[i, 3] = rms
        figures[i, 4] = max_wheel


@dataclass(frozen=True)
class BatchResult:
    """Figures of N scenarios (SI units), one entry per scenario."""

    success: np.ndarray
    """|θ| within the settling band over the final window, state finite (bool)."""
    settling_time: np.ndarray
    """First time after which |θ| stayed in the band [s]; NaN if still outside at the end."""
    max_abs_theta: np.ndarray
    """[rad]."""
    steady_wheel_speed: np.ndarray
    """Mean θ̇_r over the final window [rad/s]."""
    rms_current: np.ndarray
    """[A]."""
    max_wheel_speed: np.ndarray
    """Largest |θ̇_r| over the run, final state included [rad/s]."""
    final_state: np.ndarray
    """Plant state (θ_r, θ, θ̇_r, θ̇, I) at the end, shape (N, 5)."""
    final_estimate: np.ndarray
    """[θ̂, θ̇̂, θ̇_r̂, d̂] at the last sample, shape (N, 4)."""
    steps: int
    """Samples per scenario."""

    @property
    def scenario_steps(self) -> int:
        """Total closed-loop samples simulated."""
        return self.steps * len(self.success)


def _broadcast(name: str, value: Any, n: int) -> np.ndarray:
    array = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return array


def _scenario_count(
    params: Params | Sequence[Params], *arrays: Any, list_sizes: Sequence[int] = ()
) -> int:
    sizes = {np.size(a) for a in arrays if np.ndim(a) > 0} | set(list_sizes)
    if not isinstance(params, Params):
        sizes.add(len(params))
    if len(sizes) > 1:
        raise ValueError(f"scenario arrays have different lengths: {sorted(sizes)}")
    return sizes.pop() if sizes else 1


def run_batch(
    params: Params | Sequence[Params],
    *,
    theta0: Any = 0.0,
    theta_dot0: Any = 0.0,
    wheel_speed0: Any = 0.0,
    estimator: Any = "homd-bias",
    controller: ControllerConfig | Sequence[ControllerConfig] | None = None,
    rate: float = 1000.0,
    duration: float = 5.0,
    seed: int = 0,
    tolerances: Tolerances | None = None,
    delay_samples: int = 0,
    noise_seeds: Any = None,
    **plant_options: Any,
) -> BatchResult:
    """Run N closed loops; N is the common length of the per-scenario arguments.

    ``params`` is one parameter set or one per scenario (sensors included);
    ``theta0`` [rad], ``theta_dot0``, ``wheel_speed0`` [rad/s] are scalars or
    length-N arrays. ``estimator`` is a name or an estimator object (then used
    for every scenario), or a length-N list of estimator objects, all of one
    kind; ``controller`` defaults to each parameter set's LQR, or is one
    config or a length-N list. Per-scenario estimators and controllers may be
    designed on other parameters than the plant's (model error).
    Scenario i draws its noise from seed stream i of ``seed``, or, with
    ``noise_seeds`` (N unsigned 64-bit generator states), from state
    ``noise_seeds[i]``: a scenario's result then does not depend on which
    batch it runs in. ``plant_options`` go to :func:`rwp_twin.plant.plant_params`.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be finite and > 0, got {rate!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    lists = [len(v) for v in (estimator, controller) if isinstance(v, list | tuple)]
    n = _scenario_count(params, theta0, theta_dot0, wheel_speed0, list_sizes=lists)
    sets = [params] * n if isinstance(params, Params) else list(params)
    estimators = _per_scenario("estimator", estimator, n)
    controllers = _per_scenario("controller", controller, n)
    dt, steps = 1.0 / rate, max(1, round(duration * rate))
    tol = tolerances or Tolerances()
    window = min(steps, max(1, round(tol.steady_window * rate)))
    arrays = _scenario_arrays(sets, estimators, controllers, dt, delay_samples, plant_options)
    p, s, est_params, ctrl, kind = arrays
    x = np.zeros((n, PLANT_STATE_SIZE))
    x[:, 1] = _broadcast("theta0", theta0, n)
    x[:, 3] = _broadcast("theta_dot0", theta_dot0, n)
    x[:, 2] = _broadcast("wheel_speed0", wheel_speed0, n)
    if noise_seeds is None:
        rng = np.random.SeedSequence(seed).generate_state(n, np.uint64).reshape(n, 1)
    else:
        rng = _noise_states(noise_seeds, n)
    ring = np.zeros((n, delay_samples + 1, 2))
    head = np.zeros((n, 1), dtype=np.int64)
    est_state, estimate = np.zeros((n, STATE_SIZE)), np.zeros((n, ESTIMATE_SIZE))
    figures = np.zeros((n, 5))
    run_scenarios(
        p,
        s,
        x,
        rng,
        ring,
        head,
        kind,
        est_state,
        est_params,
        ctrl,
        estimate,
        dt,
        steps,
        tol.settle_theta,
        window,
        figures,
    )
    last_outside = figures[:, 1].astype(np.int64)
    settling = np.where(last_outside < 0, 0.0, (last_outside + 1) * dt)
    settling[last_outside == steps - 1] = math.nan
    return BatchResult(
        success=(last_outside < steps - window) & np.isfinite(x).all(axis=1),
        settling_time=settling,
        max_abs_theta=figures[:, 0],
        steady_wheel_speed=figures[:, 2],
        rms_current=figures[:, 3],
        max_wheel_speed=figures[:, 4],
        final_state=x,
        final_estimate=estimate,
        steps=steps,
    )


def _per_scenario(name: str, value: Any, n: int) -> list[Any]:
    """``value`` repeated n times, or the length-n list it already is."""
    if isinstance(value, list | tuple):
        if len(value) != n:
            raise ValueError(f"{name}: {len(value)} given for {n} scenarios")
        return list(value)
    return [value] * n


def _noise_states(noise_seeds: Any, n: int) -> np.ndarray:
    states = np.asarray(noise_seeds)
    if states.shape != (n,) or not np.issubdtype(states.dtype, np.integer):
        raise ValueError(f"noise_seeds must be {n} integers, got shape {states.shape}")
    if states.dtype != np.uint64 and (states < 0).any():
        raise ValueError("noise_seeds must not be negative")
    return states.astype(np.uint64).reshape(n, 1)


def _scenario_arrays(
    sets: list[Params],
    estimators: list[Any],
    controllers: list[ControllerConfig | None],
    dt: float,
    delay_samples: int,
    plant_options: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Per-scenario parameter rows; each distinct (parameters, estimator, controller) once."""
    if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    designed: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = {}
    keys = []
    for params, estimator, controller in zip(sets, estimators, controllers, strict=True):
        key = (id(params), id(estimator), id(controller))
        keys.append(key)
        if key in designed:
            continue
        est = resolve_estimator(estimator, params, dt)
        ctrl = controller or ControllerConfig.from_params(params, dt=dt)
        sensors = params.sensors
        designed[key] = (
            plant_params(params, **plant_options),
            sensor_params(
                sensors.pendulum_bias, sensors.noise_std, sensors.pendulum_cpr, sensors.wheel_cpr
            ),
            np.asarray(est.params_array(), dtype=np.float64),
            np.asarray(ctrl.as_array(), dtype=np.float64),
            int(est.kind),
        )
    kinds = {row[4] for row in designed.values()}
    if len(kinds) > 1:
        raise ValueError("every scenario of a batch must use the same estimator kind")
    rows = [designed[key] for key in keys]
    p, s, est_params, ctrl = (np.stack([row[i] for row in rows]) for i in range(4))
    return p, s, est_params, ctrl, kinds.pop()


@dataclass(frozen=True)
class CatchingRegion:
    """Success over a grid of initial conditions (θ0, θ̇0), wheel at rest."""

    theta0: np.ndarray
    """Grid of initial angles [rad] (columns)."""
    theta_dot0: np.ndarray
    """Grid of initial angular velocities [rad/s] (rows)."""
    success: np.ndarray
    """Shape (len(theta_dot0), len(theta0)): the loop caught the pendulum."""
    settling_time: np.ndarray
    """Same shape [s]; NaN where not settled."""


def catching_region(
    params: Params,
    theta0: Sequence[float] | np.ndarray,
    theta_dot0: Sequence[float] | np.ndarray,
    **options: Any,
) -> CatchingRegion:
    """Map which initial (θ0, θ̇0) the closed loop catches; ``options`` as :func:`run_batch`."""
    theta0 = np.asarray(theta0, dtype=np.float64)
    theta_dot0 = np.asarray(theta_dot0, dtype=np.float64)
    grid_theta, grid_theta_dot = np.meshgrid(theta0, theta_dot0)
    result = run_batch(
        params, theta0=grid_theta.ravel(), theta_dot0=grid_theta_dot.ravel(), **options
    )
    shape = grid_theta.shape
    return CatchingRegion(
        theta0=theta0,
        theta_dot0=theta_dot0,
        success=result.success.reshape(shape),
        settling_time=result.settling_time.reshape(shape),
    )
