"""Take managed nodes that a launcher started to their goal state through the standard
lifecycle services, as ros2_control's spawner does for controllers: evrr_launch and evrr_jump
start driver_node with autostart:=unconfigured and then configure (and activate) it here.

- Its own rclpy Context, spun in a thread: evrr_jump runs its operator on the default one.
- The service clients exist before the nodes' processes start (LifecycleClient makes them at
  construction): rmw_fastrtps drops a response after 100 ms when the server has not yet matched
  the client's reply reader ('client will not receive response').
- A configure that fails: the node's own reason, from its /rosout (the ChangeState answer
  carries only success), and the exit code of a refused configuration (2).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import rclpy
from evrr_msgs_py.ros_env import apply_network_defaults
from evrr_msgs_py.runtime import EXIT_CONFIG_ERROR, EXIT_RUNTIME_ERROR
from rcl_interfaces.msg import Log
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .lifecycle_client import LifecycleClient, LifecycleServiceError

# The primary states in order (driver.config.AUTOSTART_CHOICES), the transition up from each
# and down to each: the way from where the node is (it starts unconfigured; a user's
# autostart override may have taken it further) to the goal.
STATES = ("unconfigured", "inactive", "active")
UP = {"unconfigured": "configure", "inactive": "activate"}
DOWN = {"active": "deactivate", "inactive": "cleanup"}


def transitions_between(state: str, goal: str) -> list[str]:
    """['configure', 'activate'] from unconfigured to active; [] when there already."""
    i, j = STATES.index(state), STATES.index(goal)
    if i <= j:
        return [UP[s] for s in STATES[i:j]]
    return [DOWN[s] for s in reversed(STATES[j + 1:i + 1])]
# rcl's /rosout publisher: reliable, transient local (depth 1000); a reader made before the
# node starts gets every line.
ROSOUT_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
CONFIGURE_FAILED = "configure failed, unconfigured: "  # driver/node.py on_configure's line
REASON_WAIT_S = 5.0  # the reason's log line and the service's answer travel separately
SPAWNER_NODE = "evrr_lifecycle_spawner"


@dataclass(frozen=True)
class TransitionFailure:
    """A managed node did not reach its goal: what to tell the user, and the exit code."""

    node: str
    message: str
    code: int


class LifecycleSpawner:
    def __init__(self, targets: Sequence[str], domain_id: int | None = None,
                 timeout_s: float = 60.0) -> None:
        """targets: the managed nodes' fully qualified names ('/driver_node'). Call before
        their processes start."""
        apply_network_defaults()  # this process too: LOCALHOST discovery unless set
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(SPAWNER_NODE, context=self.context,
                                      start_parameter_services=False)
        self._errors: dict[str, list[str]] = {t: [] for t in targets}
        self._errors_changed = threading.Condition()
        self.node.create_subscription(Log, "/rosout", self._on_log, ROSOUT_QOS)
        self.clients = {t: LifecycleClient(self.node, t, timeout_s=timeout_s) for t in targets}
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="lifecycle-spawner",
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._done.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def _on_log(self, msg: Log) -> None:
        target = "/" + msg.name.replace(".", "/")  # logger 'driver_node' -> '/driver_node'
        if target in self._errors and msg.level >= Log.ERROR:
            with self._errors_changed:
                self._errors[target].append(msg.msg)
                self._errors_changed.notify_all()

    def _reason_since(self, target: str, seen: int) -> str:
        """The node's newest error line after the first `seen` ones (waited for a while: it
        may arrive after the service's answer), or ''."""
        with self._errors_changed:
            self._errors_changed.wait_for(lambda: len(self._errors[target]) > seen,
                                          REASON_WAIT_S)
            lines = self._errors[target][seen:]
        text = lines[-1] if lines else ""
        return text.removeprefix(CONFIGURE_FAILED)

    def bring_to(self, target: str, goal: str,
                 keep_waiting: Callable[[], bool]) -> TransitionFailure | None:
        """Run the transitions to `goal`; None when there, or when keep_waiting() stopped
        holding (the process ended: the launcher reports it; a stop request)."""
        client = self.clients[target]
        if not client.wait_until_available(keep_waiting):
            if not keep_waiting():
                return None
            return TransitionFailure(target, f"error: {target}/change_state did not appear "
                                     f"within {client.timeout_s:g} s", EXIT_RUNTIME_ERROR)
        try:
            state = client.state()
        except LifecycleServiceError as exc:
            return TransitionFailure(target, f"error: {exc}", EXIT_RUNTIME_ERROR)
        if state not in STATES:
            return TransitionFailure(target, f"error: {target} is '{state}', not a state to "
                                     f"take to '{goal}' from", EXIT_RUNTIME_ERROR)
        for transition in transitions_between(state, goal):
            with self._errors_changed:
                seen = len(self._errors[target])
            try:
                ok = client.change_state(transition)
            except LifecycleServiceError as exc:
                return TransitionFailure(target, f"error: {exc}", EXIT_RUNTIME_ERROR)
            if not ok:
                reason = self._reason_since(target, seen) or "(no reason logged; see its log)"
                # A refused configure is a configuration error, as driver_node's own
                # autostart exits 2 with it.
                code = EXIT_CONFIG_ERROR if transition == "configure" else EXIT_RUNTIME_ERROR
                return TransitionFailure(
                    target, f"error: node '{target.lstrip('/')}' refused '{transition}' "
                    f"(left {client.state()}; nothing was enabled): {reason}", code)
            print(f"[lifecycle] {target}: {transition} done", flush=True)
        return None

    def close(self) -> None:
        self._done.set()
        self._thread.join(5.0)
        self._executor.shutdown(timeout_sec=1.0)  # before the context's shutdown
        self.node.destroy_node()
        self.context.try_shutdown()


__all__ = ["LifecycleSpawner", "TransitionFailure", "transitions_between"]
