"""One chunk of a study: build its scenarios' parameters and run them in one compiled batch.

This is the function a Dask task calls. Each scenario has a *model* (the
parameters the LQR and the estimator are designed on: the base parameters
with the design factors applied) and a *plant* (the model with the
``error.*`` factors applied: value·(1 + error)). Models, estimators and
controllers are built once per distinct combination in the chunk, so a
Monte Carlo over plant errors designs its controller once.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from rwp_twin.batch import run_batch
from rwp_twin.controller import ControllerConfig
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.metrics import Tolerances
from rwp_twin.params import Params, validate
from rwp_twin.studies.spec import DEFAULT_LQR, MATERIALS, Success

DEFAULT_TILT_LIMIT = 0.3
"""The controller's tilt cut-off unless ``controller.tilt_limit`` is a factor [rad]."""
RESULT_COLUMNS = (
    "success",
    "settling_time",
    "max_abs_theta",
    "steady_wheel_speed",
    "rms_current",
    "max_wheel_speed",
)
"""Figures of each scenario, in the order of the Parquet columns (SI units)."""

_DESIGN_SECTIONS = ("pendulum", "flywheel", "motor")
# numba's default threading layer must not be entered by two threads at once:
# a worker started with more than one thread runs its chunks one at a time.
_KERNEL_LOCK = threading.Lock()


@dataclass(frozen=True)
class StudyCore:
    """What every chunk of a study shares (sent with each task; small)."""

    base: Params
    duration: float
    """[s]."""
    success: Success
    constants: dict[str, Any]
    """Factors that do not vary."""
    estimator_options: dict[str, Any]
    """Constant estimator options (vector gains and the like)."""


@dataclass(frozen=True)
class ChunkInput:
    """The scenarios of one chunk: numbers, noise seeds and the varying factors' values."""

    index: int
    scenario: np.ndarray
    noise_seed: np.ndarray
    values: dict[str, np.ndarray]


def _get(core: StudyCore, task: ChunkInput, name: str, row: int, default: Any = None) -> Any:
    column = task.values.get(name)
    if column is not None:
        value = column[row]
        return value.item() if isinstance(value, np.generic) else value
    return core.constants.get(name, default)


def model_params(base: Params, factors: dict[str, Any]) -> Params:
    """``base`` with the design factors (``pendulum|flywheel|motor.key``, ``flywheel.material``,
    ``gravity``) applied."""
    changes: dict[str, dict[str, Any]] = {section: {} for section in _DESIGN_SECTIONS}
    for name, value in factors.items():
        section, _, key = name.partition(".")
        if section not in changes:
            continue
        if key == "material":
            key, value = "density", MATERIALS[value]
        changes[section][key] = value
    disk = {"diameter", "thickness", "density"}
    if disk & set(changes["flywheel"]) and "mass" not in changes["flywheel"]:
        changes["flywheel"].update(mass=None, inertia=None)
    params = base
    for section, fields in changes.items():
        if fields:
            part = dataclasses.replace(getattr(params, section), **fields)
            params = dataclasses.replace(params, **{section: part})
    if "gravity" in factors:
        params = dataclasses.replace(params, gravity=float(factors["gravity"]))
    validate(params)
    return params


def plant_params(model: Params, factors: dict[str, Any]) -> Params:
    """The plant: the model with its ``sensors.*`` factors applied and each
    ``error.section.key`` scaling the model's value by (1 + error)."""
    sensors = {k.split(".")[1]: v for k, v in factors.items() if k.startswith("sensors.")}
    errors = {k: v for k, v in factors.items() if k.startswith("error.") and v}
    params = model
    if sensors:
        cpr = {k: int(v) for k, v in sensors.items() if k.endswith("_cpr")}
        params = dataclasses.replace(
            params, sensors=dataclasses.replace(params.sensors, **{**sensors, **cpr})
        )
    if not errors:
        return params
    fly = params.flywheel
    explicit = {k: errors.get(f"error.flywheel.{k}", 0.0) for k in ("mass", "inertia")}
    if any(explicit.values()) and fly.mass is None:
        # The disk's mass and inertia as explicit values, so they can be scaled.
        params = dataclasses.replace(
            params,
            flywheel=dataclasses.replace(fly, mass=fly.total_mass, inertia=fly.total_inertia),
        )
    for name, error in errors.items():
        _, section, key = name.split(".")
        part = getattr(params, section)
        scaled = getattr(part, key) * (1.0 + error)
        params = dataclasses.replace(
            params, **{section: dataclasses.replace(part, **{key: scaled})}
        )
    validate(params)
    return params


def _delay_samples(core: StudyCore, task: ChunkInput, rate: float) -> int:
    """The sensor delay in whole samples: ``delay_samples``, or ``delay`` [s] rounded up.

    The encoders are read at the sample instants, so a reading that arrives d
    seconds late is first used ⌈d·rate⌉ samples later (2 ms at 200 Hz: 1).
    """
    if "delay" in task.values or "delay" in core.constants:
        return math.ceil(float(_get(core, task, "delay", 0)) * rate - 1e-9)
    return int(_get(core, task, "delay_samples", 0, default=0))


def batch_arguments(core: StudyCore, task: ChunkInput) -> dict[str, Any]:
    """The keyword arguments of the one :func:`~rwp_twin.batch.run_batch` call of ``task``.

    ``params`` is the list of plant parameter sets. A parameter combination
    that is not a rig, or a weight without a stabilising LQR, is a UserError
    naming the scenario.
    """
    n = len(task.scenario)
    rate = float(_get(core, task, "rate", 0, default=1000.0))
    estimator_name = str(_get(core, task, "estimator", 0, default="homd-bias"))
    dt = 1.0 / rate
    names = set(task.values) | set(core.constants)
    # Sensor factors change the plant's encoders, never the design: keeping them
    # out of the model key designs one LQR for a whole noise or resolution sweep.
    param_names = sorted(x for x in names if x.split(".")[0] in _DESIGN_SECTIONS or x == "gravity")
    sensor_names = sorted(x for x in names if x.startswith("sensors."))
    error_names = sorted(x for x in names if x.startswith("error."))
    option_names = sorted(x for x in names if x.startswith("estimator."))
    controller_defaults = {**DEFAULT_LQR, "controller.tilt_limit": DEFAULT_TILT_LIMIT}
    models: dict[tuple, Params] = {}
    plants: dict[tuple, Params] = {}
    estimators: dict[tuple, Any] = {}
    controllers: dict[tuple, ControllerConfig] = {}
    plant_list, estimator_list, controller_list = [], [], []
    for row in range(n):
        model_key = tuple(_get(core, task, x, row) for x in param_names)
        error_key = tuple(_get(core, task, x, row) for x in (*error_names, *sensor_names))
        option_key = tuple(_as_hashable(_get(core, task, x, row)) for x in option_names)
        lqr_key = tuple(
            _get(core, task, x, row, default=default) for x, default in controller_defaults.items()
        )
        try:
            if model_key not in models:
                models[model_key] = model_params(
                    core.base, dict(zip(param_names, model_key, strict=True))
                )
            model = models[model_key]
            if (model_key, error_key) not in plants:
                plants[(model_key, error_key)] = plant_params(
                    model, dict(zip((*error_names, *sensor_names), error_key, strict=True))
                )
            if (model_key, option_key) not in estimators:
                options = dict(core.estimator_options)
                options.update({x.split(".", 1)[1]: _get(core, task, x, row) for x in option_names})
                estimators[(model_key, option_key)] = make_estimator(
                    estimator_name, model, dt, **options
                )
            if (model_key, lqr_key) not in controllers:
                q, r, tilt = lqr_key[:3], lqr_key[3], lqr_key[4]
                controllers[(model_key, lqr_key)] = ControllerConfig.from_params(
                    model, Q=list(q), R=r, dt=dt, tilt_limit=tilt
                )
        except (UserError, ValueError) as exc:
            raise UserError(f"scenario {int(task.scenario[row])}: {exc}") from None
        plant_list.append(plants[(model_key, error_key)])
        estimator_list.append(estimators[(model_key, option_key)])
        controller_list.append(controllers[(model_key, lqr_key)])
    state = {
        x: np.array([_get(core, task, x, row, default=0.0) for row in range(n)], dtype=float)
        for x in ("theta0", "theta_dot0", "wheel_speed0")
    }
    options = {
        x: float(_get(core, task, x, 0, default=0.0))
        for x in ("current_lag", "coulomb_pendulum", "coulomb_wheel")
    }
    tolerances = Tolerances(
        settle_theta=core.success.settle_band, steady_window=core.success.steady_window
    )
    return {
        "params": plant_list,
        **state,
        "estimator": estimator_list,
        "controller": controller_list,
        "rate": rate,
        "duration": core.duration,
        "tolerances": tolerances,
        "delay_samples": _delay_samples(core, task, rate),
        "noise_seeds": task.noise_seed,
        **options,
    }


def run_chunk(core: StudyCore, task: ChunkInput, threads: int | None = 1) -> dict[str, np.ndarray]:
    """Run every scenario of ``task``; the figures by :data:`RESULT_COLUMNS` plus ``scenario``.

    ``threads``: numba threads for the batch (1 under Dask, whose workers are
    the parallelism; None leaves numba's setting).
    """
    arguments = batch_arguments(core, task)
    with _KERNEL_LOCK:
        previous = numba.get_num_threads()
        if threads is not None:
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        try:
            result = run_batch(arguments.pop("params"), **arguments)
        finally:
            numba.set_num_threads(previous)
    return {"scenario": task.scenario, **judge(result, core.success)}


def judge(result: Any, success: Success) -> dict[str, np.ndarray]:
    """The result columns of a :class:`~rwp_twin.batch.BatchResult` under ``success``."""
    ok = result.success.copy()
    if success.max_settling_time is not None:
        ok &= np.nan_to_num(result.settling_time, nan=math.inf) <= success.max_settling_time
    if success.max_wheel_speed is not None:
        ok &= result.max_wheel_speed <= success.max_wheel_speed
    if success.max_abs_theta is not None:
        ok &= result.max_abs_theta <= success.max_abs_theta
    return {
        "success": ok,
        "settling_time": result.settling_time,
        "max_abs_theta": result.max_abs_theta,
        "steady_wheel_speed": result.steady_wheel_speed,
        "rms_current": result.rms_current,
        "max_wheel_speed": result.max_wheel_speed,
    }


def _as_hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value
