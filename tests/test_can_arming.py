"""The arming watch alone, on a fake feedback intake and a fake link (issue 20 item 5).

:class:`ArmingWatch` reads the drives only through ``DriveReports`` and acts only through
``Link``; here both are test doubles, so no bus, protocol timing or emulator is involved.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NoReturn

import can
import pytest

from rwp_twin.can.arming import ARMING, ENABLED, ArmingWatch
from rwp_twin.can.feedback import FeedbackIntake
from rwp_twin.can.protocol import DriveEmergency, DriveStatus
from rwp_twin.can.rig import load_rig
from rwp_twin.can.startup import StartupStep

RIG = load_rig(Path(__file__).resolve().parents[1] / "hardware" / "emulated-odrive.toml")
WHEEL = RIG.wheel.node
CLOSED_LOOP = 8


class LinkFailedError(Exception):
    pass


class FakeLink:
    def __init__(self) -> None:
        self.sent: list[can.Message] = []
        self.logged: list[str] = []

    def send(self, frame: can.Message) -> None:
        self.sent.append(frame)

    def fail(self, reason: str) -> NoReturn:
        raise LinkFailedError(reason)

    def log(self, what: str) -> None:
        self.logged.append(what)


class OneStepProtocol:
    """No connect steps; one start-up frame answered by any status of the wheel."""

    name = "fake"

    def connect_steps(self) -> list[StartupStep]:
        return []

    def startup_steps(self, node: int, current_limit: float, speed: float) -> list[StartupStep]:
        frame = can.Message(arbitration_id=0x7, data=b"\x08", is_extended_id=False)

        def check(event: Any) -> bool | None:
            return True if isinstance(event, DriveStatus) and event.node == node else None

        return [StartupStep("closed loop", (frame,), check, "report closed loop")]

    def describe_errors(self, errors: int) -> str:
        return f"errors 0x{errors:x}" if errors else ""


def _status(t: float, enabled: bool = True, errors: int = 0, node: int = WHEEL) -> DriveStatus:
    name = "CLOSED_LOOP_CONTROL" if enabled else "IDLE"
    return DriveStatus(node, t, CLOSED_LOOP if enabled else 1, name, enabled, errors)


def _armed() -> tuple[ArmingWatch, FeedbackIntake, FakeLink]:
    protocol: Any = OneStepProtocol()
    intake = FeedbackIntake(RIG, protocol.describe_errors)
    link = FakeLink()
    watch = ArmingWatch(RIG, protocol, intake, link)
    watch.step_connect(0.0)  # nothing to set up for this protocol: done, nothing sent
    assert watch.connect.done and link.sent == []
    watch.arm()
    assert (watch.state, watch.startup_pending) == (ARMING, True)
    assert [f.arbitration_id for f in watch.start_up(1.0)] == [0x7]
    return watch, intake, link


def _feed(watch: ArmingWatch, intake: FeedbackIntake, event: Any) -> None:
    watch.take(event)
    intake.take(event)


def test_the_watch_enables_on_a_fresh_closed_loop_status_only() -> None:
    watch, intake, link = _armed()
    _feed(watch, intake, _status(0.5))  # from before the start-up: old news
    watch.watch(1.01)
    assert watch.state == ARMING
    _feed(watch, intake, _status(1.02))
    watch.watch(1.02)
    assert watch.state == ENABLED and link.logged[-1].startswith("enabled: node 0 reports")


def test_an_armed_drive_whose_heartbeat_stops_is_a_fault_named_by_the_watch() -> None:
    watch, intake, _ = _armed()
    _feed(watch, intake, _status(1.02))
    _feed(watch, intake, _status(1.02, node=RIG.pendulum.node))
    watch.watch(1.02)
    assert watch.state == ENABLED
    watch.watch(1.02 + RIG.safety.heartbeat_timeout - 1e-9)  # just inside the limit: fine
    with pytest.raises(LinkFailedError, match=r"no heartbeat from the wheel node 0 for \d+ ms"):
        watch.watch(1.03 + RIG.safety.heartbeat_timeout)


def test_an_emergency_or_an_error_while_armed_is_a_fault() -> None:
    watch, intake, _ = _armed()
    _feed(watch, intake, DriveEmergency(WHEEL, 1.01, 0x2310, 0, "0x2310 current"))
    with pytest.raises(LinkFailedError, match="wheel node 0 sent an emergency: 0x2310 current"):
        watch.watch(1.01)
    watch, intake, _ = _armed()
    _feed(watch, intake, _status(1.02))
    watch.watch(1.02)
    _feed(watch, intake, _status(1.03, errors=0x20))
    reported = "wheel node 0 reports state CLOSED_LOOP_CONTROL, errors 0x20"
    with pytest.raises(LinkFailedError, match=reported):
        watch.watch(1.03)


def test_an_unanswered_start_up_times_out_naming_the_step_and_the_drive() -> None:
    watch, _, _ = _armed()
    timeout = RIG.safety.startup_timeout
    watch.watch(1.0 + timeout / 2)
    unanswered = r"did not report closed loop within 1 s \(no heartbeat heard"
    with pytest.raises(LinkFailedError, match=unanswered):
        watch.watch(1.0 + timeout * 1.01)
