"""What the dashboard needs from a running loop: the :class:`LoopLink` protocol.

The dashboard never runs a control loop. It holds a link to the loop process
(:mod:`rwp_twin.dashboard.runtime_link` adapts the runtime's client) and sends
it whole :class:`~rwp_twin.runtime.tunables.Tunables` snapshots and commands;
every send is acknowledged or raises :class:`~rwp_twin.errors.UserError` with
the loop's reason. Telemetry comes back as
:class:`~rwp_twin.dashboard.telemetry.TelemetryWindow`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rwp_twin.dashboard.telemetry import TelemetryWindow
from rwp_twin.params import Params
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import PreparedTunables, Tunables

COMMANDS = ("arm", "disarm", "estop", "reset", "kick", "reset_estimator")
"""Commands a link accepts besides a configuration."""


@dataclass(frozen=True)
class LoopStatus:
    """How the loop is doing, for the Plant panel and the scene's marker."""

    connected: bool
    """Whether the loop process answers."""
    backend: str
    """'sim' or 'can'."""
    state: str = "unknown"
    """Loop process state: starting, running, stopped, faulted."""
    mode: str = "disarmed"
    """Supervisor mode: disarmed, armed, e-stop, faulted."""
    fault: str | None = None
    """Why the supervisor last tripped or stopped, while it stays disarmed."""
    detail: str = ""
    """One line on the connection and drive (pid, rate, driver state)."""

    @property
    def armed(self) -> bool:
        """Whether current may flow."""
        return self.mode == "armed"


class LoopLink(Protocol):
    """A connection to one running loop."""

    @property
    def backend(self) -> str:
        """'sim' or 'can'."""

    @property
    def dt(self) -> float:
        """Loop sample time [s]."""

    @property
    def params(self) -> Params:
        """The parameters the loop was started with (tunables' flywheel overrides apply on top)."""

    @property
    def tunables(self) -> PreparedTunables:
        """The snapshot in force (as last acknowledged)."""

    @property
    def limits(self) -> SafetyLimits:
        """The supervisor's limits as the loop reports them, fixed for the loop's life."""

    @property
    def max_current(self) -> float:
        """The supervisor's clamp on |I| [A]: the controller's may be tighter, never looser."""

    @property
    def tilt_limit(self) -> float:
        """The supervisor's tilt cut-off [rad]: the controller's may be tighter, never looser."""

    def apply(self, tunables: Tunables) -> PreparedTunables:
        """Prepare and send a new snapshot; UserError with the reason when it is rejected."""

    def command(self, name: str, value: float = 0.0) -> str:
        """Run one of :data:`COMMANDS` (``value``: reset tilt [rad] or kick impulse [N·m·s])."""

    def estop(self) -> str:
        """Latch E-STOP now, over a connection no other request uses, from any thread;
        UserError saying it was not sent when the loop cannot be reached."""

    def window(self, seconds: float) -> TelemetryWindow | None:
        """The last ``seconds`` of telemetry, or None before the first sample."""

    def status(self) -> LoopStatus:
        """Connection, loop and supervisor state."""

    def changed_elsewhere(self) -> bool:
        """Whether another client replaced the tunables since (then they are fetched)."""

    def close(self) -> None:
        """Detach (the loop keeps running)."""


def reports_accelerometers(link: LoopLink) -> bool:
    """Whether ``link``'s loop has the pendulum's accelerometer readings to switch to (a
    link that cannot tell: a simulated plant has its boards, a rig not)."""
    known = getattr(link, "reports_accelerometers", None)
    return link.backend == "sim" if known is None else bool(known)
