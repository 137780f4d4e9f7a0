"""The lockstep: the compiled export and the Python step on the same closed loops.

Each scenario runs the twin's simulated plant for ``duration`` seconds. Every sample,
the reading goes to both the Python step (:class:`~rwp_twin.export.reference.FirmwareReference`)
and the C (through ctypes), and the plant then holds the Python step's current, so both
see the very same readings and any difference is the C's own. The report is the largest
|Δ current| [A] per scenario, the sample where it happened, and whether the loop did
what the scenario asks (balanced, swung up).

A float export cannot agree to 1e-9 A over a whole loop: its estimate drifts from the
double one, and the loop's decisions on thresholds then fall a sample apart. It is held to
two things instead:

- the loops it drives itself (``driver="c"``: the plant holds the C's current) must still
  balance and swing up (:data:`FLOAT_TOLERANCE`);
- the re-synchronised lockstep (``driver="resync"``): every sample the float build is set to
  the state of the double build (itself equal to the Python step, checked on the way), then
  both take the same reading, so a difference is one step's rounding alone; it must stay
  within :func:`float_step_bound`.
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
FLOAT_STEP_FLOOR = 1e-3
"""[A]: the part of :func:`float_step_bound` that is the float step's own arithmetic."""
HANGING = math.pi
"""θ [rad] of the pendulum hanging at rest."""


def float_step_bound(k3: float, wheel_angle: float, period: float) -> float:
    """Largest |Δ current| [A] one step of a float build may show against the double build
    from the same state: :data:`FLOAT_STEP_FLOOR` plus what the reading's float resolution
    does through the wheel-speed feedback, |K3|·ulp(|θ_r|)/period.

    The second term grows with the wheel angle θ_r [rad] the caller passes: a float holds it
    to one ulp (7.6e-6 rad at 100 rad), and the speed estimators difference it over a period
    (the rig at 1 kHz: 7e-4 A at 10 rad, 6e-3 A at 100 rad, 0.05 A at 1000 rad). Measured on
    every scenario and estimator kind, the worst step is 0.41 of this bound
    (docs/firmware.md)."""
    ulp = float(np.spacing(np.float32(abs(wheel_angle))))
    return FLOAT_STEP_FLOOR + abs(k3) * ulp / period


class ResyncSource(Protocol):
    """A build whose whole state another build can be set to (:class:`CController`)."""

    def arm(self) -> None: ...
    def step_at(self, now: float, t: float, theta: float, wheel_angle: float) -> float: ...
    def save(self) -> np.ndarray: ...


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
    max_step_ratio: float | None = None
    """``resync`` runs: the largest |Δ current| ÷ :func:`float_step_bound` (≤ 1 passes)."""
    max_double_difference: float | None = None
    """``resync`` runs: max |I_double C − I_Python| [A] on the way (≤ :data:`DOUBLE_BOUND`)."""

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
    resync_from: Callable[[], ResyncSource] | None = None,
) -> RunResult:
    """Run ``scenario`` in lockstep; the plant holds the ``driver``'s current (python or c).

    ``python_currents``: filled with the Python step's current of every sample.
    ``resync_from``: the re-synchronised lockstep (driver ``resync``, the plant on the
    Python step's current): each sample the C under test is loaded with this build's state
    before both step, and it is compared with this build, not with the Python step.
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
    source = resync_from() if resync_from is not None else None
    python.arm()
    c.arm()
    if source is not None:
        source.arm()
    k3 = float(spec.controller.K[2])
    worst_ratio, worst_double = 0.0, 0.0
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
            if source is not None:
                source.arm()
        y_theta, y_wheel, taken = reading
        i_python = python.step_at(now, taken, y_theta, y_wheel)
        if source is not None:
            c.load(source.save())  # type: ignore[attr-defined]
            i_reference = source.step_at(now, taken, y_theta, y_wheel)
            worst_double = max(worst_double, abs(i_reference - i_python))
        else:
            i_reference = i_python
        i_c = c.step_at(now, taken, y_theta, y_wheel)
        if python_currents is not None:
            python_currents.append(i_python)
        difference = abs(i_c - i_reference)
        if source is not None:
            ratio = difference / float_step_bound(k3, y_wheel, spec.period)
            worst_ratio = ratio if not ratio <= worst_ratio else worst_ratio
        if not difference <= worst:
            worst, worst_at = difference, now
        plant.advance(i_python if driver == "python" else i_c, float(intervals[k]))
        now += float(intervals[k])
    theta = abs(_wrap(float(plant.state[1])))
    mode = c.mode if driver == "c" else python.mode
    balanced = theta < FLOAT_TOLERANCE and (mode == MODE_BALANCE)
    trips = [what for kind, what, _ in python.events if kind == "safety"]
    falls = int(python.step.control.state[CS_FALLS])
    if source is not None:
        return RunResult(scenario.name, steps, worst, worst_at, theta, MODE_NAMES[mode],
                         bool(balanced), "resync", trips, falls, worst_ratio, worst_double)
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
        if real == "float":
            # The same export in double, built beside it: the state the float build is set to.
            double = Path(scratch) / "double"
            write_export(spec.with_real("double"), double)
            double_library = build_host(double, Path(scratch) / "build-double")

            def make_double() -> ResyncSource:
                return CController(double_library, "double")

            runs += [run_scenario(spec, make_c, s, duration=duration, resync_from=make_double)
                     for s in scenarios_for(spec.mode)]
    return report(spec, real, runs)


def report(spec: ExportSpec, real: str, runs: list[RunResult]) -> dict[str, Any]:
    """The ``--verify`` JSON: the largest difference, the bound, and each run.

    A double export passes when every lockstep run is within :data:`DOUBLE_BOUND`; a float
    export when every loop it drives itself ends balanced and every re-synchronised step is
    within :func:`float_step_bound` (the double build it was set from equal to the Python
    step within :data:`DOUBLE_BOUND`).
    """
    lockstep = [r for r in runs if r.driver == "python"]
    driven = [r for r in runs if r.driver == "c"]
    resynced = [r for r in runs if r.driver == "resync"]
    worst = max((r.max_abs_current_difference for r in lockstep), default=math.nan)
    bound = DOUBLE_BOUND if real == "double" else None
    within = None if bound is None else all(
        r.max_abs_current_difference <= bound for r in lockstep
    )
    step_ratio = max((r.max_step_ratio or 0.0 for r in resynced), default=None)
    if resynced:
        within = all((r.max_step_ratio or 0.0) <= 1.0
                     and (r.max_double_difference or 0.0) <= DOUBLE_BOUND for r in resynced)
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
        "float_step_bound": ("1e-3 A + |K3|·ulp(|wheel angle|)/period, one step from the "
                             "double build's state" if resynced else None),
        "max_float_step_ratio": step_ratio,
        "max_float_step_difference": max((r.max_abs_current_difference for r in resynced),
                                         default=None),
        "c_driven_all_balanced": balanced,
        "ok": ok,
        "runs": [r.to_dict() for r in runs],
    }


def max_difference(runs: list[dict[str, Any]]) -> float:
    """The largest difference of a report's runs [A]."""
    return float(np.max([r["max_abs_current_difference"] for r in runs]))
