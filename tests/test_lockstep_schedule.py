"""evrr_drivers.lockstep_schedule: the operator's side of a lockstep run, on a fake pipeline
(ScheduleOps) whose clock moves only as far as the operator's permits let it."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from evrr_drivers.lockstep_schedule import (
    LockstepSchedule,
    RecorderProgress,
    ScheduleError,
    run_schedule,
    start_jump,
)
from evrr_msgs_py.jump import JumpCommandKind, JumpPhase

PERIOD_NS = 1_000_000
LEAD_NS = 500_000_000
SCHEDULE = LockstepSchedule(0.1, 0.2, 0.3)


class FakePipeline:
    """A clock that runs to the operator's permit; a recorder whose permits (newest recorded
    + lead) reach the operator only after `recorder_matches_after` polls (its reader matched
    late); a controller that answers position/start with the phases of a jump."""

    def __init__(self, recorder_matches_after: int | None) -> None:
        self.events: list[str] = []
        self.clock_ns = -1  # newest state published (-1: paused start)
        self.progress = RecorderProgress()
        self.phase = JumpPhase.IDLE
        self._polls = 0
        self._matches_after = recorder_matches_after

    # -- ScheduleOps
    def permit(self, until_ns: int) -> None:
        self.events.append(f"permit {until_ns}")
        self.clock_ns = until_ns  # the clock runs at once to the permit (the recorder keeps up)
        if self.phase is JumpPhase.POSITIONING and until_ns >= 200 * PERIOD_NS:
            self.phase = JumpPhase.READY
        if self.phase is JumpPhase.BURST and until_ns >= 300 * PERIOD_NS:
            self.phase = JumpPhase.DONE

    def answered_ns(self) -> int:
        return self.clock_ns

    def send(self, kind: JumpCommandKind) -> None:
        self.events.append(f"send {kind.value}")
        self.phase = {JumpCommandKind.POSITION: JumpPhase.POSITIONING,
                      JumpCommandKind.START: JumpPhase.BURST}[kind]

    def current_phase(self) -> JumpPhase:
        return self.phase

    def recorded_ns(self) -> int:
        return self.progress.recorded_ns()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        for _ in range(5):  # a few polls stand in for the wall-clock wait
            self._deliver_recorder_permit()
            if predicate():
                return True
        return False

    def _deliver_recorder_permit(self) -> None:
        self._polls += 1
        if self._matches_after is not None and self._polls > self._matches_after:
            if self.progress.recorded_ns() < 0:
                self.events.append("recorder seen")
            self.progress.add("monitor", max(self.clock_ns, 0) + LEAD_NS)


def test_the_first_permit_waits_for_the_recorders_so_recorded_time_is_exact() -> None:
    ops = FakePipeline(recorder_matches_after=3)
    assert run_schedule(ops, SCHEDULE, PERIOD_NS) is JumpPhase.DONE
    first_permit = next(i for i, e in enumerate(ops.events) if e.startswith("permit"))
    assert ops.events.index("recorder seen") < first_permit, ops.events
    # Measured against the lead with nothing recorded: exactly the clock's time.
    assert ops.recorded_ns() == 300 * PERIOD_NS
    assert [e for e in ops.events if e.startswith("send")] == ["send position", "send start"]


def test_no_recorder_permit_is_a_named_error_and_the_clock_stays_paused() -> None:
    ops = FakePipeline(recorder_matches_after=None)
    with pytest.raises(ScheduleError, match="no lockstep permit from the recorder"):
        start_jump(ops, SCHEDULE, PERIOD_NS)
    assert not [e for e in ops.events if e.startswith(("permit", "send"))], ops.events
