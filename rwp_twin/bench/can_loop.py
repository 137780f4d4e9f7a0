"""``rwp-twin bench can``: the twin balancing an emulated ODrive rig in another process.

The emulator (``rwp-twin emulate``) runs in a child process on
``udp_multicast``; this process runs the real loop engine with the
:class:`~rwp_twin.can.backend.CanBackend`. Scenarios, each with a fresh
emulator on its own multicast port:

- ``balance`` at every ``--rates`` value for ``--duration`` seconds;
- ``garbage``: the same at the last rate while the emulator injects
  ``--garbage`` malformed frames; its loop timing is reported as a ratio to
  the clean run at that rate, and every bad frame must be counted;
- ``kill``: the emulator is killed with SIGKILL after 2 s; reported: how long
  after the kill the supervisor declared the feedback stale, against the
  bound of three loop periods plus the stale limit;
- ``freeze``: the loop stalls for ``--freeze`` seconds after 2 s; reported:
  whether the emulated drive's watchdog tripped, how long after its timeout,
  and what the twin said when it woke.

A *stale tick* is a tick whose newest reading is older than one encoder
period plus the time since the previous tick: a frame that should have
arrived had not. Figures only, never pass/fail.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from rwp_twin.can.backend import CanBackend
from rwp_twin.can.dbc import HARDWARE_DIR
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.commands.common import write_json
from rwp_twin.errors import UserError
from rwp_twin.loop import ControlStep
from rwp_twin.runtime.engine import LoopConfig, LoopEngine
from rwp_twin.runtime.scheduler import validate_rate
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare

SCENARIOS = ("balance", "garbage", "kill", "freeze")
FAULT_AT = 2.0
"""When the kill or the freeze happens [s after the loop starts]."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``can`` target."""
    parser = targets.add_parser("can", help="the twin on an emulated ODrive rig over udp_multicast")
    add = parser.add_argument
    add(
        "--rig",
        default=str(HARDWARE_DIR / "emulated-odrive.toml"),
        metavar="FILE",
        help="rig file the emulator serves (default hardware/emulated-odrive.toml)",
    )
    add("--rates", default="500,1000", metavar="HZ,HZ", help="loop rates (default 500,1000)")
    add("--duration", type=float, default=60.0, metavar="S", help="seconds per run (default 60)")
    add("--garbage", type=int, default=10_000, metavar="N", help="malformed frames (10000)")
    add("--freeze", type=float, default=0.3, metavar="S", help="loop stall (default 0.3)")
    add("--scenarios", default=",".join(SCENARIOS), help=f"subset of {','.join(SCENARIOS)}")
    add("--rt-priority", type=int, default=50, metavar="N", help="loop SCHED_FIFO; 0: none")
    add("--json", metavar="PATH", help="also write the figures as JSON")
    parser.set_defaults(func=run)  # fmt: skip


class _Emulator:
    """``rwp-twin emulate`` in a child process on a port of its own."""

    def __init__(self, rig: Rig, *options: str) -> None:
        self.port = random.Random(time.time_ns()).randrange(40_000, 60_000)
        self.rig = dataclasses.replace(
            rig, bus=dataclasses.replace(rig.bus, options={"port": self.port})
        )
        self.json = Path(tempfile.mkstemp(prefix="rwp-emulate-", suffix=".json")[1])
        command = [
            sys.executable, "-m", "rwp_twin", "emulate", "--rig", str(rig.path),
            "--port", str(self.port), "--torques-period", "0.001", "--seed", "1",
            "--json", str(self.json), *options,
        ]  # fmt: skip
        self.process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def finish(self) -> dict[str, Any] | None:
        """Stop it and return its summary (None if it was killed)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        self.process.communicate(timeout=20)
        try:
            return json.loads(self.json.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        finally:
            self.json.unlink(missing_ok=True)


class _FreezeOnce:
    """A backend that stalls the loop once, as a frozen twin would."""

    def __init__(self, backend: CanBackend, at: float, stall: float) -> None:
        self._backend, self._at, self._stall = backend, at, stall
        self.frozen_at: float | None = None

    def poll(self, now: float) -> None:
        if self.frozen_at is None and now >= self._at:
            self.frozen_at = time.monotonic()
            time.sleep(self._stall)
        self._backend.poll(time.monotonic() if self.frozen_at else now)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._backend, name)


def _engine(rig: Rig, rate: float, duration: float, priority: int) -> tuple[LoopEngine, Any]:
    params = rig.params
    # Compile the loop's kernels before anything is armed: a first tick that compiles
    # would otherwise stall the drive's watchdog.
    ControlStep(params, "homd-bias", dt=1.0 / rate).tick(0.0, 0.0, 0.0)
    backend = CanBackend(rig, wait=False)
    backend.wait_for_feedback(30.0)
    limits = SafetyLimits.for_params(params, **backend.safety_overrides())
    config = LoopConfig(rate=rate, duration=duration, limits=limits, rt_priority=priority)
    prepared = prepare(Tunables.defaults(params), params, 1.0 / rate)
    return LoopEngine(params, backend, prepared, config), backend


def _figures(summary: dict[str, Any], emulator: dict[str, Any] | None) -> dict[str, Any]:
    backend, timing = summary["backend"], summary["timing"]
    ticks = max(summary["ticks"], 1)
    events = [e for e in summary["safety_events"] if e["what"] != "zero current on exit"]
    return {
        "ticks": summary["ticks"],
        "stale_ticks": backend["late_polls"],
        "stale_fraction": backend["late_polls"] / ticks,
        "feedback_age_us": backend["feedback_age_us"],
        "round_trip_us": backend["round_trip_us"],
        "lateness_us": timing["lateness_us"],
        "late_ticks": timing["late_ticks"],
        "overruns": timing["overruns"],
        "events": [f"{e['what']}: {e['reason']}" for e in events],
        "error": summary["error"],
        "final_theta": (summary["final"]["measured"] or {}).get("theta"),
        "frames": backend["frames"],
        "emulator": None if emulator is None else {
            k: emulator[k] for k in ("encoder_skipped", "watchdog_trips", "watchdog_overshoot_s",
                                     "garbage_sent", "axes", "realtime")
        },
    }  # fmt: skip


def _balance(rig: Rig, rate: float, args: argparse.Namespace, *options: str) -> dict[str, Any]:
    emulator = _Emulator(rig, *options)
    try:
        engine, _ = _engine(emulator.rig, rate, args.duration, args.rt_priority)
        summary = engine.run_realtime()
    finally:
        served = emulator.finish()
    return _figures(summary, served)


def _kill(rig: Rig, rate: float, args: argparse.Namespace) -> dict[str, Any]:
    emulator = _Emulator(rig)
    killed: list[float] = []

    def kill() -> None:
        killed.append(time.monotonic())
        os.kill(emulator.process.pid, signal.SIGKILL)

    try:
        engine, backend = _engine(emulator.rig, rate, FAULT_AT + 1.0, args.rt_priority)
        timer = threading.Timer(FAULT_AT, kill)
        timer.start()
        summary = engine.run_realtime()
        timer.join()
    finally:
        emulator.finish()
    stale = [e for e in summary["safety_events"] if e["what"] == "stale measurement"]
    figures = _figures(summary, None)
    figures["bound_s"] = 3.0 / rate + backend.rig.safety.stale_limit
    figures["detected_after_kill_s"] = (
        engine.scheduler.origin + stale[0]["t"] - killed[0] if stale and killed else None
    )
    return figures


def _freeze(rig: Rig, rate: float, args: argparse.Namespace) -> dict[str, Any]:
    emulator = _Emulator(rig)
    try:
        engine, backend = _engine(emulator.rig, rate, FAULT_AT + 2.0, args.rt_priority)
        frozen = _FreezeOnce(backend, engine.scheduler.clock() + FAULT_AT, args.freeze)
        engine.backend = frozen  # the loop polls through the stalling wrapper
        engine.supervisor.backend = frozen
        summary = engine.run_realtime()
    finally:
        served = emulator.finish()
    figures = _figures(summary, served)
    figures["watchdog_timeout_s"] = rig.wheel.watchdog_timeout
    figures["stall_s"] = args.freeze
    return figures


def _check(args: argparse.Namespace) -> tuple[list[float], list[str]]:
    try:
        rates = [validate_rate(float(r)) for r in args.rates.split(",") if r.strip()]
    except ValueError as exc:
        raise UserError(f"--rates: {exc}") from None
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown or not scenarios or not rates:
        raise UserError(f"--scenarios: expected some of {', '.join(SCENARIOS)}, got {unknown}")
    if not args.duration >= 5.0:
        raise UserError(f"--duration: at least 5 s, got {args.duration!r}")
    return rates, scenarios


def run(args: argparse.Namespace) -> int:
    """Run the scenarios, print one line each, optionally write JSON."""
    rates, scenarios = _check(args)
    rig = load_rig(args.rig)
    report: dict[str, Any] = {"rig": str(rig.path), "cpus": os.cpu_count(), "runs": {}}
    runs = report["runs"]
    if "balance" in scenarios:
        for rate in rates:
            runs[f"balance@{rate:g}"] = figures = _balance(rig, rate, args)
            print(_line(f"balance {rate:g} Hz", figures), flush=True)
    last = rates[-1]
    if "garbage" in scenarios:
        spread = f"{args.garbage / (0.8 * args.duration):.3f}"
        figures = _balance(rig, last, args, "--garbage-rate", spread, "--garbage-count",
                           str(args.garbage))  # fmt: skip
        figures["malformed_counted"] = figures["frames"]["malformed"]
        figures["garbage_sent"] = (figures["emulator"] or {}).get("garbage_sent")
        clean = runs.get(f"balance@{last:g}")
        if clean:
            p99, base = figures["lateness_us"]["p99"], clean["lateness_us"]["p99"]
            figures["lateness_p99_ratio_to_clean"] = p99 / base if base > 0 else None
        runs[f"garbage@{last:g}"] = figures
        print(_line(f"garbage {last:g} Hz", figures), flush=True)
        print(f"  garbage sent {figures['garbage_sent']}  counted {figures['malformed_counted']}")
    if "kill" in scenarios:
        runs[f"kill@{last:g}"] = figures = _kill(rig, last, args)
        after, bound = figures["detected_after_kill_s"], figures["bound_s"]
        print(f"kill {last:g} Hz: stale declared {_ms(after)} after the kill "
              f"(bound {_ms(bound)}); {figures['events'][:1]}", flush=True)  # fmt: skip
    if "freeze" in scenarios:
        runs[f"freeze@{last:g}"] = figures = _freeze(rig, last, args)
        served = figures["emulator"] or {}
        print(f"freeze {last:g} Hz for {args.freeze:g} s: watchdog trips "
              f"{served.get('watchdog_trips')}, overshoot {served.get('watchdog_overshoot_s')} s; "
              f"twin: {figures['error']}", flush=True)  # fmt: skip
    report["load_average"] = os.getloadavg()
    if args.json:
        write_json(args.json, report)
    return 0


def _ms(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{1e3 * seconds:.1f} ms"


def _line(label: str, f: dict[str, Any]) -> str:
    age, rtt, late = f["feedback_age_us"], f["round_trip_us"], f["lateness_us"]
    theta = f["final_theta"]
    return (
        f"{label}: {f['ticks']} ticks, stale {100 * f['stale_fraction']:.3f} %, "
        f"feedback age p50/p99 {age['p50']:.0f}/{age['p99']:.0f} µs, "
        f"round trip p50/p99 {rtt['p50']:.0f}/{rtt['p99']:.0f} µs ({rtt['samples']}), "
        f"lateness p99 {late['p99']:.0f} µs, overruns {f['overruns']}, "
        f"final θ {theta if theta is None else f'{theta:+.4f}'}, events {f['events'] or 'none'}"
    )
