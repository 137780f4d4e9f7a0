"""The closed loop over many scenarios at once: Monte Carlo runs and catching-region maps.

Each scenario has its own plant parameters, sensor settings, noise seed,
initial state, estimator parameters and controller. A compiled loop over the
scenarios runs each one with the very kernels of the single-run loop
(:func:`rwp_twin.control.step.control_tick`, :func:`rwp_twin.plant.simulated.advance_and_sense`)
and keeps running figures instead of time series, so memory stays O(N):
largest |θ|, the last sample with |θ| above the settling band, the mean wheel
speed over the final window, the RMS current and the largest |θ̇_r|. The
scenarios are spread over
the CPU cores (numba ``prange``); each scenario is sequential and its result
does not depend on the number of threads.

Success of a scenario: |θ| stayed within the settling band over the whole
final window (``Tolerances.steady_window``) and the state is finite.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange

from rwp_twin.control.layout import CS_BALANCE_START, CS_MODE
from rwp_twin.control.lqr import CONTROLLER_STATE_SIZE, ControllerBlock, ControllerConfig
from rwp_twin.control.modes import wrapped
from rwp_twin.control.pendulum_sensor import (
    SensorBlock,
    pendulum_angle,
    sensor_block,
    sensor_restart,
    sensor_sample,
)
from rwp_twin.control.step import (
    EstimatorLike,
    Sample,
    control_reset,
    control_tick,
    resolve_estimator,
)
from rwp_twin.estimators import ESTIMATE_SIZE, STATE_SIZE, EstimatorBlock
from rwp_twin.params import Params
from rwp_twin.plant.kernels import PLANT_STATE_SIZE, X_CURRENT, X_THETA, X_WHEEL_SPEED
from rwp_twin.plant.noise import uniform_open
from rwp_twin.plant.sensors import new_delay_ring, sensor_params
from rwp_twin.plant.simulated import (
    PlantBlock,
    advance_and_sense,
    plant_params,
    read_sensors,
    restart_sensors,
)
from rwp_twin.sim.metrics import Tolerances
from rwp_twin.sim.stop_rule import LOST, UNDECIDED, needs_proof, stop_verdict

F_MAX_THETA, F_SETTLED_AT, F_WHEEL_MEAN, F_RMS_CURRENT, F_LAST_OUTSIDE, F_MAX_WHEEL = range(6)
"""Columns of the per-scenario figures: max |θ| [rad], time after the last sample with
|θ| above the band [s] (0: never above), mean θ̇_r over the final window [rad/s], RMS
current [A], index of that last sample (−1: none), max |θ̇_r| over the run, final state
included [rad/s]. The band is judged on θ wrapped into (−π, π] (a pendulum swung up
over the top and balanced is upright); max |θ| is of θ as it is."""
F_VERDICT, F_STEPS_RUN = 6, 7
"""With a stop rule: its verdict (:mod:`rwp_twin.sim.stop_rule` CAUGHT, LOST or UNDECIDED)
and the samples simulated before it (all of them when undecided)."""
F_BALANCE_START, F_MODE = 8, 9
"""The controller's balance start (its own clock, from the reset; NaN: never) [s], and its
mode at the end (MODE_*)."""
FIGURE_SIZE = 10


class Scenarios(NamedTuple):
    """Every array of N scenarios, one row (leading axis) per scenario."""

    plant: PlantBlock
    """The plants' arrays, each with a leading scenario axis."""
    est_state: np.ndarray
    """Estimator states, (N, STATE_SIZE)."""
    est_params: np.ndarray
    """Estimator parameters, (N, PARAM_SIZE)."""
    ctrl_params: np.ndarray
    """Controller parameters, (N, CONTROLLER_SIZE)."""
    ctrl_state: np.ndarray
    """Controller states, (N, CONTROLLER_STATE_SIZE)."""
    estimate: np.ndarray
    """Last estimates, (N, ESTIMATE_SIZE)."""
    timing_rng: np.ndarray
    """Generator state of each scenario's sample-time jitter, (N, 1) uint64."""
    sensor: SensorBlock
    """The pendulum sensors' arrays, each with a leading scenario axis (the encoder: rows
    of length 0)."""


class Schedule(NamedTuple):
    """What every scenario of a batch shares: its sampling and its figures' windows."""

    kind: int
    """Estimator kind (KIND_*)."""
    dt: float
    """Nominal sample period [s]."""
    jitter: float
    """Sample spacing dt·(1 + jitter·u), u uniform in [−1, 1]; 0: even."""
    steps: int
    """Samples per scenario."""
    settle_band: float
    """|θ| band of settling [rad]."""
    window_steps: int
    """Samples of the final window."""


(C_APPLIED, C_LAST_TIME, C_MAX_THETA, C_LAST_OUTSIDE, C_SETTLED_AT, C_WHEEL_SUM, C_SQUARE_SUM,
 C_MAX_WHEEL, C_VERDICT, C_DWELL, C_RAN, C_NEXT) = range(12)  # fmt: skip
"""Columns of a scenario's carry: what its loop holds from one chunk of samples to the next
(the current applied, the last sample time, the running figures, the stop rule's verdict
and dwell, the samples run and the next sample's index). Whole numbers are held exactly
(all are below 2⁵³)."""
CARRY_SIZE = 12


@njit(cache=True)
def start_scenario(
    plant: PlantBlock, est: EstimatorBlock, ctrl: ControllerBlock, estimate: np.ndarray,
    schedule: Schedule, carry: np.ndarray, sensor: SensorBlock,
) -> None:
    """Reset one scenario (sensors, estimator, controller) and its carry, before sample 0."""
    restart_sensors(plant)
    y_encoder, y_wheel, last_time = read_sensors(plant)
    y_theta = sensor_restart(sensor, plant, y_encoder)
    control_reset(est, ctrl, y_theta, y_wheel, estimate)
    carry[:] = 0.0
    carry[C_APPLIED] = plant.state[X_CURRENT]
    carry[C_LAST_TIME] = last_time
    carry[C_LAST_OUTSIDE] = -1.0
    carry[C_VERDICT] = UNDECIDED
    carry[C_RAN] = schedule.steps


@njit(cache=True)
def advance_scenario(
    plant: PlantBlock,
    est: EstimatorBlock,
    ctrl: ControllerBlock,
    estimate: np.ndarray,
    timing_rng: np.ndarray,
    schedule: Schedule,
    carry: np.ndarray,
    stop_rule: np.ndarray,
    until: int,
    sensor: SensorBlock,
) -> None:
    """Run one started scenario from its next sample up to (not including) sample ``until``,
    or to the end or its stop rule's verdict; the carry holds where it got to.

    A non-empty ``stop_rule`` (:func:`rwp_twin.sim.stop_rule.design_stop_rule`) ends the
    scenario at the first sample whose outcome it proves; the running figures then cover
    the samples simulated so far. Run in one call or in many, the result is the same to
    the last bit: every value the loop keeps between samples is in ``carry`` or the blocks.
    """
    steps, window = schedule.steps, schedule.window_steps
    first = int(carry[C_NEXT])
    last = min(until, steps)
    if first >= last or carry[C_VERDICT] != UNDECIDED:
        return
    x = plant.state
    applied, last_time = carry[C_APPLIED], carry[C_LAST_TIME]
    max_theta, last_outside = carry[C_MAX_THETA], int(carry[C_LAST_OUTSIDE])
    settled_at, wheel_sum, square_sum = carry[C_SETTLED_AT], carry[C_WHEEL_SUM], carry[C_SQUARE_SUM]
    max_wheel, dwell = carry[C_MAX_WHEEL], int(carry[C_DWELL])
    stopping = stop_rule.shape[0] > 0
    verdict, ran = UNDECIDED, steps
    k = first
    while k < last:
        magnitude = abs(x[X_THETA])
        if not abs(wrapped(x[X_THETA])) <= schedule.settle_band:
            last_outside = k
            settled_at = math.nan
        elif math.isnan(settled_at):
            settled_at = plant.clock[0]
        if magnitude > max_theta or math.isnan(magnitude):
            max_theta = magnitude
        wheel = abs(x[X_WHEEL_SPEED])
        if wheel > max_wheel or math.isnan(wheel):
            max_wheel = wheel
        if k >= steps - window:
            wheel_sum += x[X_WHEEL_SPEED]
        y_encoder, y_wheel, taken = read_sensors(plant)
        since = taken - last_time
        if since > 0.0:
            last_time = taken
        y_theta = pendulum_angle(sensor, y_encoder, applied, since)
        sample = Sample(y_theta, y_wheel, applied, since)
        command = control_tick(est, ctrl, sample, x, estimate)
        if stopping:
            verdict, dwell = stop_verdict(stop_rule, x, estimate, dwell, k)
            if verdict != UNDECIDED:
                ran = k
                break
        interval = schedule.dt
        if schedule.jitter > 0.0:
            interval *= 1.0 + schedule.jitter * (2.0 * uniform_open(timing_rng) - 1.0)
        applied = advance_and_sense(plant, command, interval)
        sensor_sample(sensor, plant)
        square_sum += applied * applied
        k += 1
    carry[C_APPLIED], carry[C_LAST_TIME] = applied, last_time
    carry[C_MAX_THETA], carry[C_LAST_OUTSIDE] = max_theta, last_outside
    carry[C_SETTLED_AT], carry[C_WHEEL_SUM], carry[C_SQUARE_SUM] = settled_at, wheel_sum, square_sum
    carry[C_MAX_WHEEL], carry[C_DWELL] = max_wheel, dwell
    carry[C_VERDICT], carry[C_RAN], carry[C_NEXT] = verdict, ran, k


@njit(cache=True)
def finish_scenario(
    plant: PlantBlock, ctrl: ControllerBlock, schedule: Schedule, carry: np.ndarray,
    figures: np.ndarray,
) -> None:
    """A scenario's figures (F_* columns) from its carry, once it has run."""
    x = plant.state
    ran = int(carry[C_RAN])
    max_wheel = carry[C_MAX_WHEEL]
    figures[F_MAX_THETA] = carry[C_MAX_THETA]
    figures[F_SETTLED_AT] = carry[C_SETTLED_AT]
    figures[F_WHEEL_MEAN] = carry[C_WHEEL_SUM] / schedule.window_steps
    figures[F_RMS_CURRENT] = math.sqrt(carry[C_SQUARE_SUM] / max(ran, 1))
    figures[F_VERDICT] = carry[C_VERDICT]
    figures[F_STEPS_RUN] = ran
    figures[F_LAST_OUTSIDE] = carry[C_LAST_OUTSIDE]
    wheel = abs(x[X_WHEEL_SPEED])
    figures[F_MAX_WHEEL] = wheel if wheel > max_wheel or math.isnan(wheel) else max_wheel
    figures[F_BALANCE_START] = ctrl.state[CS_BALANCE_START]
    figures[F_MODE] = ctrl.state[CS_MODE]


PHASE_START, PHASE_ADVANCE, PHASE_FINISH = range(3)
"""What one call of :func:`run_scenarios` does to every scenario."""


# nogil: a dashboard computing a map in a worker thread keeps its other threads running.
@njit(cache=True, parallel=True, nogil=True)
def run_scenarios(
    batch: Scenarios, schedule: Schedule, figures: np.ndarray, stop_rule: np.ndarray,
    carry: np.ndarray, phase: int, until: int, low: int, high: int,
) -> None:
    """For every row i of ``batch`` from ``low`` to ``high`` (excluded): start it (``phase``
    PHASE_START), run it up to sample ``until`` (PHASE_ADVANCE), or write its figures[i]
    (PHASE_FINISH)."""
    # numba's parallel loop takes arrays and scalars, not tuples of them: unpack
    # here and build each scenario's bundles inside the loop.
    p, s, x, rng, ring, head, clock = batch.plant
    est_state, est_params, ctrl_params, ctrl_state = (
        batch.est_state, batch.est_params, batch.ctrl_params, batch.ctrl_state
    )
    estimate, timing_rng = batch.estimate, batch.timing_rng
    accel, hold, observer, observer_state, observed = batch.sensor
    kind, dt, jitter = schedule.kind, schedule.dt, schedule.jitter
    steps, band, window = schedule.steps, schedule.settle_band, schedule.window_steps
    for j in prange(high - low):
        i = low + j
        plant = PlantBlock(p[i], s[i], x[i], rng[i], ring[i], head[i], clock[i])
        est = EstimatorBlock(kind, est_state[i], est_params[i])
        ctrl = ControllerBlock(ctrl_params[i], ctrl_state[i])
        sched = Schedule(kind, dt, jitter, steps, band, window)
        sensor = SensorBlock(accel[i], hold[i], observer[i], observer_state[i], observed[i])
        if phase == PHASE_START:
            start_scenario(plant, est, ctrl, estimate[i], sched, carry[i], sensor)
        elif phase == PHASE_ADVANCE:
            advance_scenario(plant, est, ctrl, estimate[i], timing_rng[i], sched, carry[i],
                             stop_rule, until, sensor)
        else:
            finish_scenario(plant, ctrl, sched, carry[i], figures[i])


CHUNK_SECONDS = 0.2
"""Wall time one compiled call of a batch aims at [s]: between calls the interpreter runs,
so Ctrl-C (SIGINT) stops a batch within about this, and progress can be reported."""
BLOCK_ROWS = 4096
"""Scenarios run together, from start to end, before the next ones start: their states
(a few hundred bytes each) stay in the caches over the block's many calls."""
FIRST_CHUNK_SAMPLES = 20_000
"""Closed-loop samples of a block's first call, before its speed is known (≈ 5 ms at the
≈ 4·10⁶ samples/s of two loaded cores)."""

Progress = Callable[[float], None]
"""Called between chunks with the fraction of the batch's samples done (0…1)."""


def _run_in_chunks(
    batch: Scenarios, schedule: Schedule, figures: np.ndarray, rule: np.ndarray,
    progress: Progress | None, chunk_seconds: float,
) -> None:
    """Start, advance and finish every scenario, BLOCK_ROWS at a time, the advance in calls
    sized to take about ``chunk_seconds`` each (measured as it goes); ``progress`` after
    each call."""
    n, steps = batch.est_state.shape[0], schedule.steps
    carry = np.zeros((n, CARRY_SIZE))
    for low in range(0, n, BLOCK_ROWS):
        high = min(n, low + BLOCK_ROWS)
        run_scenarios(batch, schedule, figures, rule, carry, PHASE_START, 0, low, high)
        done, chunk = 0, max(1, FIRST_CHUNK_SAMPLES // (high - low))
        while done < steps:
            until = min(steps, done + chunk)
            began = time.perf_counter()
            run_scenarios(batch, schedule, figures, rule, carry, PHASE_ADVANCE, until, low, high)
            took = time.perf_counter() - began
            # Aim the next call at chunk_seconds, growing at most 4× a call (the scenarios a
            # stop rule decided cost nothing, so the speed changes as the block goes).
            scale = 4.0 if took <= 0.0 else min(4.0, chunk_seconds / took)
            chunk = max(1, int((until - done) * scale))
            done = until
            if progress is not None:
                progress((low + (high - low) * done / steps) / n)
            if (carry[low:high, C_VERDICT] != UNDECIDED).all():
                break  # every scenario of the block decided: the rest of its calls do nothing
        run_scenarios(batch, schedule, figures, rule, carry, PHASE_FINISH, steps, low, high)
        if progress is not None:
            progress(high / n)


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
    balance_start: np.ndarray
    """When the controller last entered balance, on its clock from the reset [s] (NaN:
    never; 0 when it started in balance)."""
    final_mode: np.ndarray
    """The controller's mode at the end (``rwp_twin.control.layout`` MODE_*, int)."""
    steps: int
    """Samples per scenario."""
    verdict: np.ndarray
    """Per scenario, the stop rule's CAUGHT (1), LOST (−1) or UNDECIDED (0; always 0
    without a stop rule). A stopped scenario's figures cover the samples it ran."""
    steps_run: np.ndarray
    """Samples each scenario simulated (``steps`` unless a stop rule ended it)."""

    @property
    def scenario_steps(self) -> int:
        """Total closed-loop samples simulated."""
        return int(self.steps_run.sum())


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
    estimator: str | EstimatorLike | Sequence[EstimatorLike] = "homd-bias",
    controller: ControllerConfig | Sequence[ControllerConfig] | None = None,
    rate: float = 1000.0,
    duration: float = 5.0,
    seed: int = 0,
    tolerances: Tolerances | None = None,
    delay_samples: int = 0,
    jitter: float = 0.0,
    noise_seeds: Any = None,
    stop_rule: np.ndarray | None = None,
    progress: Progress | None = None,
    chunk_seconds: float = CHUNK_SECONDS,
    pendulum_sensor: str = "encoder",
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
    batch it runs in (its timing stream, for ``jitter``, likewise). ``jitter``
    spaces each scenario's samples unevenly, dt·(1 + jitter·u) with u uniform
    in [−1, 1] from a timing stream of its own; the estimators integrate the
    actual spacing. ``plant_options`` go to :func:`rwp_twin.plant.simulated.plant_params`.
    ``stop_rule`` (:func:`rwp_twin.sim.stop_rule.design_stop_rule`'s vector) stops each
    scenario once its outcome is proved (``verdict``); it is valid only for the plant it
    was derived for, without measurement delay, current lag or a friction law beyond
    viscous (Coulomb, Stribeck, drag: options or the parameters' ``[friction.*]``).
    :func:`rwp_twin.sim.stop_rule.cutoff_rule`'s vector (LOST once |θ| passes the cut-off)
    needs no proof and runs with any of them.
    The scenarios run in compiled calls of about ``chunk_seconds`` [s] each, all of them a
    stretch of samples at a time (the result does not depend on it): Ctrl-C stops the
    batch between two calls (KeyboardInterrupt), and ``progress`` is called after each
    with the fraction done. ``pendulum_sensor`` "accelerometers" measures each scenario's
    pendulum with its parameter set's ``[accelerometers]`` (or the default boards) through
    the observer designed on that set, as :func:`rwp_twin.sim.runner.simulate` does; the
    stop rule's proof does not cover it.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be finite and > 0, got {rate!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    if not (math.isfinite(jitter) and 0.0 <= jitter < 1.0):
        raise ValueError(f"jitter must be a fraction in [0, 1), got {jitter!r}")
    lists = [len(v) for v in (estimator, controller) if isinstance(v, list | tuple)]
    n = _scenario_count(params, theta0, theta_dot0, wheel_speed0, list_sizes=lists)
    sets = [params] * n if isinstance(params, Params) else list(params)
    estimators = _per_scenario("estimator", estimator, n)
    controllers = _per_scenario("controller", controller, n)
    if stop_rule is None:
        rule = np.zeros(0)
    else:
        rule = np.ascontiguousarray(stop_rule, dtype=np.float64)
    if rule.size and needs_proof(rule):
        outside = [k for k in ("current_lag", "coulomb_pendulum", "coulomb_wheel")
                   if plant_options.get(k, 0.0)]
        # A parameter file's friction law beyond viscous is outside the proof too.
        outside += sorted({law for item in sets for law in item.friction.beyond_viscous()})
        if pendulum_sensor != "encoder":
            raise ValueError("stop_rule: the proof covers the encoder as the pendulum's "
                             f"sensor, not {pendulum_sensor!r}")
        if delay_samples or jitter or outside:
            raise ValueError(
                "stop_rule: the proof covers no delay, jitter, current lag or Coulomb "
                f"friction (given: delay={delay_samples}, jitter={jitter}, {outside})"
            )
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
        # A stream of its own, so that jitter does not change the noise a seed gives.
        timing = np.random.SeedSequence([seed, 1]).generate_state(n, np.uint64).reshape(n, 1)
    else:
        rng = _noise_states(noise_seeds, n)
        # The timing stream from the scenario's own state alone (an odd-multiplier bijection
        # of the 64-bit state), so that it too does not depend on the batch.
        with np.errstate(over="ignore"):
            timing = rng * np.uint64(0x9E3779B97F4A7C15) + np.uint64(1)
    ring_one, _ = new_delay_ring(delay_samples)
    ring = np.zeros((n, *ring_one.shape))
    head = np.zeros((n, 1), dtype=np.int64)
    clock = np.zeros((n, 1))
    estimate = np.zeros((n, ESTIMATE_SIZE))
    batch = Scenarios(
        PlantBlock(p, s, x, rng, ring, head, clock),
        np.zeros((n, STATE_SIZE)),
        est_params,
        ctrl,
        np.zeros((n, CONTROLLER_STATE_SIZE)),
        estimate,
        timing,
        _sensor_arrays(sets, pendulum_sensor),
    )
    figures = np.zeros((n, FIGURE_SIZE))
    schedule = Schedule(kind, dt, float(jitter), steps, tol.settle_theta, window)
    _run_in_chunks(batch, schedule, figures, rule, progress, chunk_seconds)
    last_outside = figures[:, F_LAST_OUTSIDE].astype(np.int64)
    verdict = figures[:, F_VERDICT].astype(np.int64)
    return BatchResult(
        success=(last_outside < steps - window)
        & np.isfinite(x).all(axis=1)
        & (verdict != LOST),
        settling_time=figures[:, F_SETTLED_AT].copy(),
        max_abs_theta=figures[:, F_MAX_THETA].copy(),
        steady_wheel_speed=figures[:, F_WHEEL_MEAN].copy(),
        rms_current=figures[:, F_RMS_CURRENT].copy(),
        max_wheel_speed=figures[:, F_MAX_WHEEL].copy(),
        final_state=x,
        final_estimate=estimate,
        balance_start=figures[:, F_BALANCE_START].copy(),
        final_mode=figures[:, F_MODE].astype(np.int64),
        steps=steps,
        verdict=verdict,
        steps_run=figures[:, F_STEPS_RUN].astype(np.int64),
    )


def _sensor_arrays(sets: list[Params], sensor: str) -> SensorBlock:
    """Each scenario's pendulum-sensor arrays, stacked (each distinct parameter set once)."""
    made: dict[int, SensorBlock] = {}
    rows = [made.setdefault(id(item), sensor_block(item, sensor)) for item in sets]
    # np.stack copies: every scenario has rows of its own, though a design's are shared.
    return SensorBlock(*(np.stack([row[field] for row in rows]) for field in range(5)))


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
    designed: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]]
    designed = {}
    keys = []
    for params, estimator, controller in zip(sets, estimators, controllers, strict=True):
        key = (id(params), id(estimator), id(controller))
        keys.append(key)
        if key in designed:
            continue
        est = resolve_estimator(estimator, params, dt)
        config = controller or ControllerConfig.from_params(params, dt=dt)
        sensors = params.sensors
        designed[key] = (
            plant_params(params, **plant_options),
            sensor_params(
                sensors.pendulum_bias, sensors.noise_std, sensors.pendulum_cpr, sensors.wheel_cpr
            ),
            np.asarray(est.params_array(), dtype=np.float64),
            np.asarray(config.block_params(), dtype=np.float64),
            int(est.kind),
        )
    kinds = {row[4] for row in designed.values()}
    if len(kinds) > 1:
        raise ValueError("every scenario of a batch must use the same estimator kind")
    rows = [designed[key] for key in keys]
    p, s, est_params, ctrl = (np.stack([row[i] for row in rows]) for i in range(4))
    return p, s, est_params, ctrl, kinds.pop()
