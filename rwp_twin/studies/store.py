"""The output folder of a study: manifest, a Parquet file per chunk, merged table, summary.

Layout of ``OUT/``::

    study.json              spec digest, counts, constants, the factors (what --resume checks)
    spec.toml               a copy of the spec as run
    chunks/chunk-NNNNNN.parquet   one per finished chunk, written atomically
    results.parquet         every scenario, sorted by scenario number
    summary.csv             one line per grid point
    plots/*.png             see :mod:`rwp_twin.studies.report`

A chunk file appears only complete (written to a temporary name, then renamed),
so a killed run leaves whole chunks and nothing else; ``--resume`` skips them.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rwp_twin.errors import UserError
from rwp_twin.studies.chunk import RESULT_COLUMNS
from rwp_twin.studies.expand import Chunk, Scenarios
from rwp_twin.studies.spec import StudySpec

MANIFEST = "study.json"
RESULTS = "results.parquet"
SUMMARY = "summary.csv"


def chunk_path(out: Path, index: int) -> Path:
    """Where chunk ``index`` is stored."""
    return out / "chunks" / f"chunk-{index:06d}.parquet"


def manifest(spec: StudySpec, scenarios: Scenarios, chunk_count: int) -> dict[str, Any]:
    """What ``study.json`` holds (plain data)."""
    return {
        "name": spec.name,
        "digest": spec.digest,
        "spec": spec.path,
        "scenarios": len(scenarios),
        "chunks": chunk_count,
        "seed": spec.seed,
        "draws": spec.draws,
        "duration": spec.duration,
        "success": {k: v for k, v in vars(spec.success).items() if v is not None},
        "factors": [
            {"name": f.name, "kind": f.kind, "values": list(f.values)}
            for f in spec.factors
            if f.varies
        ],
        "constants": scenarios.constants,
        "base": spec.base.to_dict(),
    }


def prepare(out: Path, spec: StudySpec, spec_text: str, info: dict[str, Any], resume: bool) -> None:
    """Create ``out`` for a new study, or check that it holds this study when resuming."""
    existing = out / MANIFEST
    if existing.exists():
        if not resume:
            raise UserError(f"{out}: already holds a study; pass --resume or another --out")
        try:
            old = json.loads(existing.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UserError(f"{existing}: unreadable ({exc}); remove the folder") from None
        if old.get("digest") != spec.digest:
            raise UserError(
                f"{out}: holds another study (digest {old.get('digest')}, this spec is "
                f"{spec.digest}); --resume needs the same spec, parameters and rwp-twin sources"
            )
        return
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
        (out / "spec.toml").write_text(spec_text, encoding="utf-8")
        _write_atomic(existing, (json.dumps(info, indent=2, default=str) + "\n").encode())
    except OSError as exc:
        raise UserError(f"{out}: cannot write: {exc.strerror}") from None


def finished_chunks(out: Path, chunk_count: int) -> set[int]:
    """Chunk numbers whose file exists (only whole files ever carry the final name)."""
    return {i for i in range(chunk_count) if chunk_path(out, i).exists()}


def _column(values: np.ndarray) -> pa.Array:
    if values.dtype == object:
        return pa.array([v if isinstance(v, str) else json.dumps(v) for v in values])
    return pa.array(values)


def chunk_table(scenarios: Scenarios, chunk: Chunk, figures: dict[str, np.ndarray]) -> pa.Table:
    """One row per scenario of ``chunk``: numbers, seed, varying factors, figures."""
    rows = chunk.rows
    if not np.array_equal(figures["scenario"], scenarios.scenario[rows]):
        raise RuntimeError(f"chunk {chunk.index}: results for other scenarios came back")
    columns = {
        "scenario": pa.array(scenarios.scenario[rows]),
        "grid_point": pa.array(scenarios.grid_point[rows]),
        "draw": pa.array(scenarios.draw[rows]),
        "noise_seed": pa.array(scenarios.noise_seed[rows]),
    }
    for name, values in scenarios.values.items():
        columns[name] = _column(values[rows])
    for name in RESULT_COLUMNS:
        columns[name] = pa.array(figures[name])
    return pa.table(columns)


def _write_atomic(path: Path, data: bytes | None = None, table: pa.Table | None = None) -> None:
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if table is not None:
        pq.write_table(table, temporary)
    else:
        temporary.write_bytes(data or b"")
    os.replace(temporary, path)


def write_chunk(out: Path, index: int, table: pa.Table) -> None:
    """Store one finished chunk."""
    _write_atomic(chunk_path(out, index), table=table)


def merge(out: Path, chunk_count: int) -> pa.Table:
    """Every chunk in one table sorted by scenario, written to ``results.parquet``."""
    missing = sorted(set(range(chunk_count)) - finished_chunks(out, chunk_count))
    if missing:
        raise UserError(f"{out}: chunk {missing[0]} is missing; run again with --resume")
    tables = [pq.read_table(chunk_path(out, i)) for i in range(chunk_count)]
    table = pa.concat_tables(tables).sort_by("scenario")
    _write_atomic(out / RESULTS, table=table)
    return table


def read_results(out: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The merged table as numpy columns, and the manifest."""
    try:
        info = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        table = pq.read_table(out / RESULTS)
    except FileNotFoundError as exc:
        raise UserError(
            f"{out}: no finished study here ({Path(exc.filename).name} missing)"
        ) from None
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise UserError(f"{out}: unreadable study: {exc}") from None
    columns = {
        name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names
    }
    return columns, info


def summarise(columns: dict[str, np.ndarray], info: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per grid point: its grid factor values and the figures over its draws."""
    grid = [f["name"] for f in info["factors"] if f["kind"] in ("grid", "linspace")]
    points, inverse = np.unique(columns["grid_point"], return_inverse=True)
    rows = []
    for k, point in enumerate(points):
        mask = inverse == k
        first = int(np.flatnonzero(mask)[0])
        ok = columns["success"][mask]
        settled = columns["settling_time"][mask][ok]
        row: dict[str, Any] = {"grid_point": int(point)}
        row.update({name: columns[name][first] for name in grid})
        row.update(
            scenarios=int(mask.sum()),
            success_rate=float(ok.mean()),
            median_settling_time=float(np.median(settled)) if len(settled) else float("nan"),
            p95_max_abs_theta=float(np.percentile(columns["max_abs_theta"][mask], 95)),
            mean_rms_current=float(np.mean(columns["rms_current"][mask])),
            max_wheel_speed=float(np.max(columns["max_wheel_speed"][mask])),
        )
        rows.append(row)
    return rows


def write_summary(out: Path, rows: list[dict[str, Any]]) -> Path:
    """``summary.csv`` from :func:`summarise`."""
    path = out / SUMMARY
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
    return path
