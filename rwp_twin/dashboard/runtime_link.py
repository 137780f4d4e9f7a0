"""The dashboard's :class:`~rwp_twin.dashboard.link.LoopLink` over the runtime's LoopClient.

Commands and tunables go over the loop's command channel and are acknowledged
or refused with a reason; telemetry, the supervisor's mode and the loop's
events are read from the shared-memory ring without disturbing the loop (no
command round trip per frame). A tunables snapshot changed by another client
(a script, a second dashboard) is noticed from the ring's ``tunables_version``
column and fetched once. E-STOP has a connection of its own
(:class:`~rwp_twin.dashboard.estop.EstopLine`), so it never waits behind a
request in flight on the shared one.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

from rwp_twin.dashboard.estop import EstopLine
from rwp_twin.dashboard.link import LoopStatus
from rwp_twin.dashboard.telemetry import TelemetryWindow, window_from_columns
from rwp_twin.errors import UserError
from rwp_twin.runtime.process import LoopClient, LoopProcess
from rwp_twin.runtime.supervisor import MODE_NAMES, SafetyLimits
from rwp_twin.runtime.telemetry import COLUMN_INDEX
from rwp_twin.runtime.tunables import PreparedTunables, Tunables, prepare

_CLEARING_COMMANDS = ("armed", "reset", "e-stop released")
"""Events after which the last trip is no longer what the supervisor's state is about."""
_COMMAND_LABELS = {"estop": "e-stop", "reset_estimator": "estimator reset"}
STALE_AFTER = 0.5
"""A loop whose newest telemetry row is older than this counts as not answering [s]."""


class RuntimeLink:
    """A link to a loop process (started by the dashboard, or found running by name)."""

    def __init__(self, client: LoopClient, process: LoopProcess | None = None) -> None:
        self.client = client
        self.process = process
        """The loop process when this dashboard started it (None when it attached)."""
        self.params = client.params
        self.dt = 1.0 / client.rate
        self._backend = str(client.announcement.get("backend", "sim"))
        self._lock = threading.Lock()
        self._next_event = 0
        self._fault: str | None = None
        status = self._request("status")
        self.limits = _limits(status)
        """The supervisor's limits as the loop reports them (a rig's may tighten the defaults)."""
        self.max_current = self.limits.max_current
        self.tilt_limit = self.limits.tilt_limit
        self._prepared, self._version = self._prepared_from(status)
        self._estop = EstopLine(Path(client.announcement["socket"]))

    @property
    def backend(self) -> str:
        """'sim' or 'can', as the loop announced."""
        return self._backend

    @property
    def rig_file(self) -> str | None:
        """The rig file (or shipped rig's name) a CAN loop announced it runs; else None."""
        options = self.client.announcement.get("backend_options") or {}
        rig = options.get("rig") if self._backend == "can" else None
        return str(rig) if rig else None

    @property
    def reports_accelerometers(self) -> bool:
        """Whether the loop's backend reports the pendulum's accelerometer readings: the
        simulated plant started with its boards, or a rig file with ``[accelerometers]``."""
        options = self.client.announcement.get("backend_options") or {}
        if self._backend != "can":
            return bool(options.get("accelerometers", False))
        rig = self.rig_file
        if rig is None:
            return False
        from rwp_twin.can.rig import load_rig  # the CAN stack only for a CAN loop

        try:
            return load_rig(rig).accelerometers is not None
        except UserError:  # the loop runs it, so it loaded once; a file edited since
            return False

    @property
    def tunables(self) -> PreparedTunables:
        """The snapshot in force as this link knows it."""
        return self._prepared

    def _prepared_from(self, status: dict[str, Any]) -> tuple[PreparedTunables, int]:
        tunables = Tunables.from_dict(status["tunables"])
        return prepare(tunables, self.params, self.dt), int(status["tunables_version"])

    def _request(self, command: str, **args: Any) -> Any:
        try:
            return self.client.request(command, **args)
        except UserError:
            raise
        except OSError as exc:
            raise UserError(f"{command}: the loop does not answer ({exc})") from None

    def apply(self, tunables: Tunables) -> PreparedTunables:
        """Prepare ``tunables`` here (LQR, estimator checks) and have the loop take them."""
        prepared = prepare(tunables, self.params, self.dt)
        with self._lock:
            result = self._request("set_tunables", **prepared.to_wire())
            self._prepared = prepared
            self._version = int(result.get("version", self._version + 1))
        return prepared

    def command(self, name: str, value: float = 0.0) -> str:
        """arm, disarm, estop, reset (θ0 = ``value``), kick (impulse = ``value``), or
        reset_estimator; the loop's refusal comes back as a UserError with its reason."""
        if name == "swing_up":
            return self._swing_up()
        args: dict[str, Any] = {}
        if name == "reset":
            args["theta0"] = float(value)
        elif name == "kick":
            args["impulse"] = float(value)
        result = self._request(name, **args)
        label = _COMMAND_LABELS.get(name, name)
        if isinstance(result, dict) and "mode" in result:
            return f"{label}: acknowledged, supervisor {result['mode']}"
        return f"{label}: acknowledged"

    def _swing_up(self) -> str:
        """The controller to swing-up, then arm (the tilt band is the full circle by then)."""
        self._request("controller_mode", mode="swing-up")
        result = self._request("arm")
        return f"swing-up: acknowledged, supervisor {result['mode']}"

    def estop(self) -> str:
        """Latch E-STOP over the link's own E-STOP connection (no lock shared with other
        requests); UserError saying it was not sent when the loop cannot be reached."""
        return self._estop.send()

    def window(self, seconds: float) -> TelemetryWindow | None:
        """The last ``seconds`` of the ring."""
        return window_from_columns(self.client.snapshot(seconds))

    def changed_elsewhere(self) -> bool:
        """Whether another client replaced the tunables; if so they are fetched (True)."""
        rows = self.client.telemetry.latest(1)
        if len(rows) == 0:
            return False
        version = int(rows[0][COLUMN_INDEX["tunables_version"]])
        with self._lock:
            if version <= self._version:
                return False
            self._prepared, self._version = self._prepared_from(self._request("status"))
            return True

    def status(self) -> LoopStatus:
        """Loop state, supervisor mode and the last trip, from the ring."""
        reader = self.client.telemetry
        rows = reader.latest(1)
        age = time.monotonic() - reader.heartbeat
        alive = self.process.alive if self.process is not None else True
        connected = alive and reader.state == "running" and math.isfinite(age) and age < STALE_AFTER
        mode = "disarmed"
        if len(rows):
            code = int(rows[0][COLUMN_INDEX["mode"]])
            mode = MODE_NAMES[code] if 0 <= code < len(MODE_NAMES) else "unknown"
        self._track_faults()
        origin = "started by this dashboard" if self.process is not None else "attached"
        detail = (f"loop '{self.client.name}', pid {reader.writer_pid} ({origin}) · "
                  f"{self.client.rate:g} Hz · tunables v{self._version}")
        state = reader.state
        if not alive:  # the ring still says "running": its writer died without a word
            code = self.process.popen.returncode if self.process is not None else None
            state, detail = "dead", f"{detail} · exit status {code}"
        elif not connected and state == "running":
            shown = f"{age:.1f} s" if math.isfinite(age) else "ever"
            detail = f"{detail} · no new reading for {shown}"
        return LoopStatus(connected=connected, backend=self._backend, state=state,
                          mode=mode, fault=self._fault if mode != "armed" else None,
                          detail=detail)

    def _track_faults(self) -> None:
        """The last trip, forgotten once the loop was re-armed or reset.

        Judged from the event log alone: the mode column of the newest row can
        lag an event that the same command just logged.
        """
        events, self._next_event, _ = self.client.telemetry.events_since(self._next_event)
        for event in events:
            if event.get("kind") in ("safety", "fault"):
                self._fault = f"{event.get('what', '')}: {event.get('reason', '')}"
            elif event.get("kind") == "command" and event.get("what") in _CLEARING_COMMANDS:
                self._fault = None

    def close(self) -> None:
        """Detach; the loop keeps running."""
        self._estop.close()
        self.client.close()


def _limits(status: dict[str, Any]) -> SafetyLimits:
    """The supervisor's limits from a loop's status reply."""
    reported = status.get("limits")
    if not isinstance(reported, dict):
        raise UserError("the loop does not report its safety limits (an older rwp-twin runs it: "
                        "restart the loop)")
    return SafetyLimits(**reported)
