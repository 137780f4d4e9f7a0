"""Start-up sequencing shared by every drive protocol: send a step's frames, wait for its answer.

A protocol describes bringing a drive up as a list of :class:`StartupStep`:
the frames of one step (an SDO write, an NMT command, a controlword, the
ODrive's closed-loop request) and a check that recognises the drive's answer
among the decoded feedback events. :class:`StartupSequence` walks the list
without blocking: the backend asks it for frames once per tick and hands it
every event it decodes, so the control loop keeps its schedule while a drive
comes up. Only answers received after a step's frames went out count (an old
heartbeat says nothing about the new request). A check returning a string
fails the sequence with that string as the drive's answer; a step that hears
no answer within ``timeout`` fails as "did not <waiting_for>".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import can

# The step is the protocols' vocabulary (what DriveProtocol returns), so it lives with them;
# it is named here too, where the sequence walks it.
from rwp_twin.can.protocol import FeedbackEvent, StartupStep, StepCheck
from rwp_twin.errors import UserError

__all__ = ["StartupFailure", "StartupSequence", "StartupStep", "StepCheck"]


@dataclass(frozen=True)
class StartupFailure:
    """Why a sequence stopped: the step and the drive's answer (or the silence)."""

    step: StartupStep
    answer: str
    """The drive's answer in words, or ``no answer within 1 s``."""
    timed_out: bool = False


class StartupSequence:
    """Walks :class:`StartupStep` s one at a time on the caller's clock [s]."""

    def __init__(self, steps: Sequence[StartupStep], timeout: float) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise UserError(f"step timeout must be positive, got {timeout!r}")
        self.steps = tuple(steps)
        self.timeout = timeout
        self.index = 0
        self.failure: StartupFailure | None = None
        self._sent_at: float | None = None
        self.completed: list[str] = []
        """Names of the steps done, in order (for the backend's event log)."""
        self.retries = 0
        """Timed-out steps sent again (see :meth:`retry`)."""

    @property
    def done(self) -> bool:
        """Every step answered."""
        return self.failure is None and self.index >= len(self.steps)

    @property
    def current(self) -> StartupStep | None:
        """The step being waited on (None when done)."""
        return self.steps[self.index] if self.index < len(self.steps) else None

    def frames(self, now: float) -> list[can.Message]:
        """Frames to send now: those of the next steps not yet sent, up to one that waits."""
        out: list[can.Message] = []
        while self.failure is None and self._sent_at is None and self.current is not None:
            step = self.current
            out.extend(step.frames)
            self._sent_at = now
            if step.check is None:
                self._advance()
        return out

    def take(self, event: FeedbackEvent) -> None:
        """Offer a decoded event to the step being waited on."""
        step = self.current
        if step is None or step.check is None or self.failure is not None:
            return
        if self._sent_at is None or event.timestamp < self._sent_at:
            return
        verdict = step.check(event)
        if verdict is True:
            self._advance()
        elif isinstance(verdict, str):
            self.failure = StartupFailure(step, verdict)

    def expire(self, now: float) -> StartupFailure | None:
        """Fail the waiting step if its answer is overdue; the failure, if any."""
        if self.failure is None and self._sent_at is not None and self.current is not None:
            if now - self._sent_at > self.timeout:
                self.failure = StartupFailure(
                    self.current, f"no answer within {self.timeout:g} s", timed_out=True
                )
        return self.failure

    def retry(self, counted: bool = True) -> None:
        """Forget a timeout of the waiting step: its frames go out again with the next call.

        ``counted``: add it to :attr:`retries` (a retry while the node has not booted is not).
        """
        if self.failure is not None and self.failure.timed_out:
            self.failure = None
            self._sent_at = None
            self.retries += counted

    def _advance(self) -> None:
        step = self.steps[self.index]
        self.completed.append(step.name)
        self.index += 1
        self._sent_at = None
