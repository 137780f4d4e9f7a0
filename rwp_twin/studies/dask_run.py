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
import logging
import os
import signal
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
NO_HTTP_ROUTES: dict[str, list[str]] = {
    "distributed.scheduler.http.routes": [],
    "distributed.worker.http.routes": [],
}
"""Dask configuration of the local cluster's HTTP servers: no page at all. By default they
serve, without any authentication, the scheduler's worker and task pages (/info, /json),
Prometheus metrics and health checks of the study to every local account."""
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


def scheduler_security(
    scheduler: str,
    ca_file: str | None = None,
    cert: str | None = None,
    key: str | None = None,
    insecure: bool = False,
) -> Any:
    """The ``distributed.Security`` to reach ``scheduler`` with, or None for plain tcp.

    A ``tls://`` scheduler takes the client credentials given (PEM files, as
    ``dask scheduler --tls-ca-file/--tls-cert/--tls-key`` spell them) or, when none are,
    those of the Dask configuration (``distributed.comm.tls.ca-file``,
    ``distributed.comm.tls.client.cert`` / ``.key``). A plain ``tcp://`` scheduler
    authenticates nobody: any account that reaches its port runs code on its workers and,
    through the results, in this client; it is refused unless ``insecure``.
    """
    from distributed.security import Security

    scheme = scheduler.split("://", 1)[0] if "://" in scheduler else "tcp"
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    if scheme != "tls":
        if any(given.values()):
            raise UserError(f"--scheduler {scheduler}: TLS credentials need a tls:// address")
        if scheme in ("tcp", "ws") and not insecure:
            raise UserError(
                f"--scheduler {scheduler}: plain {scheme} authenticates nobody (any account "
                "that reaches the port runs code as the workers' user); use a tls:// scheduler "
                "with --tls-ca-file/--tls-cert/--tls-key (docs/sweeps.md), or pass --insecure "
                "on a network and machines that are yours alone"
            )
        return None
    for option, path in given.items():
        if path is not None and not Path(path).is_file():
            raise UserError(f"{option} {path}: no such file")
    if ca_file is None and cert is None:
        security = Security(require_encryption=True)  # from the Dask configuration
        tls = security.get_tls_config_for_role("client")
        if not tls.get("ca_file") or not tls.get("cert"):
            raise UserError(
                f"--scheduler {scheduler}: give --tls-ca-file and --tls-cert (and --tls-key), "
                "or set distributed.comm.tls in the Dask configuration"
            )
        return security
    if ca_file is None or cert is None:
        raise UserError(f"--scheduler {scheduler}: give both --tls-ca-file and --tls-cert")
    return Security(
        tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key, require_encryption=True
    )


def local_workers(workers: int | None) -> int:
    """Worker processes of a local cluster: ``workers``, at most one per core (more only
    share the cores and each loads the compiled kernels again); a warning says so."""
    cores = os.cpu_count() or 1
    if workers is None:
        return cores
    if workers > cores:
        _warn(f"--workers {workers} is more than the {cores} cores here; starting {cores}")
        return cores
    return workers


def _warn(message: str) -> None:
    print(f"rwp-twin sweep: warning: {message}", file=sys.stderr)


@contextlib.contextmanager
def dask_client(
    scheduler: str | None = None, workers: int | None = None, security: Any = None
) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` with ``security`` (waiting for
    ``workers`` to join, if given) or to a new ``LocalCluster`` of ``workers`` processes.

    The local cluster's scheduler, nannies and workers speak TLS only, with a key and a
    self-signed certificate made for this cluster and kept in memory
    (``LocalCluster(security=True)``): a connection without them, or with another
    cluster's, is refused, so no other account on this machine can run code through
    it. Its diagnostics dashboard (Bokeh) is not started, and the plain-HTTP server that
    distributed starts on every scheduler and worker all the same serves no page
    (:data:`NO_HTTP_ROUTES`).
    """
    import dask
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT, security=security)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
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
    count = local_workers(workers)
    # The nannies copy the configuration at their start, so a worker restarted later
    # (after a crash) serves no page either.
    with dask.config.set(NO_HTTP_ROUTES):
        cluster = LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            security=True,
            env=WORKER_ENV,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )
    with cluster, Client(cluster) as client:
        try:
            yield client
        except KeyboardInterrupt:
            # The scheduler then reports the killed workers' keys to a closing client and
            # logs the closed connection as CRITICAL with a traceback: not news to the user.
            for name in list(logging.root.manager.loggerDict):
                if name.startswith("distributed"):
                    logging.getLogger(name).setLevel(logging.CRITICAL + 1)
            _kill_workers(cluster)
            raise


def _kill_workers(cluster: Any) -> None:
    """SIGKILL the local cluster's worker processes (Ctrl-C): a closing nanny waits for its
    worker to finish the chunk it computes, seconds under load; nothing of theirs is kept."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        nanny.auto_restart = False
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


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
    security: Any = None,
    resume: bool = False,
    progress: bool = True,
) -> StudyRun:
    """Expand, chunk, run every chunk not yet written, merge into ``results.parquet`` and
    ``summary.csv`` (the plots: :func:`rwp_twin.studies.report.draw_report`)."""
    scenarios = expand(spec)
    plan = chunks(spec, scenarios)
    info = store.manifest(spec, scenarios, len(plan))
    resumed = store.prepare(out, spec, spec_text, info, resume, spec.inputs)
    done: set[int] = set()
    if resumed:
        # Every chunk file is checked before anything runs: a file that is not whole, not
        # this study's or not this chunk's is named and its chunk run again.
        done, problems = store.verified_chunks(out, plan, spec.digest)
        for problem in store.remove_partial_files(out) + problems:
            _warn(problem)
        if progress:
            print(
                f"{out}: resuming this study ({len(done)} of {len(plan)} chunks written)",
                file=sys.stderr,
            )
    todo = [c for c in plan if c.index not in done]
    steps = steps_per_scenario(spec, scenarios)
    dashboard = None
    start = time.perf_counter()
    if todo:
        with dask_client(scheduler, workers, security) as client:
            # The local cluster serves no dashboard (dask_client); a shared one may.
            dashboard = dashboard_link(client) if scheduler is not None else None
            if dashboard and progress:
                print(f"Dask dashboard: {dashboard}", file=sys.stderr)
            start = time.perf_counter()
            run_chunks(client, spec, scenarios, todo, out, progress)
    seconds = time.perf_counter() - start
    store.merge(out, plan, spec.digest)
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

    # A key of its own (hash=False), not the content's: scattering the same data again under
    # the same key while the previous call's future is being released makes the scheduler
    # cancel the new chunks for "lost dependencies" (dask/distributed#3703), and every
    # resubmission with it (`bench sweep`'s second run in one client did in CI).
    core = client.scatter(core_of(spec, scenarios), broadcast=True, hash=False)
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
                        out, chunk.index, store.chunk_table(scenarios, chunk, figures, spec.digest)
                    )
                future.release()
                bar.update(len(chunk.rows))
        except KeyboardInterrupt:
            # No cancel message per future (thousands of them took over a minute): closing
            # the client releases them all, and a local cluster is stopped as a whole.
            raise
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            core.release()  # the workers' copies go now, failed or not, not at garbage collection
    return kept
