"""The CAN cases of ``rwp-twin bench loop --backend can --rig FILE``.

The loop engine runs in this process with the rig file's
:class:`~rwp_twin.can.backend.CanBackend`, as ``rwp-twin run --backend can``
runs it. What answers on the bus, for each run afresh:

- rig file on ``udp_multicast``: ``rwp-twin emulate --rig FILE`` in a child
  process, on a multicast port of its own so that it can never meet another
  emulator (one serving the file's port by hand, another bench);
- rig file on ``virtual``: the emulator in a thread of this process on a
  channel of its own (python-can's virtual bus does not leave the process;
  the emulator then shares this process's interpreter, so its timing is
  pessimistic);
- a physical bus, or ``--attach``: whatever already serves the rig file's
  bus as it stands (the drives, or an emulator started by hand); only the
  ``alone`` case, the others need an emulator the bench controls.

Cases (``bare``, the scheduler alone, is run by :mod:`rwp_twin.bench.loop`):

- ``alone``: balance for ``--duration`` seconds;
- ``garbage``: the same while the emulator injects ``--garbage`` malformed
  frames over 80 % of the run; every one must be counted;
- ``kill``: the emulator is killed (SIGKILL; the thread just stops) 2 s into
  the loop; reported: how long after the kill the supervisor declared the
  feedback stale, against three loop periods plus the stale limit;
- ``freeze``: the loop stalls for ``--freeze`` seconds 2 s in; reported:
  the emulated drive's watchdog trips and how long after its timeout, and
  what the twin said when it woke.

A *stale tick* is a tick whose newest reading is older than one encoder
period plus the time since the previous tick: a frame that should have
arrived had not. The round trip is a torque command → the drive's next
``Get_Torques`` reporting it as its target. Figures only, never pass/fail.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import math
import os
import random
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol

from rwp_twin.bench.loop import timing_figures
from rwp_twin.can.backend import CanBackend
from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.registry import emulator_for
from rwp_twin.can.rig import Rig
from rwp_twin.can.transport import SIMULATED_INTERFACES, close_bus, open_bus
from rwp_twin.control.step import ControlStep
from rwp_twin.errors import UserError
from rwp_twin.runtime.engine import LoopConfig, LoopEngine
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare

EMULATOR_CASES = frozenset({"garbage", "kill", "freeze"})
"""Cases that need an emulator this bench starts and controls."""
FAULT_AT = 2.0
"""When the kill or the freeze happens [s after the loop starts]."""
EMULATOR_START_TIMEOUT = 60.0
"""Longest wait for ``rwp-twin emulate`` to open its bus [s] (a cold numba cache compiles)."""
FEEDBACK_TIMEOUT = 5.0
"""Longest wait for both encoders once the bus is served [s]."""
_STOP_SIGNALS = ("stopped by SIGINT", "stopped by SIGTERM", "interrupted (SIGINT)")


def emulator_priority(loop_priority: int) -> int:
    """The emulator's SCHED_FIFO priority: ten below the loop's (40 for the default 50)."""
    return max(loop_priority - 10, 0)


def attached(rig: Rig, args: argparse.Namespace) -> bool:
    """Whether the bench uses what already serves the bus instead of starting an emulator."""
    return bool(args.attach) or rig.bus.interface not in SIMULATED_INTERFACES


def check_cases(rig: Rig, args: argparse.Namespace, cases: list[str]) -> None:
    """Refuse cases that need an emulator when the bench attaches to the bus, and real
    hardware without ``--arm`` (hardware motion needs an explicit choice)."""
    if attached(rig, args) and not getattr(args, "arm", False):
        raise UserError(
            f"--arm: the bench would drive whatever serves {rig.bus.describe()}, real hardware "
            "on a physical bus; add --arm to let it move"
        )
    needing = [c for c in cases if c in EMULATOR_CASES]
    if attached(rig, args) and needing:
        why = "--attach" if args.attach else f"the {rig.bus.interface} bus of {rig.path}"
        raise UserError(
            f"--cases {needing[0]}: needs an emulator the bench starts, not with {why} "
            f"(emulated buses: {', '.join(sorted(SIMULATED_INTERFACES))})"
        )


def served_by(rig: Rig, args: argparse.Namespace) -> str:
    """What answers on the bus, in words, for the report."""
    if attached(rig, args):
        return f"attached to whatever serves {rig.bus.describe()}"
    if rig.bus.interface == "virtual":
        return "an emulator in a thread of this process, virtual channel of its own per run"
    return "rwp-twin emulate in a child process, udp_multicast port of its own per run"


# --- what serves the bus --------------------------------------------------------


class _Serving(Protocol):
    """What answers on the bus during one run."""

    rig: Rig
    """The rig file as this run uses it (an emulator's own port or channel)."""

    def kill(self) -> None:
        """Go silent at once, as a killed drive would."""

    def finish(self) -> dict[str, Any] | None:
        """Stop; the emulator's summary, or None (none, or killed)."""


class _Attached:
    """The rig's bus as it stands."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig

    def kill(self) -> None:
        raise UserError("cannot kill what serves an attached bus")

    def finish(self) -> dict[str, Any] | None:
        return None


class _ProcessEmulator:
    """``rwp-twin emulate --rig FILE`` in a child process on a udp_multicast port of its own."""

    def __init__(self, rig: Rig, priority: int, faults: dict[str, float]) -> None:
        port = random.randrange(40_000, 60_000)
        self.rig = dataclasses.replace(
            rig, bus=dataclasses.replace(rig.bus, options={**rig.bus.options, "port": port})
        )
        handle, name = tempfile.mkstemp(prefix="rwp-emulate-", suffix=".json")
        os.close(handle)
        self.json = Path(name)
        options = [f"--{k.replace('_', '-')}={v}" for k, v in faults.items()]
        command = [
            sys.executable, "-m", "rwp_twin", "emulate", "--rig", str(rig.path),
            "--port", str(port), "--seed", "1", "--rt-priority", str(priority),
            "--json", str(self.json), *options,
        ]  # fmt: skip
        self.process = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        self._wait_until_serving()

    def _wait_until_serving(self) -> None:
        """Its first line on stderr ("emulate: ...") comes once its bus is open."""
        assert self.process.stderr is not None
        deadline = time.monotonic() + EMULATOR_START_TIMEOUT
        said = [f"nothing within {EMULATOR_START_TIMEOUT:g} s"]
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.process.stderr], [], [], 0.5)
            line = self.process.stderr.readline() if ready else ""
            if line.startswith("emulate:"):
                return
            if ready and not line:  # end of file: it exited
                break
            if line.strip():
                said = [line.strip()]
        if self.process.poll() is None:
            self.process.kill()
        _, rest = self.process.communicate(timeout=20)
        self.json.unlink(missing_ok=True)
        said = (rest or "").strip().splitlines()[-1:] or said
        raise UserError(
            f"rwp-twin emulate did not start serving {self.rig.bus.describe()}: {said[0]}"
        )

    def kill(self) -> None:
        os.kill(self.process.pid, signal.SIGKILL)

    def finish(self) -> dict[str, Any] | None:
        """Stop it; its summary (None if it was killed)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        self.process.communicate(timeout=20)
        try:
            return json.loads(self.json.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        finally:
            self.json.unlink(missing_ok=True)


class _ThreadEmulator:
    """The emulator in a thread of this process, on a virtual channel of its own."""

    _channels = itertools.count()

    def __init__(self, rig: Rig, faults: dict[str, float]) -> None:
        channel = f"rwp-bench-{os.getpid()}-{next(self._channels)}"
        self.rig = dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, channel=channel))
        try:
            emulator = emulator_for(rig, FaultPlan(**faults), 1)
        except ValueError as exc:
            raise UserError(f"emulator: {exc}") from None
        self._bus = open_bus(self.rig.bus)
        self._stop = threading.Event()
        self._summary: dict[str, Any] | None = None

        def serve() -> None:
            self._summary = run_emulator(emulator, self._bus, stop=self._stop)

        self._thread = threading.Thread(target=serve, name="rwp-bench-emulator", daemon=True)
        self._thread.start()

    def kill(self) -> None:
        """Stop serving at once: on the bus, as silent as a killed process."""
        self._stop.set()

    def finish(self) -> dict[str, Any] | None:
        self._stop.set()
        self._thread.join(5.0)
        close_bus(self._bus)
        return self._summary


def _serve(rig: Rig, args: argparse.Namespace, **faults: float) -> _Serving:
    if attached(rig, args):
        return _Attached(rig)
    if rig.bus.interface == "virtual":
        return _ThreadEmulator(rig, faults)
    return _ProcessEmulator(rig, emulator_priority(args.rt_priority), faults)


# --- one run ------------------------------------------------------------------------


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


def _engine(rig: Rig, rate: float, duration: float, priority: int) -> tuple[LoopEngine, CanBackend]:
    params = rig.params
    if rig.protocol == "cia402":
        # The twin's SYNC is the drive's cycle: one per tick, and the rig's period is the loop's.
        rig = dataclasses.replace(
            rig, messages=dataclasses.replace(rig.messages, encoder=1.0 / rate)
        )
    # Compile the loop's kernels before the bus is open and anything armed: a first tick
    # that compiles would stall the drive's watchdog.
    ControlStep(params, "homd-bias", dt=1.0 / rate).tick(0.0, 0.0, 0.0)
    backend = CanBackend(rig, wait=False)
    backend.wait_for_feedback(FEEDBACK_TIMEOUT)
    limits = SafetyLimits.for_params(params, **backend.safety_overrides())
    config = LoopConfig(rate=rate, duration=duration, limits=limits, rt_priority=priority)
    prepared = prepare(Tunables.defaults(params), params, 1.0 / rate)
    return LoopEngine(params, backend, prepared, config), backend


@contextlib.contextmanager
def _scheduling_restored() -> Iterator[None]:
    """The engine asks SCHED_FIFO for this thread; between runs the bench waits for
    emulators and writes files, which must not happen at real-time priority."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, param)


def _run(engine: LoopEngine) -> dict[str, Any]:
    with _scheduling_restored():
        summary = engine.run_realtime()
    if summary["stop_reason"] in _STOP_SIGNALS:
        raise KeyboardInterrupt
    return summary


def _figures(summary: dict[str, Any], served: dict[str, Any] | None) -> dict[str, Any]:
    """One run: numeric ``figures`` (medians are taken over these) and ``details``."""
    backend = summary["backend"]
    rtt, age = backend["round_trip_us"], backend["feedback_age_us"]
    events = [e for e in summary["safety_events"] if e["what"] != "zero current on exit"]
    figures = {
        **timing_figures(summary["timing"]),
        "stale_ticks": backend["late_polls"],
        "stale_fraction": backend["late_polls"] / max(summary["ticks"], 1),
        "round_trip_p50_us": rtt["p50"],
        "round_trip_p99_us": rtt["p99"],
        "round_trip_samples": rtt["samples"],
        "feedback_age_p50_us": age["p50"],
        "feedback_age_p99_us": age["p99"],
        "feedback_age_max_us": age["max"],
        "safety_events": len(events),
    }
    keep = ("encoder_skipped", "watchdog_trips", "watchdog_overshoot_s", "garbage_sent", "axes",
            "realtime")  # fmt: skip
    details = {
        "stop_reason": summary["stop_reason"],
        "error": summary["error"],
        "events": [f"{e['what']}: {e['reason']}" for e in events],
        "final_theta": (summary["final"]["measured"] or {}).get("theta"),
        "scheduling": summary["realtime"]["message"],
        "frames": backend["frames"],
        "bus": backend["bus"],
        "emulator": None if served is None else {k: served.get(k) for k in keep},
    }
    return {"figures": figures, "details": details}


def _balance(rig: Rig, args: argparse.Namespace, **faults: float) -> dict[str, Any]:
    serving = _serve(rig, args, **faults)
    try:
        engine, _ = _engine(serving.rig, args.rate, args.duration, args.rt_priority)
        summary = _run(engine)
    finally:
        served = serving.finish()
    return _figures(summary, served)


def _garbage(rig: Rig, args: argparse.Namespace) -> dict[str, Any]:
    spread = args.garbage / (0.8 * args.duration)
    result = _balance(rig, args, garbage_rate=spread, garbage_count=args.garbage)
    sent = (result["details"]["emulator"] or {}).get("garbage_sent") or {}
    result["figures"]["garbage_sent"] = sum(sent.values())
    result["figures"]["malformed_counted"] = result["details"]["frames"]["malformed_total"]
    return result


def kill_detection(events: list[dict[str, Any]], kill_t: float) -> tuple[float | None, str | None]:
    """How long after the kill at ``kill_t`` [s of loop time] the supervisor declared the
    measurement stale [s], and what tripped it before the kill, if anything did.

    A stall of the machine before the kill may already have tripped the supervisor, which
    latches: such a run has no kill figure (None), never the time from the kill to that
    earlier trip (a negative figure that would pass for a fast detection).
    """
    events = [e for e in events if e["what"] != "zero current on exit"]
    before = [e for e in events if e["t"] < kill_t]
    if before:
        first = before[0]
        return None, f"{first['what']} at {first['t']:.3f} s: {first['reason']}"
    stale = [e for e in events if e["what"] == "stale measurement"]
    return (stale[0]["t"] - kill_t if stale else None), None


def _kill(rig: Rig, args: argparse.Namespace) -> dict[str, Any]:
    serving = _serve(rig, args)
    killed: list[float] = []

    def kill() -> None:
        killed.append(time.monotonic())
        serving.kill()

    try:
        engine, backend = _engine(serving.rig, args.rate, FAULT_AT + 1.0, args.rt_priority)
        timer = threading.Timer(FAULT_AT, kill)
        timer.start()
        summary = _run(engine)
        timer.join()
    finally:
        serving.finish()
    result = _figures(summary, None)
    kill_t = killed[0] - engine.scheduler.origin if killed else math.inf
    after, spoiled = kill_detection(summary["safety_events"], kill_t)
    result["figures"]["stale_declared_after_kill_ms"] = None if after is None else 1e3 * after
    result["details"]["tripped_before_kill"] = spoiled
    result["figures"]["bound_ms"] = 1e3 * (3.0 / args.rate + backend.rig.safety.stale_limit)
    return result


def _freeze(rig: Rig, args: argparse.Namespace) -> dict[str, Any]:
    serving = _serve(rig, args)
    try:
        engine, backend = _engine(serving.rig, args.rate, FAULT_AT + 2.0, args.rt_priority)
        frozen = _FreezeOnce(backend, engine.scheduler.clock() + FAULT_AT, args.freeze)
        engine.backend = frozen  # the loop polls through the stalling wrapper
        engine.supervisor.backend = frozen
        summary = _run(engine)
    finally:
        served = serving.finish()
    result = _figures(summary, served)
    overshoot = (served or {}).get("watchdog_overshoot_s") or []
    result["figures"]["watchdog_trips"] = (served or {}).get("watchdog_trips")
    result["figures"]["watchdog_overshoot_ms"] = 1e3 * overshoot[0] if overshoot else None
    result["figures"]["watchdog_timeout_ms"] = 1e3 * rig.wheel.watchdog_timeout
    result["figures"]["stall_ms"] = 1e3 * args.freeze
    return result


_CASES = {"alone": _balance, "garbage": _garbage, "kill": _kill, "freeze": _freeze}


def run_case(rig: Rig, args: argparse.Namespace, case: str) -> dict[str, Any]:
    """One run of ``case`` (alone, garbage, kill, freeze): ``{"figures", "details"}``."""
    return _CASES[case](rig, args)


# --- printing -------------------------------------------------------------------------


def _num(value: float | None, unit: str = "", digits: int = 0) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}{unit}"


def line(case: str, m: dict[str, Any], runs: list[dict[str, Any]]) -> str:
    """The CAN figures of a case's medians ``m``, one line, plus the case's own figures
    and what the twin said in the first of its ``runs``."""
    text = (
        f"{'':<12} stale ticks {_num(m['stale_ticks'])} "
        f"({_num(_pct(m['stale_fraction']), ' %', 3)})  round trip µs p50 "
        f"{_num(m['round_trip_p50_us'])} p99 {_num(m['round_trip_p99_us'])} "
        f"({_num(m['round_trip_samples'])} samples)  feedback age µs p50 "
        f"{_num(m['feedback_age_p50_us'])} p99 {_num(m['feedback_age_p99_us'])}  "
        f"safety events {_num(m['safety_events'])}"
    )
    if case == "garbage":
        text += (
            f"\n{'':<12} garbage sent {_num(m['garbage_sent'])}, "
            f"counted as malformed {_num(m['malformed_counted'])}"
        )
    elif case == "kill":
        text += (
            f"\n{'':<12} stale declared {_num(m['stale_declared_after_kill_ms'], ' ms', 1)} "
            f"after the kill (bound {_num(m['bound_ms'], ' ms', 1)})"
        )
        spoiled = [r["details"]["tripped_before_kill"] for r in runs]
        spoiled = [s for s in spoiled if s]
        if spoiled:
            text += (
                f"\n{'':<12} {len(spoiled)} of {len(runs)} runs had tripped before the kill "
                f"(no kill figure); first: {spoiled[0]}"
            )
    elif case == "freeze":
        text += (
            f"\n{'':<12} loop stalled {_num(m['stall_ms'], ' ms')}: watchdog trips "
            f"{_num(m['watchdog_trips'])}, {_num(m['watchdog_overshoot_ms'], ' ms', 2)} after "
            f"its {_num(m['watchdog_timeout_ms'], ' ms')} timeout"
        )
    return text + _what_the_twin_said(case, runs)


def _what_the_twin_said(case: str, runs: list[dict[str, Any]]) -> str:
    """The fault or event a fault case provokes; for the others, runs a fault cut short."""
    first = runs[0]["details"]
    if case in ("kill", "freeze"):
        said = first["error"] or "; ".join(first["events"][:1]) or "nothing"
        return f"\n{'':<12} twin (first run): {said}"
    faulted = [r["details"]["error"] for r in runs if r["details"]["error"]]
    if not faulted:
        return ""
    return f"\n{'':<12} {len(faulted)} of {len(runs)} runs stopped by a fault; first: {faulted[0]}"


def _pct(fraction: float | None) -> float | None:
    return None if fraction is None else 100.0 * fraction
