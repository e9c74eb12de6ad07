"""Process runtime shared by every node's main(): network defaults, pre-flight checks,
rclpy init, executor choice, clean shutdown on SIGINT/SIGTERM, exit codes.

The executor: each node that cares declares an `executor` parameter (ParamSpec with the
choices it supports); run_nodes builds the nodes first and then reads what they declared, so
rcl's own precedence (params files, `-p`, `-p node:`, `-r __node:=`) decides, with no model
of it here. Composed nodes that declare different values: exit 2 naming both (one process
runs one executor). No node declares it: DEFAULT_EXECUTOR.

Exit codes: 0 clean, 2 bad configuration (environment, params file, parameter table, a `-p`
the node cannot apply: evrr_msgs_py.overrides), 1 runtime failure. A node that fails its
configuration never starts its work.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import Executor, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from .overrides import check_builtin_overrides, check_node_targets, remember_command_line
from .params import ParameterConfigError
from .params_file import preflight
from .ros_env import RosEnvironmentError, apply_network_defaults

EXIT_OK = 0
EXIT_RUNTIME_ERROR = 1
EXIT_CONFIG_ERROR = 2

EXECUTORS = ("single", "multi", "events")
EXECUTOR_PARAM = "executor"
DEFAULT_EXECUTOR = "single"
EXIT_WITH_PARENT_VAR = "EVRR_EXIT_WITH_PARENT"


def exit_with_parent() -> bool:
    """With EVRR_EXIT_WITH_PARENT=1 (set by our launcher and the tests), get SIGTERM when the
    parent dies, so an interrupted run leaves no SCHED_FIFO loop spinning on the machine.
    False when the parent is already gone."""
    if os.environ.get(EXIT_WITH_PARENT_VAR) != "1":
        return True
    import ctypes

    pr_set_pdeathsig = 1
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    return os.getppid() != 1  # the parent may have gone before prctl


class StopRequest:
    """SIGINT/SIGTERM as a flag the main loop polls. The handler only stores an int: no lock,
    no I/O. (A threading.Event set from a handler deadlocks when a second signal lands while
    the main thread is inside that Event's own lock, in set() or wait(): seen as nested
    on_signal -> Event.set frames with the 1 kHz loop left running.) Any number of signals
    in any timing is one request; the shutdown that follows is bounded on its own."""

    STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum = 0

    def install(self) -> StopRequest:
        """Take SIGINT/SIGTERM for good (not restored: a signal during the shutdown must not
        raise KeyboardInterrupt half-way through it)."""
        for s in self.STOP_SIGNALS:
            signal.signal(s, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame) -> None:
        if not self.signum:
            self.signum = signum

    def is_set(self) -> bool:
        return self.signum != 0

    def ignore_further(self) -> None:
        """Once the stop is done: further signals are ignored. (At exit the interpreter
        puts Python-level handlers back to the default, under which a late SIGTERM of a
        burst would kill the process and change its exit code.)"""
        for s in self.STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""


class ConfigurationError(ValueError):
    """A node's configuration is unusable; raised before anything moves."""


def make_executor(kind: str) -> Executor:
    if kind == "single":
        return SingleThreadedExecutor()
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2)
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    raise ConfigurationError(f"executor {kind!r} unknown; allowed: {', '.join(EXECUTORS)}")


def executor_of(nodes: Sequence[Node]) -> str:
    """The executor the nodes declared (their `executor` parameter, as rclpy resolved it);
    ConfigurationError when composed nodes disagree."""
    declared = [(n.get_fully_qualified_name(), str(n.get_parameter(EXECUTOR_PARAM).value))
                for n in nodes if n.has_parameter(EXECUTOR_PARAM)]
    if len({kind for _, kind in declared}) > 1:
        raise ConfigurationError(
            "the nodes of this process ask for different executors ("
            + ", ".join(f"{fqn}: {EXECUTOR_PARAM}={kind}" for fqn, kind in declared)
            + f"); one process runs one executor: give them the same '{EXECUTOR_PARAM}'")
    return declared[0][1] if declared else DEFAULT_EXECUTOR


class EvrrNode(Node):
    """A node that can end its own process (request_exit) and clean up (close)."""

    def __init__(self, name: str, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self.exit_requested = threading.Event()
        self.exit_code = EXIT_OK

    @property
    def uses_sim_time(self) -> bool:
        """use_sim_time is set: the node's clock is the driver's lockstep /clock."""
        return bool(self.get_parameter("use_sim_time").value)

    def request_exit(self, code: int = EXIT_OK) -> None:
        self.exit_code = code
        self.exit_requested.set()

    def close(self) -> None:
        """Stop the node's own threads and flush its outputs. Called once, before destroy."""


SHUTDOWN_TIMEOUT_S = 5.0


def shutdown_rclpy(executor: Executor | None, nodes: Sequence[Node], code: int) -> None:
    """Stop the executor, destroy the nodes, shut rclpy down; bounded. The executor must stop
    before rclpy.shutdown(), or the process aborts at exit. rclpy's experimental
    EventsExecutor has been seen to block in this sequence on a loaded host (the work was done,
    the process never ended): after SHUTDOWN_TIMEOUT_S the process exits with `code` instead
    (everything of ours is closed by then; stdout/stderr are flushed)."""

    def sequence() -> None:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()

    worker = threading.Thread(target=sequence, name="rclpy-shutdown", daemon=True)
    worker.start()
    worker.join(SHUTDOWN_TIMEOUT_S)
    if worker.is_alive():
        print(f"warning: rclpy shutdown did not finish within {SHUTDOWN_TIMEOUT_S:g} s; "
              f"exiting with code {code}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)


STOP_POLL_S = 0.05  # how soon a signal or request_exit() ends the spin


def spin_until_stopped(executor: Executor, nodes: Sequence[EvrrNode], stop: StopRequest) -> None:
    """Spin until a signal, a node's request_exit() or rclpy's shutdown. The executor spins
    on its own (the events executor in C++, without a return to Python per message, which
    spin_once in a loop costs: a third of a 1 kHz monitor's CPU); a steady timer every
    STOP_POLL_S completes the future it spins for (and runs Python, so a signal's handler
    runs within that time too)."""
    if not nodes:
        return
    done = Future()

    def check() -> None:
        if stop.is_set() or any(n.exit_requested.is_set() for n in nodes) or not rclpy.ok():
            if not done.done():
                done.set_result(True)

    timer = nodes[0].create_timer(STOP_POLL_S, check,
                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
    try:
        check()
        # With a timeout: rclpy 7's events executor never returns from an unbounded one.
        while not done.done():
            executor.spin_until_future_complete(done, timeout_sec=1.0)
    finally:
        nodes[0].destroy_timer(timer)


def _fail(message: str, code: int) -> int:
    print(f"error: {message}", file=sys.stderr, flush=True)
    return code


def freeze_startup_heap() -> None:
    """Move everything built so far (libraries, message types, the typestore, the nodes) out of
    the cyclic collector's sight: it lives as long as the process. A full collection then walks
    only what the streams allocate; with ~50 k start-up objects in view one took ~16 ms (more
    in a loaded process), a stall of every callback of the process. (It did not move the
    monitor's live-output lag: that is scheduling, see the monitor's sched_priority.) Reference
    cycles made later are still collected."""
    gc.collect()
    gc.freeze()


def run_node(factory: Callable[[], EvrrNode], argv: Sequence[str] | None = None) -> int:
    """Run one node until SIGINT/SIGTERM or node.request_exit(); return the exit code."""
    return run_nodes(lambda: [factory()], argv)


def run_nodes(factory: Callable[[], list[EvrrNode]], argv: Sequence[str] | None = None) -> int:
    """Run nodes composed in one process on one executor (closed in reverse order); the
    executor is the one the nodes declared (executor_of)."""
    args = list(sys.argv if argv is None else argv)
    stop = StopRequest().install()  # first: a signal at any moment is a clean stop
    if not exit_with_parent():
        return EXIT_RUNTIME_ERROR
    try:
        apply_network_defaults()
        preflight(args)
        check_builtin_overrides(args)
    except (RosEnvironmentError, ParameterConfigError) as exc:
        return _fail(str(exc), EXIT_CONFIG_ERROR)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl argument / params parsing errors
        return _fail(f"ROS initialisation failed: {exc}", EXIT_CONFIG_ERROR)
    # The nodes compare their raw -p items with what rclpy applied (declare_parameters).
    remember_command_line(rclpy.get_default_context(), args)

    nodes: list[EvrrNode] = []
    exec_: Executor | None = None
    code = EXIT_OK
    try:
        if stop.is_set():  # stopped while initialising: nothing to start
            return EXIT_OK
        try:
            nodes = factory()
            # A -p for a node this process does not run would be ignored by rcl.
            check_node_targets(args, [n.get_fully_qualified_name() for n in nodes])
            # Read after declaring: rclpy applied rcl's precedence to the `executor` parameter.
            executor = executor_of(nodes)
        except (ParameterConfigError, ConfigurationError) as exc:
            return _fail(str(exc), EXIT_CONFIG_ERROR)
        exec_ = make_executor(executor)
        if nodes:  # which one, and that it came from the parameters (a user's check)
            nodes[0].get_logger().info(f"executor: {executor}")
        for node in nodes:
            exec_.add_node(node)
        freeze_startup_heap()

        spin_until_stopped(exec_, nodes, stop)
        code = max((n.exit_code for n in nodes), default=EXIT_OK)
    except Exception as exc:
        import traceback

        traceback.print_exc()
        code = _fail(f"{type(exc).__name__}: {exc}", EXIT_RUNTIME_ERROR)
    finally:
        for node in reversed(nodes):
            try:
                node.close()
            except Exception as exc:
                print(f"error during close: {exc}", file=sys.stderr)
                code = code or EXIT_RUNTIME_ERROR
        shutdown_rclpy(exec_, list(reversed(nodes)), code)
        stop.ignore_further()
    return code
