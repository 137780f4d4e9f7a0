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
import functools
import math
import threading
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.params import Params, validate
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.metrics import Tolerances
from rwp_twin.studies.spec import DEFAULT_LQR, MATERIALS, STATE_FACTORS, Success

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
    """Factors that do not vary (estimator options included)."""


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
    ``error.section.key`` scaling the model's value by (1 + error).

    Not validated again: the spec admits only errors > −1 (a positive value
    stays positive) and checked the sensor values; this runs once per scenario.
    """
    changes: dict[str, dict[str, Any]] = {}
    for name, value in factors.items():
        parts = name.split(".")
        if parts[0] == "sensors":
            changes.setdefault("sensors", {})[parts[1]] = (
                int(value) if parts[1].endswith("_cpr") else value
            )
    fly = model.flywheel
    for name, error in factors.items():
        parts = name.split(".")
        if parts[0] != "error" or not error:
            continue
        section, key = parts[1], parts[2]
        fields = changes.setdefault(section, {})
        if section == "flywheel" and key in ("mass", "inertia") and fly.mass is None:
            # The disk's mass and inertia become explicit values, so they can be scaled.
            fields.setdefault("mass", fly.total_mass)
            fields.setdefault("inertia", fly.total_inertia)
        current = fields.get(key, getattr(getattr(model, section), key))
        fields[key] = current * (1.0 + error)
    if not changes:
        return model
    replaced = {
        section: dataclasses.replace(getattr(model, section), **fields)
        for section, fields in changes.items()
    }
    return dataclasses.replace(model, **replaced)


def _delay_samples(core: StudyCore, task: ChunkInput, rate: float) -> int:
    """The sensor delay in whole samples: ``delay_samples``, or ``delay`` [s] rounded up.

    The encoders are read at the sample instants, so a reading that arrives d
    seconds late is first used ⌈d·rate⌉ samples later (2 ms at 200 Hz: 1).
    """
    if "delay" in task.values or "delay" in core.constants:
        return math.ceil(float(_get(core, task, "delay", 0)) * rate - 1e-9)
    return int(_get(core, task, "delay_samples", 0, default=0))


def batch_arguments(core: StudyCore, task: ChunkInput) -> dict[str, Any]:
    """The keyword arguments of the one :func:`~rwp_twin.sim.batch.run_batch` call of ``task``.

    ``params`` is the list of plant parameter sets. A parameter combination
    that is not a rig, or a weight without a stabilising LQR, is a UserError
    naming the scenario.
    """
    n = len(task.scenario)
    columns = {name: column.tolist() for name, column in task.values.items()}

    def column(name: str, default: Any = None) -> list[Any]:
        if name in columns:
            return columns[name]
        return [core.constants.get(name, default)] * n

    rate = float(column("rate", 1000.0)[0])
    estimator_name = str(column("estimator", "homd-bias")[0])
    # One per chunk, like the estimator (the chunks are grouped by it: expand.chunks).
    pendulum_sensor = str(column("pendulum_sensor", "encoder")[0])
    dt = 1.0 / rate
    names = set(task.values) | set(core.constants)
    # Sensor factors change the plant's encoders, never the design: keeping them
    # out of the model key designs one LQR for a whole noise or resolution sweep.
    param_names = sorted(x for x in names if x.split(".")[0] in _DESIGN_SECTIONS or x == "gravity")
    plant_names = sorted(x for x in names if x.startswith(("sensors.", "error.")))
    option_names = sorted(x for x in names if x.startswith("estimator."))
    controller_defaults = {**DEFAULT_LQR, "controller.tilt_limit": DEFAULT_TILT_LIMIT}

    def keys(selected: list[str], defaults: dict[str, Any] | None = None) -> list[tuple]:
        if not selected:
            return [()] * n
        lists = [column(x, (defaults or {}).get(x)) for x in selected]
        return [tuple(map(_as_hashable, row)) for row in zip(*lists, strict=True)]

    model_keys, plant_keys = keys(param_names), keys(plant_names)
    option_keys = keys(option_names)
    lqr_keys = keys(list(controller_defaults), controller_defaults)
    models: dict[tuple, Params] = {}
    plants: dict[tuple, Params] = {}
    estimators: dict[tuple, Any] = {}
    controllers: dict[tuple, ControllerConfig] = {}
    plant_list, estimator_list, controller_list = [], [], []
    for row in range(n):
        model_key, plant_key = model_keys[row], plant_keys[row]
        option_key, lqr_key = option_keys[row], lqr_keys[row]
        try:
            if model_key not in models:
                models[model_key] = model_params(
                    core.base, dict(zip(param_names, model_key, strict=True))
                )
            model = models[model_key]
            if (model_key, plant_key) not in plants:
                plants[(model_key, plant_key)] = plant_params(
                    model, dict(zip(plant_names, plant_key, strict=True))
                )
            if (model_key, option_key) not in estimators:
                options = {x.split(".", 1)[1]: _as_hashable(column(x)[row]) for x in option_names}
                estimators[(model_key, option_key)] = _estimator(
                    estimator_name, model, dt, tuple(sorted(options.items()))
                )
            if (model_key, lqr_key) not in controllers:
                q, r, tilt = lqr_key[:3], lqr_key[3], lqr_key[4]
                controllers[(model_key, lqr_key)] = _controller(model, q, r, dt, tilt)
        except (UserError, ValueError) as exc:
            raise UserError(f"scenario {int(task.scenario[row])}: {exc}") from None
        plant_list.append(plants[(model_key, plant_key)])
        estimator_list.append(estimators[(model_key, option_key)])
        controller_list.append(controllers[(model_key, lqr_key)])
    state = {x: np.array(column(x, 0.0), dtype=float) for x in STATE_FACTORS}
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
        "pendulum_sensor": pendulum_sensor,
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
            available = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at import
            numba.set_num_threads(min(threads, available))
        try:
            result = run_batch(arguments.pop("params"), **arguments)
        finally:
            numba.set_num_threads(previous)
    return {"scenario": task.scenario, **judge(result, core.success)}


def judge(result: Any, success: Success) -> dict[str, np.ndarray]:
    """The result columns of a :class:`~rwp_twin.sim.batch.BatchResult` under ``success``."""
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


# A worker designs each (model, weights, rate) once for the whole study, not
# once per chunk: an LQR design costs 5–40 ms, a chunk's simulation ~1 s.
@functools.lru_cache(maxsize=4096)
def _controller(
    model: Params, q: tuple[float, ...], r: float, dt: float, tilt: float
) -> ControllerConfig:
    return ControllerConfig.from_params(model, Q=list(q), R=r, dt=dt, tilt_limit=tilt)


@functools.lru_cache(maxsize=4096)
def _estimator(name: str, model: Params, dt: float, options: tuple[tuple[str, Any], ...]) -> Any:
    # Shared by the scenarios that use it: run_batch reads only its kind and parameters.
    return make_estimator(name, model, dt, **{k: _as_list(v) for k, v in options})


def _as_list(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _as_hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value
