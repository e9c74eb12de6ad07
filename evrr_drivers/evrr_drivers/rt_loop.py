"""A periodic loop on absolute monotonic deadlines, in its own thread, set up as real-time as
the process is permitted to be (the shape of ros2_control's control-node loop, in Python).

Per cycle: sleep until the deadline (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME), optionally
stopping `spin_ns` early and busy-waiting the rest), call step(deadline_ns, wake_ns), record
timing. A cycle that ends after the next deadline is an overrun and the next cycle starts at
once; a loop more than a whole period behind drops the missed deadlines (counted as skipped)
instead of bursting through them.

Real-time set-up, each step warning (never failing) where not permitted:
- SCHED_FIFO at `sched_priority` (0: leave the scheduler alone) and CPU affinity, for the
  loop thread only;
- timer slack 1 ns (the default 50 us slack of SCHED_OTHER threads shows up as lateness);
- mlockall(MCL_CURRENT | MCL_FUTURE) when `lock_memory`;
- garbage collection: gc.collect() + gc.freeze() at start, gc.disable(); the loop runs the
  young-generation collections itself right after a cycle, only when at least half a period of
  slack remains, and a full one rarely. Restored when the loop stops;
- sys.setswitchinterval(switch_interval_s): CPython's default 5 ms GIL switch interval would let
  any other thread of the process (the executor) hold the loop back by whole cycles;
- SCHED_FIFO at `executor_sched_priority` (below the loop's; only when the loop itself is FIFO)
  for the process's other SCHED_OTHER threads (the rclpy executor, the middleware's, the CAN
  bus notifier), set back when the loop stops: a thread the machine's other programs preempt
  while it holds the GIL stalls the loop for as long as it stays off the CPU (measured,
  composed pipeline beside two busy processes on 2 cores: 131 and 123 skipped cycles in
  2 x 10 s with them at normal priority, 14 and 38 at FIFO 40; README, "Real-time set-up").
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from evrr_msgs_py.sched import raise_threads, restore_threads

from .loop_stats import LoopStats

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
MCL_CURRENT = 1
MCL_FUTURE = 2
NS_PER_S = 1_000_000_000

GC_YOUNG_EVERY = 100  # cycles between generation-0 collections
GC_MIDDLE_EVERY = 1_000  # cycles between generation-1 collections
GC_FULL_EVERY = 60_000  # cycles between full collections (frozen objects are not scanned)

Step = Callable[[int, int], None]


class RtSetupError(ValueError):
    """Loop settings that can never work (not a permission problem)."""


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_libc() -> ctypes.CDLL | None:
    try:
        # ctypes.CDLL releases the GIL during foreign calls: the executor runs while we sleep.
        return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    except OSError:
        return None


_LIBC = _load_libc()


@dataclass(frozen=True)
class RtSettings:
    period_ns: int
    sched_priority: int = 0  # SCHED_FIFO priority 1..99; 0 = don't ask
    cpu_affinity: tuple[int, ...] = ()  # CPUs for the loop thread; () = don't pin
    lock_memory: bool = False
    spin_ns: int = 0  # wake this early and busy-wait to the deadline (0 = pure sleep)
    switch_interval_s: float = 0.0005
    manage_gc: bool = True
    # SCHED_FIFO for the process's other threads, with a FIFO loop only; 0 = leave them
    executor_sched_priority: int = 0

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise RtSetupError(f"period_ns must be > 0, got {self.period_ns}")
        if not 0 <= self.sched_priority <= 99:
            raise RtSetupError(f"sched_priority must be in [0, 99], got {self.sched_priority}")
        if any(c < 0 for c in self.cpu_affinity):
            raise RtSetupError(f"cpu_affinity entries must be >= 0, got {list(self.cpu_affinity)}")
        if not 0 <= self.executor_sched_priority <= 98:
            raise RtSetupError(
                f"executor_sched_priority must be in [0, 98], got {self.executor_sched_priority}")
        if 0 < self.sched_priority <= self.executor_sched_priority:
            # At or above the loop they would preempt it instead of serving it.
            raise RtSetupError(
                f"executor_sched_priority ({self.executor_sched_priority}) must be below "
                f"sched_priority ({self.sched_priority}), or 0")
        if not 0 <= self.spin_ns < self.period_ns:
            raise RtSetupError(f"spin_ns must be in [0, period), got {self.spin_ns}")
        if not 0.0 < self.switch_interval_s <= 0.005:
            raise RtSetupError(
                f"switch_interval_s must be in (0, 0.005] s, got {self.switch_interval_s}"
            )


class AbsoluteSleeper:
    """Sleep until an absolute CLOCK_MONOTONIC time (ns), the same clock as
    time.monotonic_ns(); preallocated timespec, no allocation per call beyond ints."""

    def __init__(self, spin_ns: int = 0) -> None:
        self.spin_ns = int(spin_ns)
        self._ts = _Timespec()
        self._ts_ref = ctypes.byref(self._ts)
        self._nanosleep = getattr(_LIBC, "clock_nanosleep", None) if _LIBC is not None else None

    @property
    def uses_clock_nanosleep(self) -> bool:
        return self._nanosleep is not None

    def sleep_until(self, deadline_ns: int) -> None:
        target = deadline_ns - self.spin_ns
        if self._nanosleep is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(target, NS_PER_S)
            # Returns EINTR (4) on a signal: sleep again to the same absolute time.
            while self._nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ts_ref, None) == 4:
                pass
        else:
            remaining = target - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining / NS_PER_S)
        if self.spin_ns:
            now = time.monotonic_ns
            while now() < deadline_ns:
                pass


@dataclass
class RtReport:
    """What the real-time set-up achieved (warnings name what was not permitted)."""

    warnings: list[str] = field(default_factory=list)
    sched_fifo: bool = False
    affinity: tuple[int, ...] = ()
    memory_locked: bool = False
    timer_slack_set: bool = False
    clock_nanosleep: bool = False
    others_fifo: int = 0  # the process's other threads raised to executor_sched_priority


def _set_timer_slack(report: RtReport) -> None:
    prctl = getattr(_LIBC, "prctl", None) if _LIBC is not None else None
    if prctl is None:
        report.warnings.append("timer slack unchanged: prctl unavailable")
        return
    if prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0) != 0:
        report.warnings.append(f"timer slack unchanged: prctl errno {ctypes.get_errno()}")
        return
    report.timer_slack_set = True


def apply_thread_settings(settings: RtSettings, report: RtReport) -> None:
    """Affinity, scheduler and timer slack of the calling thread."""
    _set_timer_slack(report)
    if settings.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(settings.cpu_affinity))  # 0: the calling thread
            report.affinity = tuple(sorted(os.sched_getaffinity(0)))
        except (OSError, ValueError) as exc:
            report.warnings.append(
                f"cpu_affinity {list(settings.cpu_affinity)} not applied ({exc}); "
                f"the loop may run on any of CPUs {sorted(os.sched_getaffinity(0))}"
            )
    if settings.sched_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.sched_priority))
            report.sched_fifo = True
        except (OSError, AttributeError) as exc:
            report.warnings.append(
                f"SCHED_FIFO priority {settings.sched_priority} not permitted ({exc}); "
                "running at normal priority (grant CAP_SYS_NICE or an rtprio limit)"
            )


def lock_memory(report: RtReport) -> bool:
    mlockall = getattr(_LIBC, "mlockall", None) if _LIBC is not None else None
    if mlockall is None:
        report.warnings.append("memory not locked: mlockall unavailable")
        return False
    if mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        report.warnings.append(
            f"memory not locked: mlockall failed ({os.strerror(err)}); page faults may "
            "delay the loop (raise the memlock limit or grant CAP_IPC_LOCK)"
        )
        return False
    report.memory_locked = True
    return True


def unlock_memory() -> None:
    munlockall = getattr(_LIBC, "munlockall", None) if _LIBC is not None else None
    if munlockall is not None:
        munlockall()


class _GcGuard:
    """Process-wide gc state for the loop's lifetime; restored on release."""

    def __init__(self) -> None:
        self._was_enabled = gc.isenabled()
        # run_nodes froze the start-up heap already: releasing must not bring it back in view.
        self._was_frozen = gc.get_freeze_count() > 0

    def engage(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()

    def release(self) -> None:
        if not self._was_frozen:
            gc.unfreeze()
        if self._was_enabled:
            gc.enable()


class LoopThread:
    """The thread side every driver loop shares (PeriodicLoop, lockstep_clock.LockstepLoop)."""

    _thread: threading.Thread | None = None

    def join(self, timeout_s: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


class PeriodicLoop(LoopThread):
    """Runs step(deadline_ns, wake_ns) every period in a thread of its own.

    start() returns once the thread has applied its settings (RtReport); stop() ends the loop
    after the current cycle. An exception escaping step() ends the loop: it is kept in
    `error` and on_error(exc) is called from the loop thread.
    """

    def __init__(
        self,
        step: Step,
        settings: RtSettings,
        stats: LoopStats | None = None,
        name: str = "evrr_rt_loop",
        on_error: Callable[[BaseException], None] | None = None,
        max_cycles: int | None = None,
    ) -> None:
        self.step = step
        self.settings = settings
        self.stats = stats if stats is not None else LoopStats(settings.period_ns)
        self.name = name
        self.on_error = on_error
        self.max_cycles = max_cycles
        self.report = RtReport()
        self.error: BaseException | None = None
        self.thread_cpu_ns = 0
        self.wall_ns = 0
        self._stop = False
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._raised: list[int] = []  # other threads set to SCHED_FIFO by start()

    # -- control (any thread) -------------------------------------------------------------
    def start(self, timeout_s: float = 5.0) -> RtReport:
        if self._thread is not None:
            raise RuntimeError("loop already started")
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"loop thread did not start within {timeout_s} s")
        s = self.settings
        if s.executor_sched_priority and self.report.sched_fifo and self.error is None:
            # The loop thread is FIFO already, so it is not among the SCHED_OTHER ones.
            self._raised, warnings = raise_threads(s.executor_sched_priority)
            self.report.others_fifo = len(self._raised)
            self.report.warnings.extend(warnings)
        return self.report

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop = True
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        restore_threads(self._raised)
        self._raised = []

    # -- the loop thread -----------------------------------------------------------------
    def _run(self) -> None:
        s = self.settings
        report = self.report
        gc_guard = _GcGuard() if s.manage_gc else None
        previous_switch = sys.getswitchinterval()
        locked = False
        try:
            apply_thread_settings(s, report)
            if s.lock_memory:
                locked = lock_memory(report)
            sys.setswitchinterval(s.switch_interval_s)
            if gc_guard is not None:
                gc_guard.engage()
            sleeper = AbsoluteSleeper(s.spin_ns)
            report.clock_nanosleep = sleeper.uses_clock_nanosleep
        except BaseException as exc:  # settings are applied before anything runs
            self.error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            self._cycles(sleeper)
        except BaseException as exc:
            self.error = exc
            if self.on_error is not None:
                self.on_error(exc)
        finally:
            sys.setswitchinterval(previous_switch)
            if gc_guard is not None:
                gc_guard.release()
            if locked:
                unlock_memory()

    def _cycles(self, sleeper: AbsoluteSleeper) -> None:
        period = self.settings.period_ns
        step = self.step
        stats = self.stats
        record = stats.record
        now = time.monotonic_ns
        collect = gc.collect if self.settings.manage_gc else None
        half = period // 2
        max_cycles = self.max_cycles
        cpu0 = time.thread_time_ns()
        t0 = now()
        deadline = t0 + period
        cycle = 0
        while not self._stop:
            sleeper.sleep_until(deadline)
            wake = now()
            step(deadline, wake)
            end = now()
            record(deadline, wake, end)
            cycle += 1
            if max_cycles is not None and cycle >= max_cycles:
                break
            deadline += period
            if end >= deadline + period:
                missed = (end - deadline) // period
                deadline += missed * period
                stats.record_skipped(missed)
            # Collect only right after a cycle, with at least half a period of slack left.
            if collect is not None and cycle % GC_YOUNG_EVERY == 0 and deadline - now() > half:
                g0 = now()
                collect(
                    2 if cycle % GC_FULL_EVERY == 0 else 1 if cycle % GC_MIDDLE_EVERY == 0 else 0
                )
                stats.record_gc(now() - g0)
        self.thread_cpu_ns = time.thread_time_ns() - cpu0
        self.wall_ns = now() - t0


def parse_affinity(values: Sequence[int]) -> tuple[int, ...]:
    """Parameter value -> CPU set; [-1] (ROS can't carry a typed empty list) or [] = none."""
    cpus = tuple(int(v) for v in values if int(v) != -1)
    if any(c < 0 for c in cpus):
        raise RtSetupError(f"cpu_affinity entries must be CPU numbers >= 0 (or [-1] = none), got {list(values)}")
    return tuple(sorted(set(cpus)))
