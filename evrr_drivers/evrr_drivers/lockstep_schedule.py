"""An operator's jump on the lockstep clock: position and start at fixed simulation times.

The operator is a lockstep participant (evrr_msgs_py.lockstep). Its permit stops the clock at
the time of its next command; once the state of that time has been answered (the command
stamped with it is seen), the controller has stepped exactly that state, so the command sent
now takes effect there, however long the machine took to get here. The operator then waits
for the transition the command causes (the controller sends its drive request before it, so
the driver has that too) and moves its permit on to the next command. The run ends, clock
held, at end_at: the whole run, idle time included, is the same on any machine.

ROS-free: the operator's node is reached through ScheduleOps (evrr_jump's Operator, the
tests' PipelineObserver).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

from evrr_msgs_py.jump import JumpCommandKind, JumpPhase

NS_PER_S = 1_000_000_000
# Wall-clock limits of each wait (the pipeline, not the machine, decides how long a simulated
# second takes: ~1 s for a separate-process pipeline on an idle 2-core machine).
START_TIMEOUT_S = 60.0  # the paused start: every participant up
STEP_TIMEOUT_S = 120.0  # the clock running to the next command
ANSWER_TIMEOUT_S = 10.0  # a transition to arrive after its command


class ScheduleOps(Protocol):
    def permit(self, until_ns: int) -> None: ...
    def answered_ns(self) -> int: ...  # the newest state answered by a current command
    def send(self, kind: JumpCommandKind) -> None: ...
    def current_phase(self) -> JumpPhase | None: ...
    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool: ...


@dataclass(frozen=True)
class LockstepSchedule:
    """Simulation times [s] of the run's commands and of its end."""

    position_at_s: float = 0.1
    start_at_s: float = 1.5
    end_at_s: float = 4.0

    def __post_init__(self) -> None:
        times = (self.position_at_s, self.start_at_s, self.end_at_s)
        if not all(math.isfinite(t) for t in times) or not 0.0 < times[0] < times[1] < times[2]:
            raise ValueError(f"lockstep schedule: need 0 < position_at ({times[0]:g} s) < "
                             f"start_at ({times[1]:g} s) < end_at ({times[2]:g} s)")

    def stamps(self, period_ns: int) -> tuple[int, int, int]:
        """The three times as stamps of states (multiples of the control period)."""
        def on_grid(t_s: float) -> int:
            return max(1, round(t_s * NS_PER_S / period_ns)) * period_ns
        return (on_grid(self.position_at_s), on_grid(self.start_at_s), on_grid(self.end_at_s))


class ScheduleError(RuntimeError):
    """The scheduled run did not go as planned (the message says where)."""


def run_schedule(ops: ScheduleOps, schedule: LockstepSchedule, period_ns: int,
                 alive: Callable[[], bool] = lambda: True,
                 log: Callable[[str], None] = lambda _text: None) -> JumpPhase:
    """Position, start, run to the end; returns the final phase (done or fault) or raises
    ScheduleError."""
    t_pos, t_start, t_end = schedule.stamps(period_ns)

    def reach(stamp_ns: int, timeout_s: float, what: str) -> None:
        ops.permit(stamp_ns)
        if not ops.wait_for(lambda: ops.answered_ns() >= stamp_ns or not alive(), timeout_s):
            raise ScheduleError(
                f"{what}: the lockstep clock did not reach t = {stamp_ns / NS_PER_S:.3f} s within "
                f"{timeout_s:g} s of wall clock (newest answered state t = "
                f"{max(ops.answered_ns(), 0) / NS_PER_S:.3f} s; a paused start means the driver "
                "still waits for a participant's permit: its log names it)")
        if not alive():
            raise ScheduleError(f"{what}: a node exited")

    def expect(phases: Iterable[JumpPhase], what: str) -> JumpPhase:
        wanted = set(phases)
        ops.wait_for(lambda: ops.current_phase() in wanted or not alive(), ANSWER_TIMEOUT_S)
        phase = ops.current_phase()
        if phase not in wanted:
            raise ScheduleError(f"{what}: phase is {phase.value if phase else 'unknown'}, "
                                f"expected {' or '.join(sorted(p.value for p in wanted))}")
        return phase

    reach(t_pos, START_TIMEOUT_S, "start")
    log(f"positioning at t = {t_pos / NS_PER_S:.3f} s (simulation time)")
    ops.send(JumpCommandKind.POSITION)
    expect([JumpPhase.POSITIONING], "after 'position'")
    reach(t_start, STEP_TIMEOUT_S, "positioning")
    expect([JumpPhase.READY], f"at the scheduled start t = {t_start / NS_PER_S:.3f} s")
    log(f"jump at t = {t_start / NS_PER_S:.3f} s (simulation time)")
    ops.send(JumpCommandKind.START)
    expect([JumpPhase.BURST], "after 'start'")
    reach(t_end, STEP_TIMEOUT_S, "the jump")
    return expect([JumpPhase.DONE, JumpPhase.FAULT],
                  f"at the scheduled end t = {t_end / NS_PER_S:.3f} s")
