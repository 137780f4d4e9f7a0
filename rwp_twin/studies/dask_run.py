"""Run a study's chunks as Dask tasks on a local cluster or on an existing scheduler.

By default a ``LocalCluster`` of worker processes with one thread each (numba
limited to one thread per worker, so N workers use N cores without
oversubscription); with a scheduler address the chunks go to that cluster's
workers. The client writes each chunk's rows as the chunk finishes, so killing
a worker costs only its chunk in flight (Dask reruns it elsewhere) and
killing the client costs only the chunks in flight (``--resume`` runs them).
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rwp_twin.errors import UserError
from rwp_twin.studies import store
from rwp_twin.studies.chunk import ChunkInput, StudyCore, run_chunk
from rwp_twin.studies.expand import Chunk, Scenarios, chunks, expand, steps_per_scenario
from rwp_twin.studies.spec import StudySpec

WORKER_ENV = {
    "NUMBA_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}
"""Environment of local workers: one compute thread each (Dask supplies the parallelism)."""
CONNECT_TIMEOUT = 20.0
"""Seconds to reach a scheduler, or to see the requested number of workers join it."""
RESUBMITS = 3
"""Times one chunk is submitted again after the cluster cancelled it unasked."""

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StudyRun:
    """What a run did."""

    out: Path
    scenarios: int
    chunks: int
    chunks_run: int
    """Chunks computed by this run (the rest were already written)."""
    scenario_steps: int
    """Closed-loop samples this run simulated."""
    seconds: float
    """Wall time from the first task submitted to the last chunk written [s]."""
    dashboard: str | None


def core_of(spec: StudySpec, scenarios: Scenarios) -> StudyCore:
    """The part of the study every chunk needs."""
    return StudyCore(
        base=spec.base,
        duration=spec.duration,
        success=spec.success,
        constants=scenarios.constants,
    )


def chunk_input(scenarios: Scenarios, chunk: Chunk) -> ChunkInput:
    """The slice of ``scenarios`` that chunk ``chunk`` runs."""
    rows = chunk.rows
    return ChunkInput(
        index=chunk.index,
        scenario=scenarios.scenario[rows],
        noise_seed=scenarios.noise_seed[rows],
        values={name: column[rows] for name, column in scenarios.values.items()},
    )


def _has_bokeh() -> bool:
    return importlib.util.find_spec("bokeh") is not None


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` (waiting for ``workers`` to join, if given)
    or to a new ``LocalCluster`` of ``workers`` processes (default: one per core)."""
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise UserError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            if workers:
                try:
                    client.wait_for_workers(workers, timeout=CONNECT_TIMEOUT)
                except TimeoutError:
                    raise UserError(
                        f"--scheduler {scheduler}: fewer than {workers} workers joined within "
                        f"{CONNECT_TIMEOUT:.0f} s"
                    ) from None
            yield client
        return
    count = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=count,
        threads_per_worker=1,
        processes=True,
        env=WORKER_ENV,
        dashboard_address="127.0.0.1:0" if _has_bokeh() else None,
        silence_logs=logging.CRITICAL,
    )
    with cluster, Client(cluster) as client:
        yield client


def load_kernels(client: Any, spec: StudySpec, scenarios: Scenarios) -> None:
    """Run the study's first scenario on every worker: each loads the compiled kernels
    (seconds per process) before the chunks start, e.g. to time the chunks alone."""
    first = Chunk(index=-1, rows=scenarios.scenario[:1])
    client.run(run_chunk, core_of(spec, scenarios), chunk_input(scenarios, first))


def dashboard_link(client: Any) -> str | None:
    """The Dask dashboard's address, when the scheduler serves one."""
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, TimeoutError):
        return None
    return client.dashboard_link if "dashboard" in services else None


def run_study(
    spec: StudySpec,
    spec_text: str,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    progress: bool = True,
) -> StudyRun:
    """Expand, chunk, run every chunk not yet written, merge into ``results.parquet`` and
    ``summary.csv`` (the plots: :func:`rwp_twin.studies.report.draw_report`)."""
    scenarios = expand(spec)
    plan = chunks(spec, scenarios)
    store.prepare(out, spec, spec_text, store.manifest(spec, scenarios, len(plan)), resume)
    done = store.finished_chunks(out, len(plan))
    todo = [c for c in plan if c.index not in done]
    steps = steps_per_scenario(spec, scenarios)
    dashboard = None
    start = time.perf_counter()
    if todo:
        with dask_client(scheduler, workers) as client:
            dashboard = dashboard_link(client)
            if dashboard and progress:
                print(f"Dask dashboard: {dashboard}", file=sys.stderr)
            start = time.perf_counter()
            run_chunks(client, spec, scenarios, todo, out, progress)
    seconds = time.perf_counter() - start
    store.merge(out, len(plan))
    columns, info = store.read_results(out)
    store.write_summary(out, store.summarise(columns, info))
    return StudyRun(
        out=out,
        scenarios=len(scenarios),
        chunks=len(plan),
        chunks_run=len(todo),
        scenario_steps=sum(len(c.rows) for c in todo) * steps,
        seconds=seconds,
        dashboard=dashboard,
    )


def run_chunks(
    client: Any,
    spec: StudySpec,
    scenarios: Scenarios,
    todo: list[Chunk],
    out: Path | None,
    progress: bool = True,
) -> dict[int, dict[str, Any]]:
    """Submit ``todo`` and write each chunk to ``out`` as it finishes (``out`` None: return them).

    A UserError in a chunk (a factor combination that is no rig) cancels the
    rest and is raised here. A chunk whose future the cluster cancels without
    being asked (distributed does that when the worker holding a finished result
    dies while the client gathers it: "FutureCancelledError: … cancelled for
    reason: unknown") is submitted again under a new key, up to
    :data:`RESUBMITS` times; its scenarios are deterministic, so nothing changes.
    """
    from distributed import as_completed
    from distributed.client import FutureCancelledError
    from tqdm import tqdm

    core = client.scatter(core_of(spec, scenarios), broadcast=True)
    by_key: dict[str, Chunk] = {}
    futures: list[Any] = []

    def submit(chunk: Chunk, suffix: str = "") -> Any:
        key = f"rwp-{spec.digest}-chunk-{chunk.index}{suffix}"
        by_key[key] = chunk
        futures.append(client.submit(run_chunk, core, chunk_input(scenarios, chunk), key=key))
        return futures[-1]

    for chunk in todo:
        submit(chunk)
    resubmitted: dict[int, int] = {}
    kept: dict[int, dict[str, Any]] = {}
    total = sum(len(c.rows) for c in todo)
    with tqdm(total=total, unit="scen", disable=not progress, file=sys.stderr) as bar:
        try:
            finished = as_completed(futures)
            for future in finished:
                chunk = by_key[future.key]
                try:
                    figures = future.result()
                except FutureCancelledError:
                    again = resubmitted.get(chunk.index, 0) + 1
                    if again > RESUBMITS:
                        raise
                    resubmitted[chunk.index] = again
                    _log.warning("chunk %d was cancelled by the cluster (a lost worker); "
                                 "submitting it again (%d of %d)", chunk.index, again, RESUBMITS)
                    finished.add(submit(chunk, f"-again-{again}"))
                    continue
                if out is None:
                    kept[chunk.index] = figures
                else:
                    store.write_chunk(
                        out, chunk.index, store.chunk_table(scenarios, chunk, figures)
                    )
                future.release()
                bar.update(len(chunk.rows))
        except BaseException:
            client.cancel(futures)
            raise
    return kept
