"""Studies on real Dask clusters: a LocalCluster of two workers, and a scheduler plus two workers
started as separate ``dask scheduler`` / ``dask worker`` processes on 127.0.0.1 over TLS (with
credentials made for the test, as a shared cluster's operator would hand them out).

Every run is compared, scenario by scenario, with the same scenarios run in this process by the
batch kernel directly; kills of a worker or of the client must not change the final table.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from rwp_twin.cli import main
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.estimators import make_estimator
from rwp_twin.params import rig
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.metrics import Tolerances
from rwp_twin.studies.chunk import RESULT_COLUMNS, run_chunk
from rwp_twin.studies.dask_run import WORKER_ENV, chunk_input, core_of, dask_client, run_study
from rwp_twin.studies.expand import Chunk, expand
from rwp_twin.studies.spec import load_spec
from tests.runtime_helpers import wait_for

SPEC = """
[study]
name = "cluster-test"
preset = "rig"
seed = 11
draws = 60
duration = 1.0
chunk_size = 30

[success]
steady_window = 0.5
max_wheel_speed = 60

[factors]
rate = 1000
theta0 = { grid = [0.03, 0.09] }
"lqr.r" = { grid = [0.5, 1.0] }
"sensors.noise_std" = { uniform = [0.0, 1e-4] }
"error.motor.torque_constant" = { uniform = [-0.1, 0.1] }
"""
# 240 scenarios × 1000 samples in 8 chunks of 30; the kill tests cut the same study into 40
# chunks of 6 (~5 ms of one core each when quiet), so a kill lands between chunks on a quiet
# machine as on a loaded one, and the table must still equal the one-chunk reference.
CHUNKS = 8
KILL_CHUNKS = 40
FACTOR_COLUMNS = ("theta0", "lqr.r", "sensors.noise_std", "error.motor.torque_constant")
CLUSTER_TIMEOUT = 600.0
"""Generous: on a 2-core machine at load average 25 a fresh worker needed minutes to load
the compiled kernels."""


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "cluster.toml"
    path.write_text(SPEC, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def kill_spec_path(spec_path) -> Path:
    path = spec_path.with_name("cluster-small-chunks.toml")
    path.write_text(SPEC.replace("chunk_size = 30", "chunk_size = 6"), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(spec_path) -> dict[str, np.ndarray]:
    """Every scenario in one direct batch call in this process."""
    spec = load_spec(spec_path)
    scenarios = expand(spec)
    everything = Chunk(index=0, rows=scenarios.scenario)
    figures = run_chunk(core_of(spec, scenarios), chunk_input(scenarios, everything), None)
    figures.update({name: scenarios.values[name] for name in FACTOR_COLUMNS})
    figures["noise_seed"] = scenarios.noise_seed
    return figures


def assert_equals_reference(out: Path, reference: dict[str, np.ndarray]) -> None:
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == len(reference["scenario"]) == 240
    for name in ("scenario", "noise_seed", *FACTOR_COLUMNS, *RESULT_COLUMNS):
        column = table.column(name).to_numpy()
        assert np.array_equal(column, reference[name], equal_nan=column.dtype.kind == "f"), name


def test_the_study_has_successes_and_failures(reference):
    # Otherwise the comparisons below could not tell a wrong criterion from a right one.
    assert 0.2 < reference["success"].mean() < 0.9


def test_scenarios_match_hand_built_batch_runs(spec_path, reference):
    """The factor semantics, checked against run_batch called without the studies package."""
    spec = load_spec(spec_path)
    base = rig()
    tolerances = Tolerances(steady_window=0.5)
    for i in (0, 7, 150, 239):
        r = reference["lqr.r"][i]
        error = reference["error.motor.torque_constant"][i]
        plant = dataclasses.replace(
            base,
            motor=dataclasses.replace(base.motor, torque_constant=0.0369 * (1 + error)),
            sensors=dataclasses.replace(base.sensors, noise_std=reference["sensors.noise_std"][i]),
        )
        result = run_batch(
            plant,
            theta0=reference["theta0"][i],
            estimator=make_estimator("homd-bias", base, 1e-3),
            controller=ControllerConfig.from_params(base, Q=[0.9, 0.6, 0.6], R=r, dt=1e-3),
            rate=1000,
            duration=spec.duration,
            tolerances=tolerances,
            noise_seeds=reference["noise_seed"][i : i + 1],
        )
        assert result.max_abs_theta[0] == reference["max_abs_theta"][i]
        assert result.rms_current[0] == reference["rms_current"][i]
        assert result.max_wheel_speed[0] == reference["max_wheel_speed"][i]
        wanted = result.success[0] and result.max_wheel_speed[0] <= 60
        assert reference["success"][i] == wanted


@pytest.fixture(scope="module")
def local_client() -> Iterator[object]:
    with dask_client(None, 2) as client:
        client.wait_for_workers(2, timeout=CLUSTER_TIMEOUT)
        yield client


def test_local_cluster_of_two_workers_gives_the_direct_results_for_any_chunking(
    spec_path, reference, local_client, tmp_path
):
    spec = load_spec(spec_path)
    address = local_client.scheduler.address
    text = spec_path.read_text(encoding="utf-8")
    run = run_study(spec, text, tmp_path / "a", scheduler=address, workers=2,
                    security=local_client.security, progress=False)
    assert (run.scenarios, run.chunks, run.chunks_run) == (240, CHUNKS, CHUNKS)
    assert_equals_reference(tmp_path / "a", reference)
    info = json.loads((tmp_path / "a" / "study.json").read_text())
    assert info["digest"] == spec.digest and info["scenarios"] == 240
    # The plots are redrawn from the Parquet files alone.
    for png in (tmp_path / "a" / "plots").glob("*.png"):
        png.unlink()
    (tmp_path / "a" / "summary.csv").unlink()
    assert main(["sweep", "--report", str(tmp_path / "a")]) == 0
    assert {p.name for p in (tmp_path / "a" / "plots").glob("*.png")} == {
        "success.png",
        "heatmaps.png",
    }
    summary = (tmp_path / "a" / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("grid_point,theta0,lqr.r,scenarios,success_rate")
    assert len(summary) == 1 + 4


def test_report_of_a_folder_without_a_study_is_one_line(tmp_path, capsys):
    assert main(["sweep", "--report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"rwp-twin sweep: error: {tmp_path}: no finished study here (study.json missing)"
    ]


def _env() -> dict[str, str]:
    return {**os.environ, **WORKER_ENV, "PYTHONUNBUFFERED": "1"}


def _start(args: list[str], log: Path) -> subprocess.Popen:
    # Own session: the whole process group (nanny and worker) can be killed at once.
    return subprocess.Popen(
        args, stdout=log.open("w"), stderr=subprocess.STDOUT, env=_env(), start_new_session=True
    )


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=15)


def _scheduler_address(path: Path) -> str | None:
    # The scheduler writes the file in place: it can exist and still be empty or partial.
    try:
        return json.loads(path.read_text())["address"]
    except (FileNotFoundError, ValueError, KeyError):
        return None


def _credentials(folder: Path) -> list[str]:
    """A key and a self-signed certificate (also the CA) for one cluster, as PEM files only
    this user can read; the TLS options of ``dask scheduler``, ``dask worker`` and
    ``rwp-twin sweep`` that use them."""
    from distributed.security import Security

    made = Security.temporary()
    files = {"ca.pem": made.tls_ca_file, "key.pem": made.tls_client_key}
    for name, text in files.items():
        path = folder / name
        path.touch(mode=0o600)
        path.write_text(text, encoding="utf-8")
    ca, key = str(folder / "ca.pem"), str(folder / "key.pem")
    return ["--tls-ca-file", ca, "--tls-cert", ca, "--tls-key", key]


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory) -> Iterator[tuple[str, list[subprocess.Popen], list[str]]]:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 over TLS, as on a
    cluster; the scheduler's address and the client's TLS options."""
    folder = tmp_path_factory.mktemp("cluster")
    scheduler_file = folder / "scheduler.json"
    dask = str(Path(sys.executable).with_name("dask"))
    tls = _credentials(folder)
    processes = [
        _start(
            [
                dask,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--protocol",
                "tls",
                *tls,
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
            folder / "scheduler.log",
        )
    ]
    try:
        address = wait_for(
            lambda: _scheduler_address(scheduler_file),
            CLUSTER_TIMEOUT,
            "the dask scheduler's address file",
        )
        for k in range(2):
            processes.append(
                _start(
                    [
                        dask,
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                        "--name",
                        f"w{k}",
                        *tls,
                    ],
                    folder / f"worker{k}.log",
                )
            )
        assert address.startswith("tls://"), address
        yield address, processes, tls
    finally:
        for process in reversed(processes):
            _stop(process)


def _sweep(*args: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "rwp_twin", "sweep", *args, "--quiet"]
    return subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()
    )


def _written(out: Path) -> int:
    return len(list((out / "chunks").glob("chunk-*.parquet")))


@pytest.mark.serial  # kills a process while a study runs (docs/testing.md)
def test_killed_client_then_resume_equals_an_uninterrupted_run(
    kill_spec_path, reference, tls_cluster, tmp_path
):
    address, _, tls = tls_cluster
    out = tmp_path / "out"
    client = _sweep(
        str(kill_spec_path), "--scheduler", address, *tls, "--workers", "2", "--out", str(out)
    )
    try:
        wait_for(
            lambda: _written(out) >= 1 or client.poll() is not None,
            CLUSTER_TIMEOUT,
            "the first chunk file of the study",
        )
        client.send_signal(signal.SIGKILL)
        client.wait(timeout=30)
    finally:
        if client.poll() is None:
            client.kill()
    written = _written(out)
    assert 1 <= written < KILL_CHUNKS, (
        f"{written} of {KILL_CHUNKS} chunks were written when the client was killed: the kill did "
        "not land mid-study (the machine too fast or too slow for these chunk sizes)"
    )
    assert not (out / "results.parquet").exists()
    # SIGKILL runs no handler: the chunk being written may be left as its temporary file,
    # never under a chunk's name (counted above); --resume removes it.
    # The same cluster: a fresh LocalCluster would cost its workers' kernel load again (the
    # LocalCluster path itself is the test above).
    resumed = _sweep(
        str(kill_spec_path), "--scheduler", address, *tls, "--out", str(out), "--resume"
    )
    stdout, stderr = resumed.communicate(timeout=CLUSTER_TIMEOUT)
    assert resumed.returncode == 0, stderr
    assert f"{KILL_CHUNKS} chunks ({written} already written)" in stdout
    assert not list(out.glob("**/.*.tmp")), "a partial file was left behind after --resume"
    assert_equals_reference(out, reference)


@pytest.mark.serial  # kills a worker while a study runs (docs/testing.md)
def test_killed_worker_loses_nothing(kill_spec_path, reference, tls_cluster, tmp_path):
    address, processes, tls = tls_cluster
    out = tmp_path / "out"
    client = _sweep(
        str(kill_spec_path), "--scheduler", address, *tls, "--workers", "2", "--out", str(out)
    )
    try:
        wait_for(
            lambda: _written(out) >= 1 or client.poll() is not None,
            CLUSTER_TIMEOUT,
            "the first chunk file of the study",
        )
        written = _written(out)
        os.killpg(processes[1].pid, signal.SIGKILL)  # worker w0: its nanny and its process
        processes[1].wait(timeout=30)
        stdout, stderr = client.communicate(timeout=CLUSTER_TIMEOUT)
    finally:
        if client.poll() is None:
            client.kill()
    assert written < KILL_CHUNKS, f"all {KILL_CHUNKS} chunks were done before the worker was killed"
    assert client.returncode == 0, stderr
    assert f"{KILL_CHUNKS} chunks" in stdout
    assert_equals_reference(out, reference)


class _CancellingClient:
    """A real client whose cluster cancels the first ``times`` submissions of one chunk
    unasked, as distributed does when the worker holding a finished result dies."""

    def __init__(self, client, chunk: int, times: int) -> None:
        self._client, self._chunk, self._left = client, chunk, times
        self.cancelled: list[str] = []

    def __getattr__(self, name: str):
        return getattr(self._client, name)

    def submit(self, *args, key: str, **kwargs):
        future = self._client.submit(*args, key=key, **kwargs)
        if self._left > 0 and f"-chunk-{self._chunk}" in key:
            self._left -= 1
            self.cancelled.append(key)
            future.cancel()
        return future


@pytest.fixture(scope="module")
def threads_client():
    import dask
    from distributed import Client, LocalCluster

    from rwp_twin.studies.dask_run import NO_HTTP_ROUTES

    # Threads in this process, reached in-process only (inproc://); its HTTP server, which
    # would listen on every interface, serves no page.
    with dask.config.set(NO_HTTP_ROUTES):
        cluster = LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
        )
    with cluster, Client(cluster) as client:
        yield client


def test_a_chunk_the_cluster_cancels_unasked_is_submitted_again(
    spec_path, reference, threads_client
):
    from rwp_twin.studies.dask_run import RESUBMITS, run_chunks
    from rwp_twin.studies.expand import chunks

    spec = load_spec(spec_path)
    scenarios = expand(spec)
    todo = chunks(spec, scenarios)
    client = _CancellingClient(threads_client, chunk=3, times=RESUBMITS)
    kept = run_chunks(client, spec, scenarios, todo, None, progress=False)
    assert len(client.cancelled) == RESUBMITS  # the original and all but the last resubmission
    assert sorted(kept) == [c.index for c in todo]
    for chunk in todo:
        for name in RESULT_COLUMNS:
            column, expected = kept[chunk.index][name], reference[name][chunk.rows]
            assert np.array_equal(column, expected, equal_nan=column.dtype.kind == "f"), name


def test_a_chunk_cancelled_more_often_than_allowed_fails_the_study(
    spec_path, threads_client
):
    from distributed.client import FutureCancelledError

    from rwp_twin.studies.dask_run import RESUBMITS, run_chunks
    from rwp_twin.studies.expand import chunks

    spec = load_spec(spec_path)
    scenarios = expand(spec)
    client = _CancellingClient(threads_client, chunk=0, times=RESUBMITS + 1)
    with pytest.raises(FutureCancelledError):
        run_chunks(client, spec, scenarios, chunks(spec, scenarios), None,
                   progress=False)  # fmt: skip
