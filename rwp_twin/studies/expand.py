"""Expand a study spec into scenarios and pack them into chunks for the compiled batch.

Scenario ``s`` is draw ``s % draws`` at grid point ``s // draws``; grid points
enumerate the Cartesian product of the grid factors in the spec's order, the
last factor fastest. Random factors are drawn for every scenario from a
generator keyed by the study seed and the factor's name, and every scenario
gets its own noise seed, so a scenario's values and result depend only on the
spec, never on how the scenarios are chunked or how many workers run them.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.studies.spec import LOOP_FACTORS, SpecError, StudySpec, _check_value

TARGET_CHUNK_STEPS = 1_000_000
"""Scenario-steps per Dask task by default: about 0.5–1 s of one core's work, long
enough that scheduling costs well under 1 % and short enough that a lost chunk
costs little."""


@dataclass(frozen=True)
class Scenarios:
    """Every scenario of a study, as columns (one entry per scenario)."""

    scenario: np.ndarray
    """Scenario number 0…N−1 (int64)."""
    grid_point: np.ndarray
    """Index of the grid point (int64)."""
    draw: np.ndarray
    """Monte Carlo draw at that grid point (int64)."""
    noise_seed: np.ndarray
    """Generator state of the scenario's sensor noise (uint64); ``run_batch(noise_seeds=...)``."""
    values: dict[str, np.ndarray]
    """Values of the factors that vary, by factor name."""
    constants: dict[str, Any]
    """Values of the factors that do not vary."""

    def __len__(self) -> int:
        return len(self.scenario)

    def value(self, name: str, index: int) -> Any:
        """Factor ``name`` of row ``index`` (None when the spec does not set it)."""
        column = self.values.get(name)
        if column is not None:
            return column[index].item() if hasattr(column[index], "item") else column[index]
        return self.constants.get(name)


@dataclass(frozen=True)
class Chunk:
    """Scenarios that run in one call of the compiled batch (one Dask task)."""

    index: int
    """Chunk number; its results go to ``chunks/chunk-<index>.parquet``."""
    rows: np.ndarray
    """Scenario numbers of the chunk (ascending, int64)."""


def scenario_count(spec: StudySpec) -> int:
    """Grid points × draws."""
    points = 1
    for factor in spec.factors:
        if factor.is_grid:
            points *= len(factor.values)
    return points * spec.draws


def _factor_stream(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(name.encode())]))


def _splitmix64(values: np.ndarray) -> np.ndarray:
    z = values + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def noise_seeds(seed: int, scenarios: np.ndarray) -> np.ndarray:
    """Noise generator state of each scenario number (a hash of the study seed and the number)."""
    base = np.random.SeedSequence(seed).generate_state(1, np.uint64)[0]
    with np.errstate(over="ignore"):
        return _splitmix64(scenarios.astype(np.uint64) + base)


def expand(spec: StudySpec) -> Scenarios:
    """All scenarios of ``spec``; a random draw outside a factor's range is a SpecError."""
    n = scenario_count(spec)
    scenario = np.arange(n, dtype=np.int64)
    grid_point, draw = scenario // spec.draws, scenario % spec.draws
    grid = [f for f in spec.factors if f.is_grid]
    sizes = [len(f.values) for f in grid]
    indices = np.unravel_index(grid_point, sizes) if sizes else ()
    values: dict[str, np.ndarray] = {}
    constants: dict[str, Any] = {}
    for factor, index in zip(grid, indices, strict=True):
        if not factor.varies:
            constants[factor.name] = factor.values[0]
            continue
        points = np.array(factor.values, dtype=object if _named(factor.values) else None)
        values[factor.name] = points[index]
    errors = []
    for factor in spec.factors:
        if factor.is_grid:
            continue
        column = _draw(factor.kind, factor.values, _factor_stream(spec.seed, factor.name), n)
        for extreme in (column.min(), column.max()):
            problem = _check_value(factor.name, float(extreme))
            if problem:
                errors.append(
                    f'{spec.path}: [factors] "{factor.name}": a {factor.kind} draw {problem}; '
                    "narrow the distribution or use uniform"
                )
                break
        values[factor.name] = column
    if errors:
        raise SpecError("\n".join(errors))
    return Scenarios(
        scenario=scenario,
        grid_point=grid_point,
        draw=draw,
        noise_seed=noise_seeds(spec.seed, scenario),
        values=values,
        constants=constants,
    )


def _named(values: tuple[Any, ...]) -> bool:
    return any(isinstance(v, str | list) for v in values)


def _draw(kind: str, args: tuple[Any, ...], rng: np.random.Generator, n: int) -> np.ndarray:
    a, b = args
    if kind == "uniform":
        return rng.uniform(a, b, n)
    if kind == "normal":
        return rng.normal(a, b, n)
    if kind == "loguniform":
        return np.exp(rng.uniform(np.log(a), np.log(b), n))
    raise ValueError(f"unknown distribution {kind!r}")


def chunk_size(spec: StudySpec, steps_per_scenario: int) -> int:
    """The spec's ``chunk_size`` or about :data:`TARGET_CHUNK_STEPS` scenario-steps per chunk."""
    if spec.chunk_size is not None:
        return spec.chunk_size
    return max(1, min(10_000, TARGET_CHUNK_STEPS // max(1, steps_per_scenario)))


def steps_per_scenario(spec: StudySpec, scenarios: Scenarios) -> int:
    """Samples of the longest scenario (the highest loop rate sets it)."""
    rate = scenarios.values.get("rate")
    fastest = (
        float(np.max(rate)) if rate is not None else float(scenarios.constants.get("rate", 1000.0))
    )
    return max(1, round(spec.duration * fastest))


def chunks(spec: StudySpec, scenarios: Scenarios) -> list[Chunk]:
    """Scenarios grouped by the factors that are one per compiled batch, then cut into chunks.

    Deterministic: the same spec always gives the same chunks.
    """
    size = chunk_size(spec, steps_per_scenario(spec, scenarios))
    codes = np.zeros(len(scenarios), dtype=np.int64)
    for name in (*LOOP_FACTORS, "estimator", "pendulum_sensor"):
        column = scenarios.values.get(name)
        if column is None:
            continue
        unique, inverse = np.unique(column.astype(str), return_inverse=True)
        codes = codes * len(unique) + inverse
    order = np.argsort(codes, kind="stable")
    ordered = codes[order]
    starts = np.flatnonzero(np.r_[True, ordered[1:] != ordered[:-1]])
    ends = np.r_[starts[1:], len(order)]
    result: list[Chunk] = []
    for start, end in zip(starts, ends, strict=True):
        for first in range(start, end, size):
            rows = order[first : min(first + size, end)]
            result.append(Chunk(index=len(result), rows=rows))
    return result
