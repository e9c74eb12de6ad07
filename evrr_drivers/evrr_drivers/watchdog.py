"""Command-stream watchdog of the driver loop.

IDLE until a command stream has started while the drive is enabled (the first applied
command); RUNNING while fresh commands keep coming; TRIPPED once no fresh command was applied
for `timeout_ns` (checked on the loop's deadlines, so it measures real time even when the loop
skips cycles). A trip holds until reset() (an explicit enable or fault reset). The driver's
reaction to a trip (zero current now, then quick stop) lives in the driver cycle.
"""

from __future__ import annotations

import enum


class WatchdogState(enum.StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    TRIPPED = "tripped"


# The members as module globals: on CPython 3.11 `WatchdogState.X` takes EnumType's slow
# attribute path (~0.3 us a lookup), and feed/check run every cycle.
_IDLE, _RUNNING, _TRIPPED = WatchdogState.IDLE, WatchdogState.RUNNING, WatchdogState.TRIPPED


class Watchdog:
    def __init__(self, timeout_ns: int) -> None:
        if timeout_ns <= 0:
            raise ValueError(f"watchdog timeout must be > 0 ns, got {timeout_ns}")
        self.timeout_ns = int(timeout_ns)
        self.state = _IDLE
        self.trips = 0
        self.last_fresh_ns = 0
        self.tripped_at_ns = 0

    def feed(self, now_ns: int) -> None:
        """A fresh command was applied at now_ns; starts the watch if idle."""
        if self.state is _TRIPPED:
            return
        self.state = _RUNNING
        self.last_fresh_ns = now_ns

    def check(self, now_ns: int) -> bool:
        """True exactly once: at the first check at least timeout_ns after the last feed."""
        if self.state is _RUNNING and now_ns - self.last_fresh_ns >= self.timeout_ns:
            self.state = _TRIPPED
            self.trips += 1
            self.tripped_at_ns = now_ns
            return True
        return False

    def stand_down(self) -> None:
        """Stop watching without a trip (drive disabled on request, or a safe stop already
        holds for another reason)."""
        if self.state is _RUNNING:
            self.state = _IDLE

    def reset(self) -> None:
        self.state = _IDLE

    @property
    def running(self) -> bool:
        return self.state is _RUNNING

    def silence_ns(self, now_ns: int) -> int:
        """Time since the last fresh command (0 when not running)."""
        return now_ns - self.last_fresh_ns if self.state is _RUNNING else 0
