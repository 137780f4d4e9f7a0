"""``rwp-twin bench sweep``: Dask study throughput against the bare batch kernel, same run.

The study is a robustness Monte Carlo on the rig preset (initial tilt, encoder
bias and noise, ±10 % error of the torque constant and the pendulum mass,
homd-bias, LQR designed on the nominal model). Measured in one process,
``--repeats`` times in alternation (batch, Dask, batch, Dask, …) so that a load
that changes during the run weighs on both halves alike; the medians and their
ratio are reported:

1. the bare batch kernel: one :func:`rwp_twin.sim.batch.run_batch` call over all
   scenarios on ``--workers`` numba threads (the per-scenario parameter sets,
   estimators and controllers are built before the clock starts);
2. the same scenarios as a study: chunks as Dask tasks on a ``LocalCluster``
   of ``--workers`` processes with one thread each, every chunk written to
   Parquet, from the first submission to the last chunk written. The cluster
   is started and each worker has loaded the compiled kernels before the
   clock starts (reported separately: that cost is paid once per study).

Both give the same figures for every scenario (checked and reported).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numba
import numpy as np

from rwp_twin.commands import options
from rwp_twin.commands.common import write_json


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` target."""
    parser = targets.add_parser("sweep", help="Dask study throughput vs the bare batch kernel")
    add = parser.add_argument
    add("--scenarios", type=int, default=20_000, help="Monte Carlo draws (default 20000)")
    options.add_duration(parser, default=2.0, help="horizon (default 2 s)")
    options.add_simulated_rate(parser)
    add("--workers", type=int, default=2, help="Dask workers and batch threads (default 2)")
    add("--chunk-size", type=int, help="scenarios per task (default: about 10^6 steps)")
    options.add_repeats(parser, 3, "alternating runs of each half (default 3)")
    options.add_json(parser, help="write the figures as JSON")
    parser.set_defaults(func=run)


def bench_spec_data(scenarios: int, duration: float, rate: float, chunk: int | None) -> dict:
    """The benchmark study as parsed TOML."""
    study: dict[str, Any] = {
        "name": "bench-sweep",
        "preset": "rig",
        "seed": 1,
        "draws": scenarios,
        "duration": duration,
    }
    if chunk:
        study["chunk_size"] = chunk
    return {
        "study": study,
        "success": {"steady_window": min(1.0, duration)},
        "factors": {
            "rate": rate,
            "estimator": "homd-bias",
            "theta0": {"uniform": [-0.08, 0.08]},
            "sensors.pendulum_bias": {"uniform": [-0.01, 0.01]},
            "sensors.noise_std": {"uniform": [0.0, 1e-4]},
            "error.motor.torque_constant": {"uniform": [-0.1, 0.1]},
            "error.pendulum.mass": {"uniform": [-0.1, 0.1]},
        },
    }


def run(args: argparse.Namespace) -> int:
    """Measure and print; exit status 0."""
    from rwp_twin.sim.batch import run_batch
    from rwp_twin.studies.chunk import batch_arguments, judge
    from rwp_twin.studies.dask_run import (
        chunk_input,
        core_of,
        dask_client,
        load_kernels,
        run_chunks,
    )
    from rwp_twin.studies.expand import Chunk, chunks, expand
    from rwp_twin.studies.spec import parse_spec
    from rwp_twin.studies.store import merge

    options.check_counts(args, "scenarios", "workers")
    data = bench_spec_data(args.scenarios, args.duration, args.rate, args.chunk_size)
    spec = parse_spec(data, "<bench sweep>", Path.cwd())
    scenarios = expand(spec)
    plan = chunks(spec, scenarios)
    steps = max(1, round(args.duration * args.rate))
    total_steps = steps * len(scenarios)
    print(
        f"{len(scenarios)} scenarios x {steps} samples = {total_steps:.3g} scenario-steps, "
        f"{len(plan)} chunks, {args.workers} workers, {args.repeats} alternating runs; "
        f"load average {os.getloadavg()[0]:.2f} at start"
    )
    everything = Chunk(index=0, rows=scenarios.scenario)
    arguments = batch_arguments(core_of(spec, scenarios), chunk_input(scenarios, everything))
    params = arguments.pop("params")
    threads = numba.get_num_threads()
    available = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at import

    def bare_batch() -> tuple[float, Any]:
        numba.set_num_threads(min(args.workers, available))
        try:
            start = time.perf_counter()
            result = run_batch(params, **arguments)
            return time.perf_counter() - start, result
        finally:
            numba.set_num_threads(threads)

    numba.set_num_threads(min(args.workers, available))
    try:
        run_batch(params[:4], **_first(arguments, 4))  # load the compiled kernel
    finally:
        numba.set_num_threads(threads)
    expected: dict[str, np.ndarray] | None = None
    batch_times: list[float] = []
    dask_times: list[float] = []
    identical = True
    start = time.perf_counter()
    with dask_client(None, args.workers) as client:
        load_kernels(client, spec, scenarios)
        ready = time.perf_counter() - start
        for repeat in range(args.repeats):
            seconds, direct = bare_batch()
            batch_times.append(seconds)
            if expected is None:
                expected = judge(direct, spec.success)
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp)
                (out / "chunks").mkdir()
                start = time.perf_counter()
                run_chunks(client, spec, scenarios, plan, out, progress=False)
                dask_times.append(time.perf_counter() - start)
                table = merge(out, plan, spec.digest)
                for name in ("success", "max_abs_theta", "rms_current"):
                    identical &= bool(np.array_equal(table.column(name).to_numpy(),
                                                     expected[name]))
            print(
                f"run {repeat + 1}: batch kernel {args.workers} threads {batch_times[-1]:.2f} s, "
                f"Dask {args.workers} workers {dask_times[-1]:.2f} s, "
                f"ratio {batch_times[-1] / dask_times[-1]:.3f}; load average "
                f"{os.getloadavg()[0]:.2f}"
            )
    batch_seconds = float(np.median(batch_times))
    dask_seconds = float(np.median(dask_times))
    batch_rate = total_steps / batch_seconds
    dask_rate = total_steps / dask_seconds
    print(
        f"medians: batch kernel {batch_rate:.3g} scenario-steps/s ({batch_seconds:.2f} s), "
        f"Dask LocalCluster {dask_rate:.3g} scenario-steps/s ({dask_seconds:.2f} s; cluster "
        f"start and kernel load {ready:.1f} s, not counted)"
    )
    print(
        f"ratio {dask_rate / batch_rate:.3f}; identical figures: {identical}; load average "
        f"{os.getloadavg()[0]:.2f} at end"
    )
    if args.json:
        write_json(
            args.json,
            {
                "scenarios": len(scenarios),
                "batch_scenario_steps_per_s": batch_rate,
                "dask_scenario_steps_per_s": dask_rate,
                "ratio": dask_rate / batch_rate,
                "steps_per_scenario": steps,
                "workers": args.workers,
                "chunks": len(plan),
                "repeats": args.repeats,
                "batch_seconds": batch_times,
                "dask_seconds": dask_times,
                "cluster_ready_seconds": ready,
                "identical": identical,
                "load_average": os.getloadavg()[0],
                "measured_at": datetime.now(UTC).isoformat(timespec="seconds"),
            },
        )
    return 0


def _first(arguments: dict[str, Any], n: int) -> dict[str, Any]:
    cut = {}
    for key, value in arguments.items():
        if isinstance(value, list | np.ndarray) and np.ndim(value) > 0 and len(value) > n:
            cut[key] = value[:n]
        else:
            cut[key] = value
    return cut
