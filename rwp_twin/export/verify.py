"""The lockstep: the compiled export and the Python step on the same closed loops.

Each scenario runs the twin's simulated plant for ``duration`` seconds. Every sample,
the reading goes to both the Python step (:class:`~rwp_twin.export.reference.FirmwareReference`)
and the C (through ctypes), and the plant then holds the Python step's current, so both
see the very same readings and any difference is the C's own. The report is the largest
|Δ current| [A] per scenario, the sample where it happened, and whether the loop did
what the scenario asks (balanced, swung up).

A float export cannot agree to 1e-9 A; it is judged on the loops it drives itself
(``driver="c"``: the plant holds the C's current), which must still balance and swing up
(:data:`FLOAT_TOLERANCE`).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rwp_twin.control.layout import CS_FALLS, MODE_BALANCE
from rwp_twin.export.build import CController, build_host, header_real
from rwp_twin.export.c import write_export
from rwp_twin.export.reference import FirmwareReference
from rwp_twin.export.spec import ExportSpec
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.runner import sample_intervals

DOUBLE_BOUND = 1e-9
"""Largest |Δ current| [A] a double export may show against the Python step."""
FLOAT_TOLERANCE = 0.05
"""Largest |θ| [rad] at the end of a loop the float export drives itself: it must end
balanced (in balance mode, within this of upright). A float build is not held to a bound on
|Δ current| in lockstep: its estimate drifts from the double one (the homd-bias bias
estimate by 5e-3 rad within 2 s on the rig, docs/firmware.md), and swing-up's decisions on
thresholds (the push from rest, the hand-overs) flip a full ±clamp one sample apart, so the
lockstep figure of a float build is reported, not bounded."""
HANGING = math.pi
"""θ [rad] of the pendulum hanging at rest."""


class Stepper(Protocol):
    """What a loop step offers the lockstep (the C through ctypes, the Python reference)."""

    def arm(self) -> None:
        """Arm at the next step if its reading is safe."""

    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float:
        """One step at loop clock ``now`` [s] on a reading taken at ``t`` [s]; the current."""
        ...

    @property
    def mode(self) -> int:
        """The controller mode (MODE_*)."""
        ...


@dataclass(frozen=True)
class Scenario:
    """One closed loop of the lockstep."""

    name: str
    mode: str
    """The export's mode this scenario is for (``balance`` or ``swing-up``)."""
    theta0: float = 0.02
    """Initial tilt [rad]."""
    kick: tuple[float, float] | None = None
    """(time [s], angular impulse [N·m·s]) on the pendulum."""
    bias: float | None = None
    """Pendulum encoder bias δ [rad] (None: the parameters')."""
    noise: float | None = None
    """Encoder noise σ [rad] (None: the parameters')."""
    jitter: float = 0.0
    """Sample spacing dt·(1 ± jitter) (``sample_intervals``)."""
    stale: tuple[float, float] | None = None
    """(from [s], for [s]): the reading stops updating (the caller passes the old one);
    when it resumes the loop is armed again."""
    expect: str = "balance"
    """What the loop must do: ``balance`` (end balanced near upright)."""


SCENARIOS: tuple[Scenario, ...] = (
    Scenario("tilt", "balance", theta0=0.05),
    Scenario("kick", "balance", kick=(2.0, 0.01)),
    Scenario("bias", "balance", bias=0.01, noise=1e-4),
    Scenario("jitter", "balance", jitter=0.5, noise=1e-4),
    Scenario("stale", "balance", stale=(3.0, 0.03)),
    Scenario("hanging", "swing-up", theta0=HANGING),
    Scenario("hanging-jitter", "swing-up", theta0=HANGING, jitter=0.5, bias=0.01, noise=1e-4),
    Scenario("kick-over", "swing-up", theta0=0.02, kick=(3.0, 0.05)),
    Scenario("stale", "swing-up", theta0=HANGING, stale=(2.0, 0.03)),
)
"""The issue's loops: balance from a tilt, a kick, a bias, swing-up from hanging, jittered
sample times, a stale reading; each in the mode it is for."""


def scenarios_for(mode: str) -> tuple[Scenario, ...]:
    """The scenarios of an export in ``mode``."""
    return tuple(s for s in SCENARIOS if s.mode == mode)


@dataclass
class RunResult:
    """One scenario's outcome."""

    scenario: str
    samples: int
    max_abs_current_difference: float
    """max |I_C − I_Python| [A] over the run."""
    at_time: float
    """When it happened [s]."""
    final_abs_theta: float
    """|θ| at the end [rad], wrapped."""
    final_mode: str
    balanced: bool
    """Ended in balance (or armed at upright, for the static controller) with |θ| < 0.05."""
    driver: str
    trips: list[str]
    """The Python step's safety events (what tripped, in order)."""
    falls: int
    """Falls the controller counted."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return dataclasses.asdict(self)


def _wrap(theta: float) -> float:
    return math.remainder(theta, 2.0 * math.pi)


def run_scenario(
    spec: ExportSpec,
    make_c: Callable[[], Stepper],
    scenario: Scenario,
    *,
    duration: float = 10.0,
    driver: str = "python",
    seed: int = 0,
    python_currents: list[float] | None = None,
) -> RunResult:
    """Run ``scenario`` in lockstep; the plant holds the ``driver``'s current (python or c).

    ``python_currents``: filled with the Python step's current of every sample.
    """
    from rwp_twin.control.layout import MODE_NAMES

    sensors = spec.params.sensors
    changes: dict[str, Any] = {k: v for k, v in (("pendulum_bias", scenario.bias),
                                 ("noise_std", scenario.noise)) if v is not None}
    params = dataclasses.replace(spec.params,
                                 sensors=dataclasses.replace(sensors, **changes))
    plant = SimulatedPlant(params, rng_seed=seed)
    plant.reset(theta0=scenario.theta0)
    python = FirmwareReference(spec)
    c = make_c()
    python.arm()
    c.arm()
    steps = round(duration * spec.rate)
    intervals = sample_intervals(steps, spec.period, scenario.jitter, seed)
    kick_at = None if scenario.kick is None else scenario.kick[0]
    stale_from, stale_for = scenario.stale if scenario.stale else (math.inf, 0.0)
    frozen: tuple[float, float, float] | None = None
    worst, worst_at, now = 0.0, 0.0, 0.0
    for k in range(steps):
        if kick_at is not None and now >= kick_at:
            plant.kick(scenario.kick[1])  # type: ignore[index]
            kick_at = None
        reading = plant.reading()
        if stale_from <= now < stale_from + stale_for:
            frozen = frozen or reading
            reading = frozen
        elif frozen is not None:
            frozen = None
            python.arm()
            c.arm()
        y_theta, y_wheel, taken = reading
        i_python = python.step_at(now, taken, y_theta, y_wheel)
        i_c = c.step_at(now, taken, y_theta, y_wheel)
        if python_currents is not None:
            python_currents.append(i_python)
        difference = abs(i_c - i_python)
        if not difference <= worst:
            worst, worst_at = difference, now
        plant.advance(i_python if driver == "python" else i_c, float(intervals[k]))
        now += float(intervals[k])
    theta = abs(_wrap(float(plant.state[1])))
    mode = c.mode if driver == "c" else python.mode
    balanced = theta < FLOAT_TOLERANCE and (mode == MODE_BALANCE)
    trips = [what for kind, what, _ in python.events if kind == "safety"]
    falls = int(python.step.control.state[CS_FALLS])
    return RunResult(scenario.name, steps, worst, worst_at, theta, MODE_NAMES[mode],
                     bool(balanced), driver, trips, falls)


def verify(
    spec: ExportSpec,
    folder: Path | None = None,
    *,
    duration: float = 10.0,
    drive_c: bool | None = None,
) -> dict[str, Any]:
    """Compile the export (written to ``folder`` or a temporary one), run every scenario of
    its mode in lockstep and, for a float export, each again driven by the C; the report."""
    with tempfile.TemporaryDirectory(prefix="rwp-export-") as scratch:
        where = folder if folder is not None else Path(scratch) / "export"
        if folder is None:
            write_export(spec, where)
        real = header_real(where)
        library = build_host(where, Path(scratch) / "build")

        def make_c() -> Stepper:
            return CController(library, real)

        runs = [run_scenario(spec, make_c, s, duration=duration)
                for s in scenarios_for(spec.mode)]
        if drive_c is None:
            drive_c = real == "float"
        if drive_c:
            runs += [run_scenario(spec, make_c, s, duration=duration, driver="c")
                     for s in scenarios_for(spec.mode)]
    return report(spec, real, runs)


def report(spec: ExportSpec, real: str, runs: list[RunResult]) -> dict[str, Any]:
    """The ``--verify`` JSON: the largest difference, the bound, and each run.

    A double export passes when every lockstep run is within :data:`DOUBLE_BOUND`; a float
    export when every loop it drives itself ends balanced.
    """
    lockstep = [r for r in runs if r.driver == "python"]
    driven = [r for r in runs if r.driver == "c"]
    worst = max((r.max_abs_current_difference for r in lockstep), default=math.nan)
    bound = DOUBLE_BOUND if real == "double" else None
    within = None if bound is None else all(
        r.max_abs_current_difference <= bound for r in lockstep
    )
    balanced = all(r.balanced for r in driven) if driven else None
    ok = (within is not False) and (balanced is not False) and bool(lockstep)
    return {
        "estimator": spec.estimator_name,
        "mode": spec.mode,
        "real": real,
        "rate_hz": spec.rate,
        "max_abs_current_difference": worst,
        "bound": bound,
        "within_bound": within,
        "c_driven_all_balanced": balanced,
        "ok": ok,
        "runs": [r.to_dict() for r in runs],
    }


def max_difference(runs: list[dict[str, Any]]) -> float:
    """The largest difference of a report's runs [A]."""
    return float(np.max([r["max_abs_current_difference"] for r in runs]))
