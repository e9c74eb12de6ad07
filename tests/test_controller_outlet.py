"""evrr_control.controller.outlet: the composed controller's ordered hand-over of phase
transitions from the driver's loop thread (and the executor's) to a publishing thread."""

from __future__ import annotations

import threading

from evrr_control.controller.outlet import OrderedOutlet


def test_items_from_several_threads_are_handled_in_hand_over_order() -> None:
    handled: list[tuple[int, int]] = []
    outlet = OrderedOutlet(handled.append, "test-outlet", on_error=lambda exc: None)
    order: list[tuple[int, int]] = []
    lock = threading.Lock()

    def producer(k: int) -> None:
        for i in range(500):
            with lock:  # the order of hand-over is the order the outlet must keep
                order.append((k, i))
                outlet.put((k, i))

    threads = [threading.Thread(target=producer, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert outlet.close(timeout_s=10.0)
    assert handled == order and len(handled) == 1500


def test_close_handles_what_was_queued_and_refuses_what_comes_after() -> None:
    gate = threading.Event()
    handled: list[int] = []

    def slow(item: int) -> None:
        gate.wait(10.0)
        handled.append(item)

    outlet = OrderedOutlet(slow, "test-outlet", on_error=lambda exc: None)
    for i in range(5):
        outlet.put(i)
    closer = threading.Thread(target=outlet.close, kwargs={"timeout_s": 10.0})
    closer.start()
    gate.set()
    closer.join(10.0)
    outlet.put(99)  # after close: dropped, the thread is gone
    assert handled == [0, 1, 2, 3, 4]
    assert outlet.close(timeout_s=1.0)


def test_a_failing_item_is_reported_and_the_next_ones_still_handled() -> None:
    errors: list[BaseException] = []
    handled: list[int] = []

    def handle(item: int) -> None:
        if item == 2:
            raise RuntimeError("publisher gone")
        handled.append(item)

    outlet = OrderedOutlet(handle, "test-outlet", on_error=errors.append)
    for i in range(5):
        outlet.put(i)
    assert outlet.close(timeout_s=10.0)
    assert handled == [0, 1, 3, 4]
    assert [str(e) for e in errors] == ["publisher gone"]


def test_close_reports_a_thread_that_does_not_end() -> None:
    gate = threading.Event()
    outlet = OrderedOutlet(lambda item: gate.wait(30.0), "test-outlet",
                           on_error=lambda exc: None)
    outlet.put(1)
    assert not outlet.close(timeout_s=0.05)  # still inside the handler
    gate.set()
    assert outlet.close(timeout_s=10.0)
