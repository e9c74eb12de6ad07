"""The lockstep clock: simulation time that advances one control period only when every
participant lets it (ROS-free; the driver node wires it to its topics).

The contract (evrr_msgs_py.lockstep): participants publish permits, "the clock may reach
until_ns"; a command source answers every state. The loop thread, per period:

1. waits until every participant's permit reaches the next time and, when a command source is
   expected, until the command answering the previous state has arrived;
2. paces to `real_time_factor` (0: as fast as the participants allow);
3. publishes the new time (/clock) and runs one cycle of the driver (exchange, publish).

Before the first period it waits, without a limit, for a permit from every participant (a
paused start, as Gazebo's). After that, a participant that holds the clock and has not been
heard from (its permits repeat every KEEPALIVE_S while it lives) for `timeout_ns` of wall clock,
or a command source whose answer has not come for `timeout_ns`, is named: the driver faults
with that reason and the clock goes on without it, exactly as the real-time watchdog stops a
silent command stream. A participant that holds the clock on purpose and keeps talking (an
operator deciding, a recorder catching up) is waited for as long as it takes.

Nothing here depends on how fast the machine is: the same participants answering the same
states give the same run, idle or loaded.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .loop_stats import LoopStats
from .rt_loop import LoopThread, RtReport

NS_PER_S = 1_000_000_000
START_LOG_PERIOD_NS = 5 * NS_PER_S  # how often a paused start says whom it waits for
WAIT_SLICE_S = 0.05  # the loop re-checks its stop flag at least this often


@dataclass(frozen=True)
class LostParticipant:
    participant: str
    reason: str


class LockstepGate:
    """What the clock waits for. permit() and answered() come from the executor thread;
    wait_start() and wait_advance() run in the loop thread."""

    def __init__(self, participants: Sequence[str], command_source: str, timeout_ns: int,
                 now_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if timeout_ns <= 0:
            raise ValueError(f"timeout_ns must be > 0, got {timeout_ns}")
        if command_source and command_source not in participants:
            raise ValueError(f"command source {command_source!r} must be one of the "
                             f"participants {list(participants)}")
        self.timeout_ns = int(timeout_ns)
        self._now = now_ns
        self._cond = threading.Condition()
        self._permits: dict[str, int | None] = dict.fromkeys(participants)
        self._heard_ns: dict[str, int] = {}  # monotonic time of each one's newest permit
        self.command_source = command_source
        self._answered_ns = -1
        self.lost: list[LostParticipant] = []
        self.unknown_permits = 0  # permits from nodes that are not participants (ignored)

    # -- executor thread ------------------------------------------------------------------
    def permit(self, participant: str, until_ns: int) -> bool:
        with self._cond:
            if participant not in self._permits:
                self.unknown_permits += 1
                return False
            # The newest permit counts (one writer per participant: delivered in order); one
            # below the time already reached stops the clock where it is.
            self._permits[participant] = until_ns
            self._heard_ns[participant] = self._now()
            self._cond.notify_all()
            return True

    def answered(self, answers_stamp_ns: int) -> None:
        with self._cond:
            if answers_stamp_ns > self._answered_ns:
                self._answered_ns = answers_stamp_ns
                self._cond.notify_all()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    # -- inspection -----------------------------------------------------------------------
    @property
    def participants(self) -> list[str]:
        with self._cond:
            return list(self._permits)

    def missing(self) -> list[str]:
        """Participants that have not published a permit yet."""
        with self._cond:
            return [p for p, until in self._permits.items() if until is None]

    def permits(self) -> dict[str, int | None]:
        with self._cond:
            return dict(self._permits)

    # -- loop thread ----------------------------------------------------------------------
    def wait_start(self, stopped: Callable[[], bool],
                   log: Callable[[list[str]], None] | None = None) -> bool:
        """Block until every participant has a permit; False if stopped first."""
        next_log = self._now() + START_LOG_PERIOD_NS
        with self._cond:
            while True:
                missing = [p for p, until in self._permits.items() if until is None]
                if not missing:
                    return True
                if stopped():
                    return False
                if log is not None and self._now() >= next_log:
                    next_log += START_LOG_PERIOD_NS
                    log(missing)
                self._cond.wait(WAIT_SLICE_S)

    def wait_advance(self, next_ns: int, answer_for_ns: int | None,
                     stopped: Callable[[], bool]) -> list[LostParticipant]:
        """Block until the clock may reach next_ns (and, with a command source, until the
        state stamped answer_for_ns has been answered). Returns the participants lost on the
        way (their wait exceeded the limit): they no longer hold the clock."""
        lost: list[LostParticipant] = []
        answer_deadline = self._now() + self.timeout_ns
        limit_ms = self.timeout_ns / 1e6
        with self._cond:
            while not stopped():
                holders = [p for p, until in self._permits.items()
                           if until is None or until < next_ns]
                source = self.command_source
                unanswered = (bool(source) and answer_for_ns is not None
                              and self._answered_ns < answer_for_ns)
                if not holders and not unanswered:
                    break
                now = self._now()
                new: list[LostParticipant] = []
                if unanswered and now >= answer_deadline:
                    new.append(LostParticipant(source, (
                        f"lockstep: no command from '{source}' answering the state at "
                        f"t = {answer_for_ns / NS_PER_S:.3f} s within lockstep.timeout_ms = "
                        f"{limit_ms:g} (wall clock)")))
                    self.command_source = ""
                    self._permits.pop(source, None)
                for p in holders:
                    silent_ns = now - self._heard_ns.get(p, now)
                    if p in self._permits and silent_ns >= self.timeout_ns:
                        until = self._permits.pop(p)
                        new.append(LostParticipant(p, (
                            f"lockstep: participant '{p}' holds the clock at t = "
                            f"{(next_ns if until is None else until) / NS_PER_S:.3f} s and has "
                            f"sent nothing for lockstep.timeout_ms = {limit_ms:g} (wall "
                            "clock)")))
                if new:  # they no longer hold the clock: look again
                    lost += new
                    self.lost += new
                    continue
                self._cond.wait(WAIT_SLICE_S)
        return lost


class LockstepLoop(LoopThread):
    """Runs step(t_ns, t_ns) once per simulated period, in a thread of its own, paced by a
    LockstepGate. The same start()/stop()/running/error surface as rt_loop.PeriodicLoop."""

    def __init__(
        self,
        step: Callable[[int, int], None],
        period_ns: int,
        gate: LockstepGate,
        publish_clock: Callable[[int], None],
        on_lost: Callable[[LostParticipant], None],
        stats: LoopStats | None = None,
        real_time_factor: float = 0.0,
        name: str = "evrr_lockstep_loop",
        on_error: Callable[[BaseException], None] | None = None,
        on_waiting: Callable[[list[str]], None] | None = None,
        max_cycles: int | None = None,
    ) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if not real_time_factor >= 0.0:
            raise ValueError(f"real_time_factor must be >= 0, got {real_time_factor}")
        self.step = step
        self.period_ns = int(period_ns)
        self.gate = gate
        self.publish_clock = publish_clock
        self.on_lost = on_lost
        self.stats = stats if stats is not None else LoopStats(period_ns)
        self.real_time_factor = float(real_time_factor)
        self.name = name
        self.on_error = on_error
        self.on_waiting = on_waiting
        self.max_cycles = max_cycles
        self.report = RtReport()
        self.error: BaseException | None = None
        self.sim_time_ns = 0
        self.started = threading.Event()  # the clock has left its paused start
        self.thread_cpu_ns = 0
        self.wall_ns = 0
        self._stop = False
        self._thread: threading.Thread | None = None

    def start(self, timeout_s: float = 5.0) -> RtReport:
        del timeout_s  # nothing to set up: no real-time settings in lockstep
        if self._thread is not None:
            raise RuntimeError("loop already started")
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self.report

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop = True
        self.gate.wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def _stopped(self) -> bool:
        return self._stop

    def _run(self) -> None:
        try:
            if self.gate.wait_start(self._stopped, self.on_waiting):
                self.started.set()
                self._cycles()
        except BaseException as exc:
            self.error = exc
            if self.on_error is not None:
                self.on_error(exc)

    def _cycles(self) -> None:
        period, gate, step = self.period_ns, self.gate, self.step
        record = self.stats.record
        now = time.monotonic_ns
        rtf = self.real_time_factor
        cpu0 = time.thread_time_ns()
        wall0 = now()
        t = 0
        cycle = 0
        while not self._stop:
            nxt = t + period
            for lost in gate.wait_advance(nxt, t if t > 0 else None, self._stopped):
                self.on_lost(lost)
            if self._stop:
                break
            if rtf > 0.0:
                ahead_ns = wall0 + int(nxt / rtf) - now()
                if ahead_ns > 0:
                    time.sleep(ahead_ns / NS_PER_S)
            t = nxt
            self.sim_time_ns = t
            w0 = now()
            self.publish_clock(t)
            step(t, t)
            record(w0, w0, now())  # work per cycle (no deadline in lockstep)
            cycle += 1
            if self.max_cycles is not None and cycle >= self.max_cycles:
                break
        self.thread_cpu_ns = time.thread_time_ns() - cpu0
        self.wall_ns = now() - wall0
