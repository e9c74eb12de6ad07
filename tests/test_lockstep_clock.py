"""The lockstep clock without ROS (evrr_drivers.lockstep_clock): what the gate waits for, when
a participant counts as lost, and the loop that never runs past a permit."""

from __future__ import annotations

import threading
import time

import pytest
from evrr_drivers.lockstep_clock import LockstepGate, LockstepLoop
from hypothesis import given, settings
from hypothesis import strategies as st

MS = 1_000_000


class FakeClock:
    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


def never() -> bool:
    return False


def test_gate_holds_until_every_participant_permits_and_the_answer_comes() -> None:
    clock = FakeClock()
    gate = LockstepGate(["monitor", "jump_controller"], "jump_controller", 5000 * MS, clock)
    assert gate.missing() == ["monitor", "jump_controller"]
    gate.permit("monitor", 10 * MS)
    gate.permit("jump_controller", 2**62)
    assert gate.wait_start(never)
    gate.answered(1 * MS)
    # The clock may go from 1 ms to 2 ms: permits reach it, the state at 1 ms is answered.
    assert gate.wait_advance(2 * MS, 1 * MS, never) == []


def test_a_silent_holder_is_lost_a_talking_one_is_not() -> None:
    clock = FakeClock()
    gate = LockstepGate(["op", "monitor"], "", 1000 * MS, clock)
    gate.permit("op", 5 * MS)
    gate.permit("monitor", 2**62)
    done: list = []

    def wait() -> None:
        done.append(gate.wait_advance(6 * MS, None, never))

    worker = threading.Thread(target=wait)
    worker.start()
    # The operator keeps repeating its permit (alive, holding on purpose): not lost.
    for _ in range(30):
        clock.t += 100 * MS
        gate.permit("op", 5 * MS)
        time.sleep(0.01)
    assert worker.is_alive() and not done
    # Then it falls silent: lost once timeout_ns has passed since it was last heard.
    clock.t += 999 * MS
    time.sleep(0.1)
    assert worker.is_alive()
    clock.t += 2 * MS
    worker.join(5.0)
    [lost] = done[0]
    assert lost.participant == "op" and "has sent nothing" in lost.reason
    assert gate.participants == ["monitor"] and gate.lost == [lost]


def test_an_unanswered_state_loses_the_command_source() -> None:
    clock = FakeClock()
    gate = LockstepGate(["jump_controller"], "jump_controller", 1000 * MS, clock)
    gate.permit("jump_controller", 2**62)
    done: list = []
    worker = threading.Thread(target=lambda: done.append(gate.wait_advance(8 * MS, 7 * MS,
                                                                           never)))
    worker.start()
    time.sleep(0.05)
    clock.t += 1000 * MS
    worker.join(5.0)
    [lost] = done[0]
    assert "no command from 'jump_controller' answering the state at t = 0.007 s" in lost.reason
    assert gate.command_source == "" and gate.participants == []


def test_permits_from_strangers_are_ignored_and_counted() -> None:
    gate = LockstepGate(["monitor"], "", 1000 * MS)
    assert not gate.permit("replay", 10 * MS)
    assert gate.unknown_permits == 1 and gate.missing() == ["monitor"]


@pytest.mark.parametrize(("participants", "source"), [(["a"], "b"), ([], "a")])
def test_a_command_source_must_be_a_participant(participants, source) -> None:
    with pytest.raises(ValueError, match="command source"):
        LockstepGate(participants, source, 1000 * MS)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=40), min_size=1, max_size=8))
def test_the_loop_never_runs_past_the_smallest_permit(holds: list[int]) -> None:
    """Whatever permits come, in which steps: no state is stamped beyond the newest permit, and
    every period is stepped once, in order."""
    gate = LockstepGate(["op"], "", 60_000 * MS)
    stamps: list[int] = []
    clocks: list[int] = []
    permits = [0]

    def step(t: int, _wake: int) -> None:
        assert t <= permits[-1], (t, permits[-1])
        stamps.append(t)

    loop = LockstepLoop(step, MS, gate, clocks.append, on_lost=lambda lost: None)
    gate.permit("op", 0)
    loop.start()
    try:
        total = 0
        for k in holds:
            total += k
            permits.append(total * MS)
            gate.permit("op", total * MS)
            deadline = time.monotonic() + 5.0
            while (not stamps or stamps[-1] < total * MS) and time.monotonic() < deadline:
                time.sleep(0.001)
            time.sleep(0.002)  # give it the chance to run past (it must not)
            assert stamps[-1] == total * MS
    finally:
        loop.stop()
    assert stamps == clocks == list(range(MS, total * MS + MS, MS))
