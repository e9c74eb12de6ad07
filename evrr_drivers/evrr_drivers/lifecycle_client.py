"""A client of a managed node's standard lifecycle services (lifecycle_msgs), what
`ros2 lifecycle set/get` does: for tools, launchers and tests that drive driver_node's
transitions (configure, activate, deactivate, cleanup, shutdown) without the ros2 CLI.

The calls block on their own futures; the node must be spun by an executor in another thread
(or pass `spin=True` to spin it here until each answer arrives).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

TRANSITIONS = {
    "configure": Transition.TRANSITION_CONFIGURE,
    "activate": Transition.TRANSITION_ACTIVATE,
    "deactivate": Transition.TRANSITION_DEACTIVATE,
    "cleanup": Transition.TRANSITION_CLEANUP,
}


class LifecycleServiceError(RuntimeError):
    """A lifecycle service did not appear or did not answer in time."""


class LifecycleClient:
    def __init__(self, node: Any, target: str, timeout_s: float = 10.0, spin: bool = False) -> None:
        """target: the managed node's fully qualified name, e.g. '/driver_node'."""
        self.node = node
        self.target = target.rstrip("/")
        self.timeout_s = timeout_s
        self._spin = spin
        # Made now, not at the first call: a server that has not matched a client's reply
        # reader yet drops its answer (rmw_fastrtps), so a client should exist early.
        self._clients: dict[str, Any] = {
            name: node.create_client(srv, f"{self.target}/{name}")
            for srv, name in ((ChangeState, "change_state"), (GetState, "get_state"),
                              (GetAvailableTransitions, "get_available_transitions"))}

    def _client(self, srv: Any, name: str) -> Any:
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv, f"{self.target}/{name}")
        client = self._clients[name]
        if not client.wait_for_service(timeout_sec=self.timeout_s):
            raise LifecycleServiceError(f"{self.target}/{name} not available within "
                                        f"{self.timeout_s:g} s (is the node running, on this "
                                        "ROS domain?)")
        return client

    def _call(self, srv: Any, name: str, request: Any) -> Any:
        future = self._client(srv, name).call_async(request)
        deadline = time.monotonic() + self.timeout_s
        while not future.done():
            if time.monotonic() >= deadline:
                raise LifecycleServiceError(f"{self.target}/{name}: no answer within "
                                            f"{self.timeout_s:g} s")
            if self._spin:
                import rclpy

                rclpy.spin_until_future_complete(self.node, future, timeout_sec=0.1)
            else:
                time.sleep(0.005)
        return future.result()

    def wait_until_available(self, keep_waiting: Callable[[], bool] = lambda: True) -> bool:
        """Wait for ~/change_state to appear while keep_waiting() holds (a launcher: while
        the node's process lives); False when it stopped holding or timeout_s passed."""
        client = self._clients["change_state"]
        deadline = time.monotonic() + self.timeout_s
        while not client.wait_for_service(timeout_sec=0.1):
            if not keep_waiting() or time.monotonic() >= deadline:
                return False
        return True

    def state(self) -> str:
        """The node's current state label: 'unconfigured', 'inactive', 'active', ..."""
        return self._call(GetState, "get_state", GetState.Request()).current_state.label

    def available_transitions(self) -> list[str]:
        result = self._call(GetAvailableTransitions, "get_available_transitions",
                            GetAvailableTransitions.Request())
        return [t.transition.label for t in result.available_transitions]

    def change_state(self, transition: str) -> bool:
        """Request a transition by name (TRANSITIONS, or 'shutdown'); True when it succeeded.
        A transition the current state does not offer is refused by the node (False)."""
        request = ChangeState.Request()
        if transition == "shutdown":
            request.transition.label = "shutdown"  # the node picks the one its state offers
        elif transition in TRANSITIONS:
            request.transition.id = TRANSITIONS[transition]
        else:
            raise ValueError(f"transition {transition!r}: one of "
                             f"{', '.join([*TRANSITIONS, 'shutdown'])}")
        return bool(self._call(ChangeState, "change_state", request).success)
