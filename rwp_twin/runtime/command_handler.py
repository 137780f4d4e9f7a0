"""What clients may ask of a running loop, checked and carried out between ticks.

Every command either returns a result or raises :class:`CommandRejectedError`
with the reason; each one (but ``status`` and ``timing``, which clients poll)
is recorded as an event with its outcome. The wire format is in
:mod:`rwp_twin.runtime.channel`; the table of commands in docs/runtime.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from rwp_twin import checks
from rwp_twin.params import Params
from rwp_twin.runtime.backend import Backend, Measurement, SimulationControls
from rwp_twin.runtime.channel import CommandRejectedError
from rwp_twin.runtime.mode_band import ModeBand
from rwp_twin.runtime.report import LoopReport
from rwp_twin.runtime.scheduler import Scheduler
from rwp_twin.runtime.supervisor import MODE_NAMES, Supervisor
from rwp_twin.runtime.tunables import (
    SIMULATION_FIELDS,
    PreparedTunables,
    beyond_limits,
    from_wire,
)

MAX_KICK = 0.5
"""Largest kick accepted [N·m·s]: far beyond anything the rig's wheel can catch."""
_UNRECORDED = ("status", "timing")
_LIMIT_UNITS = {"max_current": "A", "tilt_limit": "rad"}


class CommandedLoop(Protocol):
    """What the commands need of a loop (:class:`~rwp_twin.runtime.engine.LoopEngine` is one)."""

    @property
    def params(self) -> Params: ...
    @property
    def period(self) -> float: ...
    @property
    def backend(self) -> Backend: ...
    @property
    def sim(self) -> SimulationControls | None: ...
    @property
    def supervisor(self) -> Supervisor: ...
    @property
    def prepared(self) -> PreparedTunables: ...
    @property
    def scheduler(self) -> Scheduler: ...
    @property
    def report(self) -> LoopReport: ...
    @property
    def mode_band(self) -> ModeBand: ...
    @property
    def now(self) -> float: ...
    @property
    def measurement(self) -> Measurement | None: ...
    @property
    def next_tick(self) -> int: ...
    def emit(self, kind: str, what: str, reason: str, **details: Any) -> None: ...
    def queue_tunables(self, prepared: PreparedTunables) -> int: ...
    def restart_estimation(self, *, encoder_moved: bool = True) -> None: ...


class CommandHandler:
    """The commands of one loop."""

    def __init__(self, engine: CommandedLoop) -> None:
        self.engine = engine
        self._actions: dict[str, Callable[[dict[str, Any]], Any]] = {
            "status": lambda args: engine.report.status(),
            "timing": self._timing,
            "arm": self._arm,
            "disarm": lambda args: engine.supervisor.disarm("disarm requested by a client"),
            "estop": lambda args: engine.supervisor.estop("e-stop requested by a client"),
            "reset": self._reset,
            "reset_estimator": self._reset_estimator,
            "kick": self._kick,
            "set_tunables": self._set_tunables,
            "controller_mode": self._controller_mode,
            "shutdown": self._shutdown,
        }

    def handle(self, command: str, args: dict[str, Any]) -> Any:
        """Run ``command``; its result, or CommandRejectedError with the reason."""
        action = self._actions.get(command)
        if action is None:
            raise CommandRejectedError(
                f"unknown command {command!r} (expected one of {', '.join(self._actions)})"
            )
        emit = self.engine.emit
        recorded = command not in _UNRECORDED
        try:
            result = action(args)
        except (ValueError, TypeError) as exc:  # CommandRejectedError and TunablesError too
            if recorded:
                emit("command", command, f"rejected: {exc}", args=_brief(args))
            raise CommandRejectedError(str(exc)) from None
        except Exception as exc:  # a bug in a handler must not stop the loop
            emit("fault", "command failed", f"{type(exc).__name__}: {exc}", command=command)
            raise CommandRejectedError(f"internal error: {type(exc).__name__}: {exc}") from None
        if recorded:
            emit("command", command, "accepted", args=_brief(args))
        return result

    def _arm(self, args: dict[str, Any]) -> dict[str, Any]:
        engine = self.engine
        refused = engine.supervisor.arm(engine.now, engine.measurement, "arm requested by a client")
        if refused is not None:
            raise CommandRejectedError(refused)
        return {"mode": MODE_NAMES[engine.supervisor.mode]}

    def _reset(self, args: dict[str, Any]) -> dict[str, Any]:
        engine = self.engine
        theta0 = _argument("theta0", args, -math.pi, math.pi, "rad", open_ends=True)
        if engine.sim is None and theta0 != 0.0:
            raise CommandRejectedError("theta0 needs the simulated plant: a rig cannot be moved")
        engine.supervisor.disarm("reset")
        engine.supervisor.clear_estop()
        if engine.sim is not None:
            engine.sim.reset(theta0=theta0)
        engine.restart_estimation()
        return {"mode": MODE_NAMES[engine.supervisor.mode]}

    def _reset_estimator(self, args: dict[str, Any]) -> dict[str, Any]:
        """Restart the estimator from the next reading (plant, mode and tunables untouched)."""
        engine = self.engine
        engine.restart_estimation(encoder_moved=False)
        estimator = engine.prepared.tunables.estimator
        return {"estimator": estimator, "restarts_at_tick": engine.next_tick}

    def _kick(self, args: dict[str, Any]) -> dict[str, Any]:
        sim = self.engine.sim
        if sim is None:
            raise CommandRejectedError("kick needs the simulated plant")
        impulse = _argument("impulse", args, -MAX_KICK, MAX_KICK, "N·m·s")
        sim.kick(impulse)
        return {"impulse": impulse}

    def _set_tunables(self, args: dict[str, Any]) -> dict[str, Any]:
        engine = self.engine
        prepared = from_wire(args, engine.params, engine.period)
        if engine.sim is None:
            old = engine.prepared.tunables
            for name in SIMULATION_FIELDS:
                if getattr(prepared.tunables, name) != getattr(old, name):
                    raise CommandRejectedError(
                        f"tunable {name} needs the simulated plant (backend {engine.backend.name})"
                    )
        limits = engine.supervisor.limits
        loose = beyond_limits(prepared.tunables, limits.max_current, limits.tilt_limit)
        if loose:
            name, (value, bound) = next(iter(loose.items()))
            unit = _LIMIT_UNITS[name]
            raise CommandRejectedError(
                f"tunable {name}: {value:g} {unit} is looser than the supervisor's {bound:g} "
                f"{unit} (fixed for this loop; the controller may only tighten it)"
            )
        version = engine.queue_tunables(prepared)
        return {"version": version, "applies_at_tick": engine.next_tick}

    def _controller_mode(self, args: dict[str, Any]) -> dict[str, Any]:
        """Switch the controller's mode (``{"mode": "swing-up"}``: the Swing-up button)."""
        name = args.get("mode")
        if not isinstance(name, str):
            raise CommandRejectedError(f"controller_mode: mode must be a name, got {name!r}")
        self.engine.mode_band.set_mode(name)
        return {"controller_mode": self.engine.mode_band.mode_name}

    def _timing(self, args: dict[str, Any]) -> dict[str, Any]:
        """Timing figures of the current window; ``reset: true`` then starts a new window
        (the end-of-run summary keeps the whole run's figures beside it)."""
        engine = self.engine
        summary = engine.scheduler.stats.summary()
        if args.get("reset"):
            engine.report.reset_timing()
        return summary

    def _shutdown(self, args: dict[str, Any]) -> dict[str, Any]:
        self.engine.report.request_stop("shutdown requested by a client")
        return {"stopping": True}


def _argument(
    name: str, args: dict[str, Any], low: float, high: float, unit: str, open_ends: bool = False
) -> float:
    """A numeric argument (default 0) in [low, high]; a string such as "0.4" is not a number."""
    with checks.as_error(CommandRejectedError):
        return checks.in_range(name, args.get(name, 0.0), low, high, unit,
                               low_open=open_ends, high_open=open_ends)


def _brief(args: dict[str, Any]) -> dict[str, Any]:
    """Command arguments for the event log, without the bulky prepared arrays."""
    return {k: v for k, v in args.items() if k != "estimator_params"}
