"""The output folder of a study: manifest, a Parquet file per chunk, merged table, summary.

Layout of ``OUT/``::

    study.json              spec digest, counts, constants, the factors (what --resume checks)
    spec.toml               a copy of the spec as run
    chunks/chunk-NNNNNN.parquet   one per finished chunk, written atomically
    results.parquet         every scenario, sorted by scenario number
    summary.csv             one line per grid point
    plots/*.png             see :mod:`rwp_twin.studies.report`

A chunk file appears only complete (written to a temporary name, then renamed),
so a killed run leaves whole chunks, and at most the temporary file of the chunk it was
writing when it was killed without a chance to clean up (SIGKILL, a power cut): ``--resume``
removes those (:func:`remove_partial_files`). Each carries, in its
Parquet key-value metadata, what identifies it (:func:`chunk_identity`: the
study's digest, the chunk number, its scenarios and a digest of its content);
``--resume`` keeps only the chunks whose file checks out and runs the others again.

The command writes only into a new or empty folder, or into a folder holding its
own study (the same digest) with ``--resume``; never over its inputs.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rwp_twin.errors import UserError
from rwp_twin.runtime.shm import pid_alive
from rwp_twin.studies.chunk import RESULT_COLUMNS
from rwp_twin.studies.expand import Chunk, Scenarios
from rwp_twin.studies.spec import StudySpec

MANIFEST = "study.json"
RESULTS = "results.parquet"
SUMMARY = "summary.csv"
SPEC_COPY = "spec.toml"
IDENTITY_KEY = b"rwp_twin.chunk"
"""Key of a chunk file's identity in its Parquet schema metadata."""
MAX_MANIFEST_BYTES = 64 << 20
"""Largest study.json read [bytes] (its grid values and base parameters: kilobytes)."""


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


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
    except (ValueError, OSError):
        return False
    return True


def read_manifest(out: Path) -> dict[str, Any]:
    """``out/study.json`` as a dict; a missing, oversized, unreadable or malformed file is a
    UserError naming it."""
    path = out / MANIFEST
    try:
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise UserError(f"{path}: larger than {MAX_MANIFEST_BYTES >> 20} MB; not a study")
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{out}: no finished study here ({MANIFEST} missing)") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: unreadable ({exc}); not a study of rwp-twin sweep") from None
    problem = _manifest_problem(info)
    if problem:
        raise UserError(f"{path}: damaged: {problem}")
    return info


def _manifest_problem(info: Any) -> str | None:
    if not isinstance(info, dict):
        return f"expected a JSON object, got {type(info).__name__}"
    for key, kind in (("digest", str), ("name", str), ("factors", list)):
        if not isinstance(info.get(key), kind):
            return f"{key!r} missing or not a {kind.__name__}"
    for k, factor in enumerate(info["factors"]):
        if not (
            isinstance(factor, dict)
            and isinstance(factor.get("name"), str)
            and isinstance(factor.get("kind"), str)
        ):
            return f"factors[{k}] is not an object with a name and a kind"
    return None


def prepare(
    out: Path,
    spec: StudySpec,
    spec_text: str,
    info: dict[str, Any],
    resume: bool,
    inputs: tuple[Path, ...] = (),
) -> bool:
    """Create ``out`` for a new study, or check that it holds this study when resuming;
    True when it resumes.

    Never writes into a folder that is neither empty nor this study's own (a
    ``study.json`` with this spec's digest, and ``--resume``), and never where one of the
    ``inputs`` (the spec, its parameter file) lies.
    """
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder; give a new or empty --out folder")
    resuming = (out / MANIFEST).exists()
    for path in inputs:
        # Resuming writes neither the manifest nor the spec's copy: the copy may be the input.
        own = resuming and path.resolve() == (out / SPEC_COPY).resolve()
        if _inside(path, out) and not own:
            raise UserError(
                f"{path}: an input of the study lies inside the output folder {out}, where "
                "the study writes; move it or give another --out"
            )
    if resuming:
        old = read_manifest(out)
        if old["digest"] != spec.digest:
            raise UserError(
                f"{out}: holds another study (digest {old['digest']}, this spec is "
                f"{spec.digest}); --resume needs the same spec, parameters and rwp-twin sources"
            )
        if not resume:
            raise UserError(
                f"{out}: already holds this study; pass --resume to finish it and redraw its "
                "summary and plots, or give another --out"
            )
        return True
    if out.is_dir() and any(out.iterdir()):
        raise UserError(
            f"{out}: not empty and holds no study of rwp-twin sweep; it writes only into a new "
            "or empty folder (or, with --resume, its own)"
        )
    try:
        (out / "chunks").mkdir(parents=True, exist_ok=True)
        _write_atomic(out / SPEC_COPY, spec_text.encode("utf-8"))
        _write_atomic(out / MANIFEST, (json.dumps(info, indent=2, default=str) + "\n").encode())
    except OSError as exc:
        raise UserError(f"{out}: cannot write: {exc.strerror}") from None
    return False


def _rows_digest(rows: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(rows, dtype=np.int64).tobytes()).hexdigest()[:32]


def _content_digest(table: pa.Table) -> str:
    """SHA-256 of every column's name and values (what the file must give back)."""
    digest = hashlib.sha256()
    for name in table.column_names:
        values = table.column(name).to_numpy(zero_copy_only=False)
        digest.update(name.encode() + b"\0" + str(values.dtype).encode() + b"\0")
        if values.dtype == object:
            digest.update("\0".join(map(str, values)).encode())
        else:
            digest.update(np.ascontiguousarray(values).tobytes())
    return digest.hexdigest()[:32]


def chunk_identity(digest: str, chunk: Chunk) -> dict[str, Any]:
    """What a chunk file must say about itself (its content digest aside)."""
    rows = chunk.rows
    return {
        "study": digest,
        "chunk": chunk.index,
        "scenarios": len(rows),
        "first": int(rows[0]) if len(rows) else None,
        "last": int(rows[-1]) if len(rows) else None,
        "rows": _rows_digest(rows),
    }


def read_chunk(out: Path, chunk: Chunk, digest: str) -> tuple[pa.Table | None, str | None]:
    """Chunk ``chunk``'s table if its file is whole and is this chunk of this study, else
    (None, why not); (None, None) when there is no file."""
    path = chunk_path(out, chunk.index)
    if not path.exists():
        return None, None
    try:
        table = pq.read_table(path)
    except (OSError, ValueError, pa.ArrowException) as exc:
        return None, f"{path}: unreadable ({str(exc).splitlines()[0] if str(exc) else exc})"
    raw = (table.schema.metadata or {}).get(IDENTITY_KEY)
    try:
        said = json.loads(raw) if raw is not None else None
    except ValueError:
        said = None
    if not isinstance(said, dict):
        return None, f"{path}: carries no chunk identity (not written by this rwp-twin)"
    wanted = chunk_identity(digest, chunk)
    if said.get("study") != digest:
        return None, f"{path}: belongs to another study (digest {said.get('study')})"
    if said.get("chunk") != chunk.index or said.get("rows") != wanted["rows"]:
        return None, (
            f"{path}: holds chunk {said.get('chunk')} (scenarios {said.get('first')}–"
            f"{said.get('last')}), not chunk {chunk.index} (scenarios {wanted['first']}–"
            f"{wanted['last']})"
        )
    if "scenario" not in table.column_names or not np.array_equal(
        table.column("scenario").to_numpy(zero_copy_only=False), chunk.rows
    ):
        return None, f"{path}: its rows are not the scenarios of chunk {chunk.index}"
    if said.get("content") != _content_digest(table.replace_schema_metadata(None)):
        return None, f"{path}: its content does not match its digest (changed after writing)"
    return table, None


def verified_chunks(out: Path, plan: list[Chunk], digest: str) -> tuple[set[int], list[str]]:
    """Chunk numbers whose file checks out (:func:`read_chunk`), and one line per file that
    does not (it is run again)."""
    done: set[int] = set()
    problems: list[str] = []
    for chunk in plan:
        table, problem = read_chunk(out, chunk, digest)
        if table is not None:
            done.add(chunk.index)
        elif problem:
            problems.append(f"{problem}; running chunk {chunk.index} again")
    return done, problems


def _column(values: np.ndarray) -> pa.Array:
    if values.dtype == object:
        return pa.array([v if isinstance(v, str) else json.dumps(v) for v in values])
    return pa.array(values)


def chunk_table(
    scenarios: Scenarios, chunk: Chunk, figures: dict[str, np.ndarray], digest: str
) -> pa.Table:
    """One row per scenario of ``chunk``: numbers, seed, varying factors, figures; its
    schema metadata carries the chunk's identity (study ``digest``) and content digest."""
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
    table = pa.table(columns)
    identity = {**chunk_identity(digest, chunk), "content": _content_digest(table)}
    return table.replace_schema_metadata({IDENTITY_KEY: json.dumps(identity).encode()})


def _write_atomic(path: Path, data: bytes | None = None, table: pa.Table | None = None) -> None:
    # A new file renamed over the old name: a file (or a symbolic link) already there is
    # replaced, never written through, and a reader sees the old or the new file whole.
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if table is not None:
            pq.write_table(table, temporary)
        else:
            temporary.write_bytes(data or b"")
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def remove_partial_files(out: Path) -> list[str]:
    """Remove the temporary files that writers killed mid-write left in ``out`` and its
    ``chunks/`` (``.NAME.PID.tmp`` of :func:`_write_atomic` whose process ``PID`` no longer
    runs); one line per file removed. A file of a live process is kept (it may be writing)."""
    removed: list[str] = []
    for folder in (out, out / "chunks"):
        for path in sorted(folder.glob(".*.tmp")):
            pid = path.name.rsplit(".", 2)[-2]
            if not pid.isdigit() or pid_alive(int(pid)):
                continue
            try:
                path.unlink()
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise UserError(f"{path}: a killed run's partial file cannot be removed: "
                                f"{exc.strerror}") from None
            removed.append(f"{path}: the partial file of a run killed mid-write, removed")
    return removed


def write_chunk(out: Path, index: int, table: pa.Table) -> None:
    """Store one finished chunk."""
    _write_atomic(chunk_path(out, index), table=table)


def merge(out: Path, plan: list[Chunk], digest: str) -> pa.Table:
    """Every chunk of ``plan`` (each checked again) in one table sorted by scenario, written to
    ``results.parquet``; every scenario appears exactly once."""
    tables = []
    for chunk in plan:
        table, problem = read_chunk(out, chunk, digest)
        if table is None:
            raise UserError(
                f"{problem or f'{out}: chunk {chunk.index} is missing'}; run again with --resume"
            )
        tables.append(table.replace_schema_metadata(None))
    table = pa.concat_tables(tables).sort_by("scenario")
    scenario = table.column("scenario").to_numpy()
    expected = sum(len(c.rows) for c in plan)
    if not np.array_equal(scenario, np.arange(expected)):
        raise UserError(f"{out}: the chunks do not hold every scenario exactly once")
    _write_atomic(out / RESULTS, table=table)
    return table


def read_results(out: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The merged table as numpy columns, and the manifest (both checked: a damaged file is a
    UserError naming it)."""
    info = read_manifest(out)
    try:
        table = pq.read_table(out / RESULTS)
    except FileNotFoundError:
        raise UserError(f"{out}: no finished study here ({RESULTS} missing)") from None
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise UserError(f"{out / RESULTS}: unreadable: {exc}") from None
    needed = ["scenario", "grid_point", *RESULT_COLUMNS]
    needed += [f["name"] for f in info["factors"]]
    missing = [name for name in needed if name not in table.column_names]
    if missing:
        raise UserError(
            f"{out}: {RESULTS} has no column {missing[0]!r} (that {MANIFEST} names); rerun the "
            "study"
        )
    if table.num_rows == 0:
        raise UserError(f"{out / RESULTS}: no scenarios")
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
    handle = io.StringIO(newline="")
    writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
    writer.writeheader()
    for row in rows:
        writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
    try:
        _write_atomic(path, handle.getvalue().encode("utf-8"))
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    return path
