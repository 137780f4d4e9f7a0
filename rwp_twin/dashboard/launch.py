"""Finding or starting the loop process the dashboard shows.

``rwp-twin serve`` attaches to a loop already running under ``--name`` (one
started by ``rwp-twin run`` or by an earlier dashboard), else starts one in a
process of its own. That process is in its own session, so killing the
dashboard (even with SIGKILL) leaves it running under its supervisor; the loop
then applies its ``on_clients_gone`` policy: the simulated plant keeps
balancing, a CAN rig is disarmed (zero current) until a dashboard re-attaches.
Once its dashboard is gone and no client has attached for ``loop_grace``
seconds, the loop ends (a rig is disarmed first), unless the dashboard was
started with ``--keep-loop`` (:mod:`rwp_twin.runtime.lifetime`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rwp_twin.dashboard.runtime_link import RuntimeLink
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.runtime.backend import BACKENDS
from rwp_twin.runtime.channel import LoopUnavailableError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.lifetime import PARENT_GRACE
from rwp_twin.runtime.process import LoopClient, LoopProcess, LoopSpec, start_loop_process
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables

DASHBOARD_ESTIMATOR = "homd-bias"
"""Estimator of a loop the dashboard starts: the authors' final design (HOMD with bias
estimation, docs/design.md §4), so that the bias plot shows d̂ converging to an injected δ."""
CLIENT_TIMEOUT = 5.0
"""How long a command waits for the loop's reply [s]: the loop answers only in the slack
between ticks, which a machine under heavy load can leave short for a while."""


@dataclass(frozen=True)
class LoopRequest:
    """Which loop the dashboard wants."""

    name: str = "default"
    """Name the loop runs (or will run) under."""
    backend: str | None = None
    """'sim' or 'can'; None takes whatever runs under ``name`` (sim when none does)."""
    params: Params | None = None
    """Parameters of a simulated plant the dashboard starts."""
    plant_options: dict[str, Any] = field(default_factory=dict)
    """Options of that simulated plant beyond the parameter file (Coulomb friction, current
    lag: what the Identify folder fits and the file format cannot hold)."""
    rig: Path | None = None
    """Rig file for the CAN backend."""
    record: Path | None = None
    """Record a loop the dashboard starts into this directory."""
    rate: float = 1000.0
    """Loop rate of a loop the dashboard starts [Hz]."""
    keep_loop: bool = False
    """A loop the dashboard starts outlives the dashboard (even its SIGKILL) for good."""
    loop_grace: float = PARENT_GRACE
    """Otherwise: how long it outlives a dead dashboard with no client attached [s]."""
    pendulum_sensor: str = "encoder"
    """What a loop the dashboard starts measures the pendulum with at first (the Sensors
    folder switches it)."""


def _rig_params(rig: Path) -> Params:
    from rwp_twin.can.rig import load_rig  # the CAN stack loads only for a rig

    return load_rig(rig).params


def loop_spec(request: LoopRequest, backend: str) -> LoopSpec:
    """The spec of a loop the dashboard starts for ``backend``."""
    if backend not in BACKENDS:
        raise UserError(f"backend {backend}: not available (the runtime offers "
                        f"{', '.join(sorted(BACKENDS))})")
    if backend == "can":
        if request.rig is None:
            raise UserError(
                "backend can: needs a rig (--rig FILE or a shipped name such as emulated-odrive)"
            )
        params = _rig_params(request.rig)
        options = {"rig": str(request.rig)}
    else:
        if request.params is None:
            raise UserError("backend sim: needs parameters")
        params, options = request.params, dict(request.plant_options)
        # The boards ride along, so that the Sensors folder can switch to them live.
        options.setdefault("accelerometers", True)
    simulated = backend == "sim"
    config = LoopConfig(
        rate=request.rate,
        limits=SafetyLimits.for_params(params),
        # A real rig starts disarmed (a person arms it) and drops to zero current
        # when no dashboard watches; the simulation just carries on balancing.
        arm=simulated,
        on_clients_gone="keep-balancing" if simulated else "disarm",
    )
    tunables = Tunables.defaults(params, estimator=DASHBOARD_ESTIMATOR,
                                 pendulum_sensor=request.pendulum_sensor)
    return LoopSpec(params=params, tunables=tunables, config=config,
                    name=request.name, backend=backend, backend_options=options,
                    record=None if request.record is None else str(request.record),
                    on_parent_exit="keep" if request.keep_loop else "grace",
                    parent_grace=request.loop_grace)


def connect(request: LoopRequest) -> RuntimeLink:
    """Attach to the loop called ``request.name``, or start one; the link to it."""
    try:
        client = LoopClient.attach(request.name, timeout=CLIENT_TIMEOUT)
    except LoopUnavailableError:
        return start(request, request.backend or "sim")
    running = str(client.announcement.get("backend", "sim"))
    if request.backend is not None and running != request.backend:
        client.close()
        raise UserError(
            f"a loop named {request.name!r} already runs the {running} backend; stop it "
            f"or choose another --name to start a {request.backend} loop")
    return RuntimeLink(client)


def start(request: LoopRequest, backend: str) -> RuntimeLink:
    """Start a loop process for ``backend`` and attach to it."""
    process = start_loop_process(loop_spec(request, backend))
    try:
        return RuntimeLink(process.client(timeout=CLIENT_TIMEOUT), process)
    except BaseException:
        process.stop()
        raise


def stop_owned(link: RuntimeLink) -> None:
    """Detach, and stop the loop if this dashboard started it (zero current, then exit)."""
    process: LoopProcess | None = link.process
    link.close()
    if process is not None:
        process.stop()
