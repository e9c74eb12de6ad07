"""The newest-command slot between the subscription callback and the 1 kHz loop, and the
loop-side rule that decides which command is in force.

Hand-off: the callback (executor thread, the only writer) replaces one reference to an
immutable tuple; the loop reads that reference once per cycle. Both are single bytecode-level
operations under the GIL, so no lock is needed and neither side can block the other.

Rule (architecture, "The 1 kHz pipeline"): a command answers the state of cycle n (it carries
that state's stamp) and is applied at cycle n+1. At each cycle the loop looks at the newest
command only:
- it answers the previous cycle's state: applied (on time);
- it answers an older state, but at most `max_age_cycles` old: applied, counted late
  (max_age_cycles = 1, the default, means strict: never applied late);
- it answers an older or unknown state beyond that: dropped, counted late; the previous
  command stays in force;
- NaN/inf: reported as NON_FINITE, the caller applies the node's command_nan_policy;
- |Iq| above the limit: clamped to +-iq_limit and counted (the caller warns, throttled).
"""

from __future__ import annotations

import enum
import math

from .loop_stats import CommandStats

STAMP_HISTORY = 64  # cycles of published stamps kept for matching; > any allowed max age
MAX_AGE_LIMIT = STAMP_HISTORY - 1


class CommandSlot:
    """Newest command: (sequence number, answered stamp ns, Iq A). One writer, one reader."""

    __slots__ = ("_latest", "_seq")

    def __init__(self) -> None:
        self._seq = 0
        self._latest: tuple[int, int, float] | None = None

    def put(self, answers_stamp_ns: int, iq_command: float) -> None:
        self._seq += 1
        self._latest = (self._seq, answers_stamp_ns, iq_command)

    def latest(self) -> tuple[int, int, float] | None:
        return self._latest

    @property
    def written(self) -> int:
        return self._seq


class Outcome(enum.IntEnum):
    NONE = 0  # no new command since the last cycle
    ON_TIME = 1
    LATE_APPLIED = 2
    LATE_DROPPED = 3
    NON_FINITE = 4


# Outcome's members as module globals for take(): on CPython 3.11 `Outcome.X` takes EnumType's
# slow attribute path (~0.3 us a lookup) and take() runs every cycle.
_NONE, _ON_TIME, _LATE_APPLIED = Outcome.NONE, Outcome.ON_TIME, Outcome.LATE_APPLIED
_LATE_DROPPED, _NON_FINITE = Outcome.LATE_DROPPED, Outcome.NON_FINITE


class CommandSelector:
    """Loop side: tracks the published stamps and the command in force."""

    def __init__(
        self, slot: CommandSlot, iq_limit_a: float, max_age_cycles: int, stats: CommandStats
    ) -> None:
        if not (math.isfinite(iq_limit_a) and iq_limit_a > 0.0):
            raise ValueError(f"iq_limit_a must be finite and > 0, got {iq_limit_a}")
        if not 1 <= max_age_cycles <= MAX_AGE_LIMIT:
            raise ValueError(f"max_age_cycles must be in [1, {MAX_AGE_LIMIT}], got {max_age_cycles}")
        self.slot = slot
        self.iq_limit_a = float(iq_limit_a)
        self.max_age_cycles = int(max_age_cycles)
        self.stats = stats
        self.iq_in_force = 0.0
        self.last_clamped = False
        self.last_age = 0  # cycles between the answered state and application (1 = on time)
        self._stamps = [0] * STAMP_HISTORY
        self._stamps_held = 0
        self._last_seq = slot.written

    def note_state(self, stamp_ns: int) -> None:
        """The stamp of the state published this cycle (what commands will answer)."""
        self._stamps[self._stamps_held % STAMP_HISTORY] = stamp_ns
        self._stamps_held += 1

    def age_of(self, answers_stamp_ns: int) -> int:
        """1 if the stamp is the newest published state, k if k-1 states were published
        after it; 0 if it is none of the last max_age_cycles states."""
        n = self._stamps_held
        for k in range(1, min(self.max_age_cycles, n) + 1):
            if self._stamps[(n - k) % STAMP_HISTORY] == answers_stamp_ns:
                return k
        return 0

    def set_slot(self, slot: CommandSlot) -> None:
        """Switch the command source (topic <-> in-process hook) at a cycle boundary."""
        self.slot = slot
        self._last_seq = slot.written

    def zero(self) -> None:
        self.iq_in_force = 0.0

    def discard_pending(self) -> None:
        """Forget whatever is in the slot now (e.g. commands sent before an enable)."""
        self._last_seq = self.slot.written

    def take(self) -> Outcome:
        """Look at the newest command once; update iq_in_force if it is applied."""
        latest = self.slot.latest()
        if latest is None or latest[0] == self._last_seq:
            return _NONE
        seq, stamp_ns, iq = latest
        stats = self.stats
        if seq - self._last_seq > 1:
            stats.superseded += seq - self._last_seq - 1
        self._last_seq = seq
        if not math.isfinite(iq):
            stats.non_finite += 1
            return _NON_FINITE
        age = self.age_of(stamp_ns)
        self.last_age = age
        if age == 0:
            stats.late_dropped += 1
            return _LATE_DROPPED
        limit = self.iq_limit_a
        if iq > limit or iq < -limit:
            iq = limit if iq > 0.0 else -limit
            stats.clamped += 1
            self.last_clamped = True
        else:
            self.last_clamped = False
        self.iq_in_force = iq
        if age == 1:
            stats.on_time += 1
            return _ON_TIME
        stats.late_applied += 1
        return _LATE_APPLIED
