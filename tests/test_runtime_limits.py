"""The supervisor's limits are visible to clients and bound the controller's.

A rig may tighten the supervisor (``safety_overrides``); the status and summary then report
the tightened limits, the controller's clamp and cut-off start no looser than them, and a
client asking to loosen them past the supervisor's is refused with the reason.
"""

from __future__ import annotations

from dataclasses import asdict

import pytest

from rwp_twin.params import rig
from rwp_twin.runtime.channel import CommandRejectedError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.runtime_fakes import ScriptedBackend

PERIOD = 1e-3


class TightRig(ScriptedBackend):
    """A rig whose driver allows 3 A (its rig file's current limit)."""

    def safety_overrides(self) -> dict[str, float]:
        return {"max_current": 3.0, "wheel_speed_limit": 200.0}


def _engine(backend, limits=None, **tunables):
    params = rig()
    backend.set(0.0)
    prepared = prepare(Tunables.defaults(params, **tunables), params, PERIOD)
    config = LoopConfig(rate=1000.0, arm=False, limits=limits)
    return LoopEngine(params, backend, prepared, config)


def _wire(engine, **changes):
    tunables = engine.prepared.tunables.replace(**changes)
    return prepare(tunables, rig(), PERIOD).to_wire()


def test_status_and_summary_report_the_supervisors_limits():
    engine = _engine(ScriptedBackend(), limits=SafetyLimits(tilt_limit=0.25, stale_limit=0.05))
    engine.step_headless()
    expected = asdict(SafetyLimits(tilt_limit=0.25, stale_limit=0.05))
    assert engine.report.status()["limits"] == expected
    assert engine.report.summary()["limits"] == expected


def test_a_rigs_tighter_limits_are_reported_and_narrow_the_controller_at_start():
    engine = _engine(TightRig())
    limits = engine.report.status()["limits"]
    assert (limits["max_current"], limits["wheel_speed_limit"]) == (3.0, 200.0)
    # Tunables.defaults gave the motor's 5 A; the loop starts the controller at 3 A.
    assert engine.prepared.tunables.max_current == 3.0
    assert engine.step.controller.max_current == 3.0
    assert engine.report.status()["tunables"]["max_current"] == 3.0
    (narrowed,) = [e for e in engine.report.events if e["what"] == "narrowed"]
    assert narrowed["reason"] == "max_current 5 → 3, the supervisor's"
    assert engine.prepared.tunables.tilt_limit == 0.3  # within the supervisor's: untouched


def test_the_controller_may_tighten_but_not_loosen_past_the_supervisor():
    engine = _engine(TightRig(), limits=SafetyLimits(tilt_limit=0.2))
    assert engine.prepared.tunables.tilt_limit == 0.2
    engine.step_headless()
    with pytest.raises(CommandRejectedError, match=(
            r"tunable max_current: 4 A is looser than the supervisor's 3 A \(fixed for this loop")):
        engine.handle("set_tunables", _wire(engine, max_current=4.0))
    with pytest.raises(CommandRejectedError, match=(
            r"tunable tilt_limit: 0\.25 rad is looser than the supervisor's 0\.2 rad")):
        engine.handle("set_tunables", _wire(engine, tilt_limit=0.25))
    assert engine.version == 1
    engine.handle("set_tunables", _wire(engine, max_current=2.5, tilt_limit=0.15))
    engine.step_headless()
    assert engine.step.controller.max_current == 2.5
    assert engine.step.controller.tilt_limit == 0.15


def test_limits_within_the_supervisors_start_unchanged():
    engine = _engine(ScriptedBackend(), max_current=2.0, tilt_limit=0.1)
    assert (engine.prepared.tunables.max_current, engine.prepared.tunables.tilt_limit) == (
        2.0, 0.1)
    assert not [e for e in engine.report.events if e["what"] == "narrowed"]
