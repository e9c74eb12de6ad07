"""An ordered outlet: items handed over from any thread, handled one at a time, in order, by a
thread of its own.

The composed controller decides its phase transitions inside the driver's 1 kHz loop thread;
publishing and logging them there would put ~100 us of middleware work into the cycle that
fires the burst. Here the loop only enqueues (~1 us) and this thread, blocked on the queue
(no polling, so no GIL contention while nothing happens), publishes. It does not need the
executor: rclpy's EventsExecutor, the driver's cheapest, has no guard conditions.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

Item = TypeVar("Item")

_CLOSE = object()  # the sentinel that ends the thread after everything queued before it


class OrderedOutlet(Generic[Item]):
    def __init__(self, handle: Callable[[Item], None], name: str,
                 on_error: Callable[[BaseException], None]) -> None:
        self._handle = handle
        self._on_error = on_error
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item: Item) -> None:
        """Hand over an item (any thread; never blocks). Ignored once closed."""
        if not self._closed:
            self._queue.put(item)

    def close(self, timeout_s: float = 2.0) -> bool:
        """Handle what is queued, then end the thread; False if it did not end in time."""
        if not self._closed:
            self._closed = True
            self._queue.put(_CLOSE)
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while (item := self._queue.get()) is not _CLOSE:
            try:
                self._handle(item)
            except Exception as exc:  # one bad item must not silence the ones after it
                self._on_error(exc)
