"""An operator's jump on the lockstep clock: position and start at fixed simulation times.

The operator is a lockstep participant (evrr_msgs_py.lockstep). Its permit stops the clock at
the time of its next command; once the state of that time has been answered (the command
stamped with it is seen), the controller has stepped exactly that state, so the command sent
now takes effect there, however long the machine took to get here. The operator then waits
for the transition the command causes (the controller sends its drive request before it, so
the driver has that too) and moves its permit on to the next command. The run ends, clock
held, at end_at, once the recorder has recorded that far: the whole run, idle time included,
is the same on any machine, and its bag holds every cycle of it.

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
    def recorded_ns(self) -> int: ...  # the newest state the recorder has recorded (-1: none)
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


def reach(ops: ScheduleOps, stamp_ns: int, timeout_s: float, what: str,
          alive: Callable[[], bool] = lambda: True) -> None:
    """Hold the clock at stamp_ns and wait until the state of that time has been answered."""
    ops.permit(stamp_ns)
    if not ops.wait_for(lambda: ops.answered_ns() >= stamp_ns or not alive(), timeout_s):
        raise ScheduleError(
            f"{what}: the lockstep clock did not reach t = {stamp_ns / NS_PER_S:.3f} s within "
            f"{timeout_s:g} s of wall clock (newest answered state t = "
            f"{max(ops.answered_ns(), 0) / NS_PER_S:.3f} s; a paused start means the driver "
            "still waits for a participant's permit: its log names it)")
    if not alive():
        raise ScheduleError(f"{what}: a node exited")


def expect(ops: ScheduleOps, phases: Iterable[JumpPhase], what: str,
           alive: Callable[[], bool] = lambda: True) -> JumpPhase:
    """Wait (briefly: the clock is held) for the controller's phase to be one of `phases`."""
    wanted = set(phases)
    ops.wait_for(lambda: ops.current_phase() in wanted or not alive(), ANSWER_TIMEOUT_S)
    phase = ops.current_phase()
    if phase not in wanted:
        raise ScheduleError(f"{what}: phase is {phase.value if phase else 'unknown'}, "
                            f"expected {' or '.join(sorted(p.value for p in wanted))}")
    return phase


def await_recorder(ops: ScheduleOps, alive: Callable[[], bool] = lambda: True) -> None:
    """Before our first permit, so with the clock paused on it: the recorder's first permit.
    Its later permits are measured against that one, its lead with nothing recorded
    (RecorderProgress); a reader that matched the recorder late (DDS discovery takes seconds
    on a loaded machine) would otherwise first see a permit of a running clock, and every
    recorded_ns after it would fall short by what was recorded until then (seen: 0.599 s, and
    a run's end 'not recorded' that was)."""
    if not ops.wait_for(lambda: ops.recorded_ns() >= 0 or not alive(), START_TIMEOUT_S):
        raise ScheduleError(
            f"start: no lockstep permit from the recorder within {START_TIMEOUT_S:g} s of wall "
            "clock (the monitor is a participant: is it running, on this ROS_DOMAIN_ID?)")
    if not alive():
        raise ScheduleError("start: a node exited")


def start_jump(ops: ScheduleOps, schedule: LockstepSchedule, period_ns: int,
               alive: Callable[[], bool] = lambda: True,
               log: Callable[[str], None] = lambda _text: None) -> None:
    """'position' at position_at, 'start' at start_at; returns in the burst, the clock held
    at start_at."""
    t_pos, t_start, _ = schedule.stamps(period_ns)
    await_recorder(ops, alive)
    reach(ops, t_pos, START_TIMEOUT_S, "start", alive)
    log(f"positioning at t = {t_pos / NS_PER_S:.3f} s (simulation time)")
    ops.send(JumpCommandKind.POSITION)
    expect(ops, [JumpPhase.POSITIONING], "after 'position'", alive)
    reach(ops, t_start, STEP_TIMEOUT_S, "positioning", alive)
    expect(ops, [JumpPhase.READY], f"at the scheduled start t = {t_start / NS_PER_S:.3f} s",
           alive)
    log(f"jump at t = {t_start / NS_PER_S:.3f} s (simulation time)")
    ops.send(JumpCommandKind.START)
    expect(ops, [JumpPhase.BURST], "after 'start'", alive)


def run_schedule(ops: ScheduleOps, schedule: LockstepSchedule, period_ns: int,
                 alive: Callable[[], bool] = lambda: True,
                 log: Callable[[str], None] = lambda _text: None) -> JumpPhase:
    """Position, start, run to the end; returns the final phase (done or fault) or raises
    ScheduleError."""
    start_jump(ops, schedule, period_ns, alive, log)
    t_end = schedule.stamps(period_ns)[2]
    reach(ops, t_end, STEP_TIMEOUT_S, "the jump", alive)
    phase = expect(ops, [JumpPhase.DONE, JumpPhase.FAULT],
                   f"at the scheduled end t = {t_end / NS_PER_S:.3f} s", alive)
    wait_recorded(ops, t_end, alive)
    return phase


def wait_recorded(ops: ScheduleOps, stamp_ns: int,
                  alive: Callable[[], bool] = lambda: True) -> None:
    """Wait until the recorder has recorded the state at stamp_ns (the clock held there), so
    stopping the pipeline now loses nothing of the run."""
    if not ops.wait_for(lambda: ops.recorded_ns() >= stamp_ns or not alive(), STEP_TIMEOUT_S):
        raise ScheduleError(f"the recorder did not record up to t = {stamp_ns / NS_PER_S:.3f} s "
                            f"(newest recorded: {ops.recorded_ns() / NS_PER_S:.3f} s)")


class RecorderProgress:
    """The recorder's progress read off its lockstep permits: its permit is the newest state
    it has recorded plus its lead, and its first permit (nothing recorded yet) is the lead
    itself (evrr_control.monitor)."""

    def __init__(self, recorder: str = "monitor") -> None:
        self.recorder = recorder
        self._first: int | None = None
        self._newest = -1

    def add(self, participant: str, until_ns: int) -> None:
        if participant != self.recorder:
            return
        if self._first is None:
            self._first = until_ns
        self._newest = max(self._newest, until_ns)

    def recorded_ns(self) -> int:
        return -1 if self._first is None else self._newest - self._first
