"""``rwp-twin bench loop``: timing of the real-time loop, figures only.

Three cases, each run ``--repeats`` times in fresh processes, medians reported:

- ``bare``: the scheduler alone (sleep-then-spin to each deadline, no work) in
  a process of its own at the same priority: the floor this machine allows,
  and the baseline of the ratios;
- ``alone``: the full pipeline in a loop process (simulated plant, encoders,
  ``homd-bias`` estimator, LQR, supervisor, telemetry ring, command channel);
- ``with_reader``: the same while another process attaches as a client and
  copies the last 5 s of telemetry out of the ring 30 times a second, as the
  dashboard does.

Lateness is the wake-up time minus the deadline; an overrun is a deadline
skipped because a tick could not start within its period.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.process import LoopSpec, start_loop_process
from rwp_twin.runtime.scheduler import validate_rate
from rwp_twin.runtime.tunables import Tunables

CASES = ("bare", "alone", "with_reader")
_FIGURES = ("p50", "p99", "p999", "max")
RATIO_FLOOR_US = 1.0
"""Ratios compare values floored at 1 µs: a spinning loop's sub-µs lateness is just the clock
being read, and 0.1 µs against 0.1 µs says nothing."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``loop`` target."""
    parser = targets.add_parser("loop", help="real-time loop lateness, alone and with a reader")
    add_params_options(parser)
    add = parser.add_argument
    add("--rate", type=float, default=1000.0, metavar="HZ", help="loop rate (default 1000)")
    add("--duration", type=float, default=10.0, metavar="S", help="seconds per run (default 10)")
    add("--repeats", type=int, default=3, help="runs of each case (default 3)")
    add("--cases", default=",".join(CASES), help=f"comma-separated subset of {','.join(CASES)}")
    add("--rt-priority", type=int, default=50, metavar="N", help="SCHED_FIFO priority; 0: none")
    add("--json", metavar="PATH", help="also write the figures as JSON")
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> list[str]:
    try:
        validate_rate(args.rate)
    except ValueError as exc:
        raise UserError(f"--rate: {exc}") from None
    if not (args.duration >= 1.0):
        raise UserError(f"--duration: at least 1 s, got {args.duration!r}")
    if args.repeats < 1:
        raise UserError(f"--repeats: must be >= 1, got {args.repeats!r}")
    if not (0 <= args.rt_priority <= 99):
        raise UserError(f"--rt-priority: must be 0–99, got {args.rt_priority!r}")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown or not cases:
        expected = ", ".join(CASES)
        raise UserError(f"--cases: unknown case {unknown[:1]} (expected some of {expected})")
    return cases


def _worker(*argv: str) -> dict[str, Any]:
    """Run a worker of :mod:`rwp_twin.bench.loop_workers`; its JSON result."""
    out = subprocess.run(
        [sys.executable, "-m", "rwp_twin.bench.loop_workers", *argv],
        capture_output=True, text=True, check=False,
    )
    if out.returncode != 0:
        raise UserError(f"bench worker {argv[0]} failed: {out.stderr.strip()[-400:]}")
    return json.loads(out.stdout)


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _pipeline_run(params: Params, args: argparse.Namespace, reader: bool, tag: str) -> dict:
    """One run of the full loop in its own process; timing over ``--duration`` once ready."""
    config = LoopConfig(rate=args.rate, rt_priority=args.rt_priority, ring_seconds=20.0)
    spec = LoopSpec(
        params,
        Tunables.defaults(params, sensor_bias=0.005),
        config,
        name=f"bench-{os.getpid()}-{tag}",
        backend_options={"theta0": 0.02, "rng_seed": 1},
    )
    with start_loop_process(spec) as loop, loop.client() as client:
        reading = None
        if reader:
            reading = subprocess.Popen(
                [sys.executable, "-m", "rwp_twin.bench.loop_workers", "reader", spec.name,
                 str(2 * args.duration + 60)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )
            assert reading.stdout is not None and reading.stdin is not None
            if reading.stdout.readline().strip() != "ready":
                raise UserError("bench reader could not attach to the loop")
        client.request("timing", reset=True)  # the window starts now, start-up excluded
        time.sleep(0.1 * args.duration)
        rss_early = _rss_kb(loop.pid)
        time.sleep(0.9 * args.duration)
        timing = client.request("timing")
        status = client.status()
        rss_end = _rss_kb(loop.pid)
        if reading is not None:
            out, _ = reading.communicate("stop\n", timeout=30)
            timing["reader"] = json.loads(out)
    timing["mode_at_end"] = status["mode"]
    timing["scheduling"] = status["realtime"]
    timing["rss_kb"] = {"at_10_percent": rss_early, "at_end": rss_end}
    return timing


def _figures(timing: dict[str, Any]) -> dict[str, Any]:
    late = timing["lateness_us"]
    return {
        **{f"lateness_{k}_us": late[k] for k in _FIGURES},
        "overruns": timing["overruns"],
        "late_ticks": timing["late_ticks"],
        "ticks": timing["ticks"],
        "compute_p50_us": timing["compute_us"]["p50"],
        "compute_p99_us": timing["compute_us"]["p99"],
    }


def run(args: argparse.Namespace) -> int:
    """Run the cases and print medians and ratios against the bare scheduler."""
    cases = _check(args)
    params = params_from_args(args)
    results: dict[str, Any] = {}
    for case in cases:
        runs = []
        for repeat in range(args.repeats):
            if case == "bare":
                timing = _worker("bare", str(args.rate), str(args.duration), str(args.rt_priority))
            else:
                timing = _pipeline_run(params, args, case == "with_reader", f"{case}{repeat}")
            runs.append({"figures": _figures(timing), "timing": timing})
        medians = {
            key: statistics.median(r["figures"][key] for r in runs) for key in runs[0]["figures"]
        }
        results[case] = {"median": medians, "runs": runs}
        print(_line(case, medians), flush=True)
    if "bare" in results:
        base = results["bare"]["median"]
        for case in results:
            ratios = {
                f"lateness_{k}": max(results[case]["median"][f"lateness_{k}_us"], RATIO_FLOOR_US)
                / max(base[f"lateness_{k}_us"], RATIO_FLOOR_US)
                for k in _FIGURES
            }
            results[case]["ratio_to_bare"] = ratios
            if case != "bare":
                print(f"{case:<12} ÷ bare: " + "  ".join(
                    f"{k.removeprefix('lateness_')} ×{v:.1f}" for k, v in ratios.items()
                ))
    report = {
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "repeats": args.repeats,
        "rt_priority": args.rt_priority,
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "cases": results,
    }
    if args.json:
        write_json(args.json, report)
    return 0


def _line(case: str, m: dict[str, Any]) -> str:
    return (
        f"{case:<12} lateness µs p50 {m['lateness_p50_us']:7.1f}  p99 {m['lateness_p99_us']:7.1f}"
        f"  p99.9 {m['lateness_p999_us']:7.1f}  max {m['lateness_max_us']:8.1f}  "
        f"overruns {m['overruns']:g}  compute p50 {m['compute_p50_us']:.1f} µs"
    )
