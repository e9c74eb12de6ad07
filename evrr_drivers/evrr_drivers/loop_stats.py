"""Timing and command statistics of the 1 kHz loop.

The loop writes one sample per cycle into preallocated ring buffers (no allocation in the
cycle beyond Python's own int boxing); summaries (percentiles, mean/std) are computed outside
the cycle, by the diagnostics timer or the benchmark.

Definitions (all times on the monotonic clock, ns):
- lateness of cycle n: wake-up time - deadline n (>= 0 up to clock read noise);
- period of cycle n: wake-up n - wake-up n-1;
- overrun: cycle n's work ended after deadline n+1, so cycle n+1 cannot start on time;
- skipped: deadlines dropped after the loop fell more than one whole period behind;
- long period: wake-up to wake-up over two periods, a gap the loop itself leaves in the
  stamps of what it publishes (a late wake-up or dropped deadlines).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_CAPACITY = 1 << 14  # 16.4 s of history at 1 kHz


@dataclass(frozen=True)
class TimingSummary:
    """Loop timing over a window of cycles (counts are totals since start). Times in us."""

    cycles_total: int
    window_cycles: int
    period_mean_us: float
    period_std_us: float
    period_min_us: float
    period_max_us: float
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_p999_us: float
    lateness_max_us: float
    lateness_max_total_us: float
    work_p50_us: float
    work_max_us: float
    overruns: int
    skipped_cycles: int
    long_periods: int
    gc_collections: int
    gc_pause_max_us: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


class LoopStats:
    """Per-cycle timing samples in ring buffers of `capacity` cycles."""

    def __init__(self, period_ns: int, capacity: int = DEFAULT_CAPACITY) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        self.period_ns = int(period_ns)
        self.capacity = int(capacity)
        self._lateness = np.zeros(self.capacity, dtype=np.int64)
        self._period = np.zeros(self.capacity, dtype=np.int64)
        self._work = np.zeros(self.capacity, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        self.cycles = 0
        self.overruns = 0
        self.skipped_cycles = 0
        self.long_periods = 0
        self.lateness_max_ns = 0
        self.gc_collections = 0
        self.gc_pause_max_ns = 0
        self._prev_wake_ns = 0

    def record(self, deadline_ns: int, wake_ns: int, end_ns: int) -> None:
        """One cycle: woke at wake_ns for deadline_ns, finished its work at end_ns."""
        i = self.cycles % self.capacity
        late = wake_ns - deadline_ns
        self._lateness[i] = late
        self._work[i] = end_ns - wake_ns
        # The first cycle has no predecessor: store the nominal period, not a bogus gap.
        period = wake_ns - self._prev_wake_ns if self.cycles else self.period_ns
        self._period[i] = period
        if period > 2 * self.period_ns:
            self.long_periods += 1
        self._prev_wake_ns = wake_ns
        if late > self.lateness_max_ns:
            self.lateness_max_ns = late
        if end_ns > deadline_ns + self.period_ns:
            self.overruns += 1
        self.cycles += 1

    def record_skipped(self, n: int) -> None:
        # The stall itself shows in the period of the next cycle (period_max).
        self.skipped_cycles += n

    def record_gc(self, pause_ns: int) -> None:
        self.gc_collections += 1
        if pause_ns > self.gc_pause_max_ns:
            self.gc_pause_max_ns = pause_ns

    def window(self, last: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (lateness, period, work) of the newest `last` cycles (all held if None),
        oldest first."""
        held = min(self.cycles, self.capacity)
        n = held if last is None else max(0, min(int(last), held))
        end = self.cycles % self.capacity
        idx = (np.arange(end - n, end) % self.capacity) if n else np.zeros(0, dtype=np.int64)
        return self._lateness[idx].copy(), self._period[idx].copy(), self._work[idx].copy()

    def summary(self, last: int | None = None) -> TimingSummary:
        lateness, period, work = self.window(last)
        # A writer may advance while we copy: summaries are diagnostics, not accounting.
        if lateness.size == 0:
            zero = 0.0
            return TimingSummary(
                self.cycles, 0, zero, zero, zero, zero, zero, zero, zero, zero,
                self.lateness_max_ns / 1e3, zero, zero, self.overruns, self.skipped_cycles,
                self.long_periods, self.gc_collections, self.gc_pause_max_ns / 1e3,
            )
        p50, p99, p999 = np.percentile(lateness, [50.0, 99.0, 99.9])
        return TimingSummary(
            cycles_total=self.cycles,
            window_cycles=int(lateness.size),
            period_mean_us=float(period.mean()) / 1e3,
            period_std_us=float(period.std()) / 1e3,
            period_min_us=float(period.min()) / 1e3,
            period_max_us=float(period.max()) / 1e3,
            lateness_p50_us=float(p50) / 1e3,
            lateness_p99_us=float(p99) / 1e3,
            lateness_p999_us=float(p999) / 1e3,
            lateness_max_us=float(lateness.max()) / 1e3,
            lateness_max_total_us=self.lateness_max_ns / 1e3,
            work_p50_us=float(np.median(work)) / 1e3,
            work_max_us=float(work.max()) / 1e3,
            overruns=self.overruns,
            skipped_cycles=self.skipped_cycles,
            long_periods=self.long_periods,
            gc_collections=self.gc_collections,
            gc_pause_max_us=self.gc_pause_max_ns / 1e3,
        )


@dataclass(slots=True)
class CommandStats:
    """What happened to the commands, counted by the loop (totals since start).

    on_time: answered the previous cycle's state, applied; late_applied: answered an older
    state still within command_max_age_cycles, applied and counted; late_dropped: answered an
    older (or unknown) state, dropped, the previous command stays in force; missing: a cycle
    of an active stream with no new command; clamped: |Iq| above iq_limit_a, clamped;
    non_finite: NaN/inf commands; ignored_safe_stop: commands ignored while a safe stop holds;
    superseded: commands overwritten in the slot by a newer one before the loop read them.
    """

    on_time: int = 0
    late_applied: int = 0
    late_dropped: int = 0
    missing: int = 0
    clamped: int = 0
    non_finite: int = 0
    ignored_safe_stop: int = 0
    superseded: int = 0

    @property
    def late(self) -> int:
        return self.late_applied + self.late_dropped

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["late"] = self.late
        return d
