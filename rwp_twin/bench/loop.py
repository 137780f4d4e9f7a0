"""``rwp-twin bench loop``: timing of the real-time loop, figures only.

Each case runs ``--repeats`` times afresh; medians are reported, and ratios
against ``bare``:

- ``bare``: the scheduler alone (sleep-then-spin to each deadline, no work) in
  a process of its own at the same priority: the floor this machine allows,
  and the baseline of the ratios;
- ``alone``: the full pipeline. On ``--backend sim`` in a loop process of its
  own (simulated plant, encoders, ``homd-bias`` estimator, LQR, supervisor,
  telemetry ring, command channel); on ``--backend can --rig FILE`` in this
  process against the rig, or an emulator of it (:mod:`rwp_twin.bench.can_loop`);
- ``with_reader`` (sim): the same while another process attaches as a client
  and copies the last 5 s of telemetry out of the ring 30 times a second, as
  the dashboard does;
- ``garbage``, ``kill``, ``freeze`` (can): fault cases against the emulator,
  see :mod:`rwp_twin.bench.can_loop`.

Lateness is the wake-up time minus the deadline; an overrun is a deadline
skipped because a tick could not start within its period.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rwp_twin.commands import options
from rwp_twin.commands.backend_options import LoopPlant, add_backend_options, loop_plant
from rwp_twin.commands.common import add_params_options, write_json
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.lifetime import child_environment
from rwp_twin.runtime.process import LoopSpec, start_loop_process
from rwp_twin.runtime.tunables import Tunables

CASES = {
    "sim": ("bare", "alone", "with_reader"),
    "can": ("bare", "alone", "garbage", "kill", "freeze"),
}
"""The cases each backend offers."""
DEFAULT_CASES = {"sim": CASES["sim"], "can": ("bare", "alone")}
DEFAULT_GARBAGE = 10_000
"""Malformed frames the emulator injects in the ``garbage`` case."""
DEFAULT_FREEZE = 0.3
"""How long the loop stalls in the ``freeze`` case [s]: six times the emulated watchdog's."""
_FIGURES = ("p50", "p99", "p999", "max")
CLIENT_TIMEOUT = 60.0
"""How long the bench waits for a loop process's reply [s]."""
RATIO_FLOOR_US = 1.0
"""Ratios compare values floored at 1 µs: a spinning loop's sub-µs lateness is just the clock
being read, and 0.1 µs against 0.1 µs says nothing."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``loop`` target."""
    parser = targets.add_parser(
        "loop", help="real-time loop lateness on the simulated plant or a CAN rig"
    )
    add_params_options(parser)
    add_backend_options(parser)
    add = parser.add_argument
    options.add_loop_rate(parser)
    options.add_duration(parser, default=10.0, help="seconds per run, at least 1 (default 10)")
    options.add_repeats(parser, 3, "runs of each case (default 3)")
    add("--cases", help="comma-separated; sim: bare,alone,with_reader (default all); "
        "can: bare,alone (default), garbage, kill, freeze")  # fmt: skip
    options.add_rt_priority(parser)
    options.add_json(parser, help="also write the figures as JSON")
    can = parser.add_argument_group("--backend can")
    can.add_argument("--attach", action="store_true",
                     help="use what already serves the rig's bus instead of starting an emulator")
    can.add_argument("--arm", action="store_true",
                     help="let the bench move real hardware (with --attach or a physical bus)")
    can.add_argument("--garbage", type=int, metavar="N",
                     help=f"malformed frames of the garbage case (default {DEFAULT_GARBAGE})")
    can.add_argument("--freeze", type=float, metavar="S",
                     help=f"loop stall of the freeze case (default {DEFAULT_FREEZE})")  # fmt: skip
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> list[str]:
    if not (args.duration >= 1.0):
        raise UserError(f"--duration: at least 1 s, got {args.duration!r}")
    _check_can_options(args)
    offered = CASES[args.backend]
    if args.cases is None:
        return list(DEFAULT_CASES[args.backend])
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in offered]
    if unknown or not cases:
        problem = f"unknown case {unknown[0]!r}" if unknown else "no case given"
        raise UserError(
            f"--cases: {problem} for --backend {args.backend} "
            f"(expected some of {', '.join(offered)})"
        )
    return cases


def _check_can_options(args: argparse.Namespace) -> None:
    """The CAN cases' options: refused on the simulated plant, defaulted and checked on a rig."""
    if args.backend != "can":
        given = {"--attach": args.attach or None, "--garbage": args.garbage,
                 "--freeze": args.freeze}  # fmt: skip
        for option, value in given.items():
            if value is not None:
                raise UserError(f"{option}: only with --backend can")
        return
    args.garbage = DEFAULT_GARBAGE if args.garbage is None else args.garbage
    args.freeze = DEFAULT_FREEZE if args.freeze is None else args.freeze
    if args.garbage < 1:
        raise UserError(f"--garbage: at least 1 frame, got {args.garbage!r}")
    if not (math.isfinite(args.freeze) and args.freeze > 0):
        raise UserError(f"--freeze: must be a positive number of seconds, got {args.freeze!r}")


def _worker(*argv: str) -> dict[str, Any]:
    """Run a worker of :mod:`rwp_twin.bench.loop_workers`; its JSON result."""
    out = subprocess.run(
        [sys.executable, "-m", "rwp_twin.bench.loop_workers", *argv],
        capture_output=True, text=True, check=False, env=child_environment(),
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
    # The loop answers only once its kernels are loaded, which after a source change means
    # compiled afresh (seconds): a client's default 2 s would give up on a healthy loop.
    with start_loop_process(spec) as loop, loop.client(timeout=CLIENT_TIMEOUT) as client:
        reading = None
        if reader:
            reading = subprocess.Popen(
                [sys.executable, "-m", "rwp_twin.bench.loop_workers", "reader", spec.name,
                 str(2 * args.duration + 60)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                env=child_environment(),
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


def timing_figures(timing: dict[str, Any]) -> dict[str, Any]:
    """The figures of a loop's timing summary that ``bench loop`` reports, flat [µs]."""
    late = timing["lateness_us"]
    return {
        **{f"lateness_{k}_us": late[k] for k in _FIGURES},
        "overruns": timing["overruns"],
        "late_ticks": timing["late_ticks"],
        "ticks": timing["ticks"],
        "compute_p50_us": timing["compute_us"]["p50"],
        "compute_p99_us": timing["compute_us"]["p99"],
    }


def _median(values: list[Any]) -> float | None:
    """Median of the finite numbers among ``values`` (None: a figure no run produced)."""
    numbers = [v for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return statistics.median(numbers) if numbers else None


def _medians(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {key: _median([r["figures"][key] for r in runs]) for key in runs[0]["figures"]}


def _ratio(value: float | None, base: float | None) -> float | None:
    if value is None or base is None:
        return None
    return max(value, RATIO_FLOOR_US) / max(base, RATIO_FLOOR_US)


def _add_ratios(results: dict[str, Any]) -> None:
    """Each case's lateness medians against the bare scheduler's, printed and stored."""
    if "bare" not in results:
        return
    base = results["bare"]["median"]
    for case, result in results.items():
        result["ratio_to_bare"] = ratios = {
            f"lateness_{k}": _ratio(result["median"][f"lateness_{k}_us"], base[f"lateness_{k}_us"])
            for k in _FIGURES
        }
        if case != "bare":
            print(f"{case:<12} ÷ bare: " + "  ".join(
                f"{k.removeprefix('lateness_')} ×{v:.1f}" for k, v in ratios.items()
                if v is not None
            ))  # fmt: skip


def _sim_case(plant: LoopPlant, args: argparse.Namespace, case: str, repeat: int) -> dict:
    if case == "bare":
        timing = _worker("bare", str(args.rate), str(args.duration), str(args.rt_priority))
    else:
        timing = _pipeline_run(plant.params, args, case == "with_reader", f"{case}{repeat}")
    return {"figures": timing_figures(timing), "timing": timing}


def _can_case(plant: LoopPlant, args: argparse.Namespace, case: str, repeat: int) -> dict:
    from rwp_twin.bench import can_loop  # the CAN stack loads only for a rig

    assert plant.rig is not None
    if case == "bare":
        return _sim_case(plant, args, case, repeat)
    return can_loop.run_case(plant.rig, args, case)


def run(args: argparse.Namespace) -> int:
    """Run the cases and print medians and ratios against the bare scheduler."""
    cases = _check(args)
    plant = loop_plant(args)
    report: dict[str, Any] = {"backend": args.backend, "parameters": plant.source}
    if plant.rig is not None:
        from rwp_twin.bench import can_loop

        can_loop.check_cases(plant.rig, args, cases)
        report["rig"] = str(plant.rig.path)
        report["served_by"] = can_loop.served_by(plant.rig, args)
        print(f"rig {plant.rig.path}: {report['served_by']}", flush=True)
    measure = _can_case if plant.rig is not None else _sim_case
    results: dict[str, Any] = {}
    for case in cases:
        runs = [measure(plant, args, case, repeat) for repeat in range(args.repeats)]
        medians = _medians(runs)
        results[case] = {"median": medians, "runs": runs}
        print(_line(case, medians), flush=True)
        if plant.rig is not None and case != "bare":
            print(can_loop.line(case, medians, runs), flush=True)
    _add_ratios(results)
    if "garbage" in results and "alone" in results:
        ratio = _ratio(results["garbage"]["median"]["lateness_p99_us"],
                       results["alone"]["median"]["lateness_p99_us"])  # fmt: skip
        results["garbage"]["lateness_p99_ratio_to_alone"] = ratio
        print(f"{'garbage':<12} ÷ alone: p99 ×{_fmt(ratio, '.1f')}", flush=True)
    report.update({
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "repeats": args.repeats,
        "rt_priority": args.rt_priority,
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "cases": results,
    })  # fmt: skip
    if args.json:
        write_json(args.json, report)
    return 0


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _line(case: str, m: dict[str, Any]) -> str:
    return (
        f"{case:<12} lateness µs p50 {_fmt(m['lateness_p50_us'], '7.1f')}  "
        f"p99 {_fmt(m['lateness_p99_us'], '7.1f')}  p99.9 {_fmt(m['lateness_p999_us'], '7.1f')}  "
        f"max {_fmt(m['lateness_max_us'], '8.1f')}  overruns {_fmt(m['overruns'], 'g')}  "
        f"compute p50 {_fmt(m['compute_p50_us'], '.1f')} µs"
    )
