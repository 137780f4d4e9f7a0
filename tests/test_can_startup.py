"""The shared start-up sequencer: steps in order, answers after the request only, refusals, time."""

from __future__ import annotations

import can
import pytest

from rwp_twin.can.protocol import NodeHeartbeat, SdoAnswer
from rwp_twin.can.startup import StartupSequence, StartupStep


def _frame(n: int) -> can.Message:
    return can.Message(arbitration_id=0x600 + n, data=bytes(8), is_extended_id=False)


def _acknowledged(event: object) -> bool | str | None:
    if isinstance(event, SdoAnswer):
        return True if event.abort_code == 0 else f"abort 0x{event.abort_code:08X}"
    return None


def _answer(t: float, code: int = 0) -> SdoAnswer:
    return SdoAnswer(1, t, 0x6060, 0, code)


def test_steps_go_out_one_at_a_time_and_only_later_answers_count() -> None:
    steps = [
        StartupStep("nmt", (_frame(0),)),  # nothing to wait for: goes out with the next one
        StartupStep("mode", (_frame(1),), _acknowledged),
        StartupStep("enable", (_frame(2),), _acknowledged),
    ]
    sequence = StartupSequence(steps, timeout=1.0)
    sent = sequence.frames(10.0)
    assert [f.arbitration_id for f in sent] == [0x600, 0x601], "the wait step stops the batch"
    assert sequence.frames(10.001) == [], "a step's frames go out once"
    sequence.take(_answer(9.999))
    assert sequence.current is steps[1], "an answer older than the request says nothing"
    sequence.take(NodeHeartbeat(1, 10.01, "OPERATIONAL"))
    assert sequence.current is steps[1]
    sequence.take(_answer(10.02))
    assert [f.arbitration_id for f in sequence.frames(10.03)] == [0x602]
    sequence.take(_answer(10.04))
    assert sequence.done and sequence.completed == ["nmt", "mode", "enable"]


def test_a_refusal_names_the_step_and_the_answer() -> None:
    sequence = StartupSequence([StartupStep("mode", (_frame(1),), _acknowledged)], 1.0)
    sequence.frames(0.0)
    sequence.take(_answer(0.1, 0x06090030))
    assert sequence.failure is not None and not sequence.done
    assert (sequence.failure.step.name, sequence.failure.answer) == ("mode", "abort 0x06090030")


def test_silence_expires_after_the_timeout_not_before() -> None:
    sequence = StartupSequence([StartupStep("mode", (_frame(1),), _acknowledged, "answer")], 0.5)
    sequence.frames(1.0)
    assert sequence.expire(1.5) is None, "exactly the timeout is still in time"
    failure = sequence.expire(1.5001)
    assert failure is not None and failure.timed_out and "0.5 s" in failure.answer


def test_a_timeout_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        StartupSequence([], 0.0)
