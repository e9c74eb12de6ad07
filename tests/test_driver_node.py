"""driver_node: the per-cycle rules on the sim backend in-process (synthetic time, exact), then
the node as a real process on its topics (sim and canopen emulated backends), the composition
hook in-process, the params file against the table, and bad configurations (exit 2).

Topic-level runs use ROS_DOMAIN_ID 30..38 (39 for the configuration-error runs) with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. Parameters are changed with an extra params file after
config/driver.yaml: rclpy lets a node-specific params-file entry beat `-p` when a '/**' file
comes first (see executor resolution test below), so `-p` cannot override driver.yaml.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import math
import os
import re
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from evrr_control.platform_params import build_platform
from evrr_drivers.drive import make_drive
from evrr_drivers.driver_node import (
    ALL_PARAM_SPECS,
    LOOP_DIAG_NAME,
    NODE_NAME,
    NODE_PARAM_SPECS,
    WATCHDOG_DIAG_NAME,
    DriverConfig,
    DriverCycle,
    DriverNode,
    diagnostics_array,
    drive_config,
    executor_choice,
)
from evrr_drivers.loop_stats import LoopStats
from evrr_drivers.sim.simulated_elmo import ERROR_OVERCURRENT
from evrr_msgs_py.drive import (
    DRIVE_STATUS_NAME,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
)
from evrr_msgs_py.params import ParameterConfigError

from evrr_msgs_py import topics
from tests.support.ros_processes import (
    DOMAINS,
    VENV_BIN,
    NodeProcess,
    RosSession,
    TopicProbe,
    ros_env,
    thread_policies,
    wait_until,
)

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
PERIOD = 1_000_000
T0 = 10**15  # synthetic monotonic start, ns
# This file's ROS domains: 30..38 (39 for runs that fail before talking), unless the run was
# given its own range (EVRR_TEST_DOMAIN_BASE, tests/support/ros_processes.py). Each topic-level
# test leases a domain: an flock shared by concurrent runs of this file on the machine, and a
# graph check that no stray process (an orphan of an interrupted run) is on it.
OWN_RANGE = not os.environ.get("EVRR_TEST_DOMAIN_BASE")
CONFIG_ERROR_DOMAIN = 39 if OWN_RANGE else DOMAINS.allocate()


def topic_domains() -> list[int]:
    return list(range(30, 39)) if OWN_RANGE else [DOMAINS.allocate() for _ in range(3)]


Q = 0.05  # A: tolerance on Iq actual (per-mille of 30 A = 0.03 A quantisation)


# =============================================================================================
# The cycle, in-process, synthetic time (exact cycle counting)
# =============================================================================================
class CycleRig:
    """A DriverCycle on a SimDrive with a near-instant current loop (Iq actual = command)."""

    def __init__(self, hook=None, **overrides: Any) -> None:
        values = {s.name: s.default for s in ALL_PARAM_SPECS}
        values["sim.current_loop_tau"] = 1e-6
        # The cycle's own timing, read without the drive's SYNC latch (one more period; see
        # test_cycle_with_the_sync_latch_reports_the_command_one_period_later).
        values["sim.sample_at_sync"] = False
        values.update(overrides)
        self.config = DriverConfig.from_values(values)
        drive = make_drive("sim", drive_config("sim", values, build_platform(values),
                                               self.config.period_s))
        drive.open()
        self.states: list[MotorState] = []
        self.statuses: list[DriveStatus] = []
        self.truths: list[Any] = []
        self.commands: list[CurrentCommand] = []
        self.logs: list[tuple[str, str]] = []
        self.cycle = DriverCycle(
            drive, self.config,
            publish_state=lambda m: self.states.append(MotorState.from_msg(m)),
            publish_status=lambda m: self.statuses.append(DriveStatus.from_msg(m)),
            publish_truth=self.truths.append,
            publish_command=lambda m: self.commands.append(CurrentCommand.from_msg(m)),
            log=lambda level, text: self.logs.append((level, text)),
            cycle_hook=hook, epoch_offset_ns=0,
        )
        self.n = 0

    def step(self, k: int = 1) -> MotorState:
        for _ in range(k):
            d = T0 + self.n * PERIOD
            self.cycle.step(d, d)
            self.n += 1
        return self.states[-1]

    def answer(self, iq: float, back: int = 0) -> None:
        """A command answering the newest state (or the one `back` cycles before)."""
        self.cycle.submit_command(self.states[-1 - back].stamp_ns, iq)

    def enable(self) -> None:
        self.cycle.submit_request(DriveRequestKind.ENABLE)
        for _ in range(10):
            self.step()
            if self.cycle.drive_state is DriveState.OPERATION_ENABLED:
                return
        raise AssertionError(f"drive not enabled: {self.cycle.drive_state}")

    def stream(self, iq: float, cycles: int) -> MotorState:
        for _ in range(cycles):
            self.answer(iq)
            self.step()
        return self.states[-1]

    @property
    def status(self) -> DriveStatus:
        return self.statuses[-1]


def test_cycle_starts_disabled_and_commands_before_enable_never_reach_the_drive():
    rig = CycleRig()
    rig.step()
    assert rig.status.state is DriveState.SWITCH_ON_DISABLED and not rig.status.safe_stop
    rig.stream(5.0, 20)
    assert all(s.iq_actual == 0.0 for s in rig.states)
    # A command still in the slot when the enable request comes is discarded.
    rig.answer(5.0)
    rig.enable()
    seq = [s.state for s in rig.statuses]
    assert seq[-3:] == [DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON,
                        DriveState.OPERATION_ENABLED]
    rig.step(5)
    assert all(s.iq_actual == 0.0 for s in rig.states)
    assert rig.cycle.watchdog.state.value == "idle"  # no stream yet: nothing to watch
    assert len(rig.truths) == len(rig.states)  # sim truth every cycle


def test_cycle_applies_a_command_at_the_next_cycle():
    rig = CycleRig()
    rig.enable()
    before = rig.step()
    rig.answer(3.0)
    after = rig.step()
    assert before.iq_actual == 0.0
    assert after.iq_actual == pytest.approx(3.0, abs=Q)
    assert rig.cycle.command_stats.on_time == 1


def test_cycle_with_the_sync_latch_reports_the_command_one_period_later():
    """sim.sample_at_sync as shipped: the command applied at cycle n acts from its SYNC on, so
    the current it makes is in the feedback latched at cycle n+1, as on a real drive."""
    rig = CycleRig(**{"sim.sample_at_sync": True})
    rig.enable()
    rig.step()
    rig.answer(3.0)
    applied = rig.step()
    seen = rig.step()
    assert applied.iq_actual == 0.0
    assert seen.iq_actual == pytest.approx(3.0, abs=Q)


def test_cycle_strict_late_command_is_dropped_and_counted():
    rig = CycleRig(command_max_age_cycles=1, watchdog_ms=50.0)
    rig.enable()
    rig.stream(2.0, 3)
    rig.step()
    rig.answer(6.0, back=1)  # answers the state before the newest
    s = rig.step()
    assert s.iq_actual == pytest.approx(2.0, abs=Q)
    stats = rig.cycle.command_stats
    assert (stats.late_dropped, stats.late_applied, stats.missing) == (1, 0, 1)


def test_cycle_late_command_within_max_age_is_applied_and_counted():
    rig = CycleRig(command_max_age_cycles=3, watchdog_ms=50.0)
    rig.enable()
    rig.stream(2.0, 3)
    rig.step()
    rig.answer(6.0, back=1)
    assert rig.step().iq_actual == pytest.approx(6.0, abs=Q)
    assert rig.cycle.command_stats.late_applied == 1


@pytest.mark.parametrize("watchdog_ms", [1.0, 5.0, 12.0])
def test_cycle_watchdog_zeroes_current_exactly_after_the_timeout_then_quick_stops(watchdog_ms):
    rig = CycleRig(watchdog_ms=watchdog_ms)
    rig.enable()
    rig.stream(4.0, 10)
    last_applied = rig.n - 1
    while rig.step().iq_actual != 0.0:
        assert rig.n - last_applied < 100
    zero_at = rig.n - 1
    assert zero_at - last_applied == round(watchdog_ms)
    # The zero-current cycle still ran enabled (current off first), the quick stop follows.
    assert rig.cycle.drive_state is DriveState.OPERATION_ENABLED
    assert rig.status.safe_stop and "watchdog" in rig.status.fault
    rig.step()
    assert rig.cycle.drive_state in (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED)
    rig.step(5)
    assert rig.cycle.drive_state is DriveState.SWITCH_ON_DISABLED
    # Commands after the trip are ignored until an explicit enable.
    rig.stream(4.0, 5)
    assert rig.states[-1].iq_actual == 0.0
    assert rig.cycle.command_stats.ignored_safe_stop == 5
    assert any(level == "error" and "watchdog" in text for level, text in rig.logs)
    rig.enable()
    assert not rig.status.safe_stop
    assert rig.stream(3.0, 2).iq_actual == pytest.approx(3.0, abs=Q)


def test_cycle_missing_commands_are_counted_while_the_stream_runs():
    rig = CycleRig(watchdog_ms=10.0)
    rig.enable()
    rig.step(3)
    assert rig.cycle.command_stats.missing == 0  # no stream yet
    rig.stream(1.0, 2)
    rig.step(4)
    assert rig.cycle.command_stats.missing == 4


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_cycle_non_finite_command_safe_stops(bad):
    rig = CycleRig()
    rig.enable()
    rig.stream(3.0, 3)
    rig.answer(bad)
    s = rig.step()
    assert s.iq_actual == 0.0
    assert rig.status.safe_stop and "non-finite" in rig.status.fault
    rig.step(8)
    assert rig.cycle.drive_state is DriveState.SWITCH_ON_DISABLED
    assert rig.cycle.command_stats.non_finite == 1


def test_cycle_non_finite_command_rejected_keeps_the_previous_command():
    rig = CycleRig(command_nan_policy="reject")
    rig.enable()
    rig.stream(3.0, 3)
    rig.answer(math.nan)
    assert rig.step().iq_actual == pytest.approx(3.0, abs=Q)
    assert not rig.cycle.safe_stop_active
    assert rig.cycle.rejected_commands == 1


def test_cycle_out_of_range_commands_are_clamped_counted_and_warned_once_a_second():
    rig = CycleRig(iq_limit_a=10.0, watchdog_ms=100.0)
    rig.enable()
    assert rig.stream(50.0, 2).iq_actual == pytest.approx(10.0, abs=Q)
    assert rig.stream(-50.0, 2).iq_actual == pytest.approx(-10.0, abs=Q)
    assert rig.cycle.command_stats.clamped == 4
    warns = [t for level, t in rig.logs if level == "warn"]
    assert len(warns) == 1 and "clamped" in warns[0]
    rig.stream(0.5, 1000)  # in range: no new clamp, one second of synthetic time
    rig.stream(-20.0, 1)
    assert len([t for level, t in rig.logs if level == "warn"]) == 2


def test_cycle_drive_fault_safe_stops_and_reports_the_error():
    # The simulated drive trips over-current on commands above 6 A (current loop clamp 5 A).
    rig = CycleRig(**{"sim.peak_current": 5.0, "sim.overcurrent_trip": 6.0})
    rig.enable()
    rig.stream(4.0, 2)
    rig.stream(8.0, 3)
    assert rig.cycle.drive_state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
    assert rig.states[-1].iq_actual == 0.0
    faulted = [s for s in rig.statuses if s.error_code == ERROR_OVERCURRENT]
    assert faulted and faulted[-1].safe_stop and "0x2310" in faulted[-1].fault
    rig.step(3)
    rig.cycle.submit_request(DriveRequestKind.FAULT_RESET)
    rig.step(4)
    assert rig.cycle.drive_state is DriveState.SWITCH_ON_DISABLED
    assert not rig.status.safe_stop


def test_cycle_status_is_not_republished_for_per_cycle_statusword_flags():
    rig = CycleRig(watchdog_ms=100.0)
    rig.enable()
    n0 = len(rig.statuses)
    for k in range(200):
        rig.answer(2.0 if k % 2 else -2.0)  # target reached / internal-limit bits may toggle
        rig.step()
    assert len(rig.statuses) - n0 <= 2


def test_cycle_hook_commands_apply_next_cycle_and_are_published():
    calls: list[MotorState] = []

    def hook(state: MotorState) -> float | None:
        calls.append(state)
        return 1.5 if len(calls) % 2 else 2.5

    rig = CycleRig(hook=hook)
    rig.enable()
    assert rig.cycle.submit_command(rig.states[-1].stamp_ns, 7.0) is False  # topic ignored
    rig.step(6)
    # Each published command answers the state the hook was given.
    assert [c.answers_stamp_ns for c in rig.commands] == [s.stamp_ns for s in calls]
    by_stamp = {c.answers_stamp_ns: c.iq_command for c in rig.commands}
    for prev, nxt in itertools.pairwise(rig.states[-6:]):
        assert nxt.iq_actual == pytest.approx(by_stamp[prev.stamp_ns], abs=Q)
    assert all(abs(s.iq_actual) < 7.0 - 1 for s in rig.states)


def test_cycle_hook_failure_and_silence_safe_stop():
    calls = itertools.count()

    def broken(state: MotorState) -> float:
        if next(calls) > 8:
            raise ZeroDivisionError("controller bug")
        return 1.0

    rig = CycleRig(hook=broken)
    rig.enable()
    assert not rig.cycle.safe_stop_active
    rig.step(8)
    assert rig.cycle.safe_stop_active and "ZeroDivisionError" in rig.cycle.safe_stop_reason
    assert rig.cycle.cycle_hook is None  # a broken controller is not stepped again
    silent = CycleRig(hook=lambda s: None if s.stamp_ns > T0 + 10 * PERIOD else 1.0)
    silent.enable()
    silent.step(20)
    assert silent.cycle.safe_stop_active and "watchdog" in silent.cycle.safe_stop_reason


def test_diagnostics_array_carries_timing_commands_drive_and_watchdog():
    rig = CycleRig()
    rig.enable()
    rig.stream(1.0, 5)
    stats = LoopStats(PERIOD)
    for i in range(50):
        stats.record(i * PERIOD, i * PERIOD + 1000 * i, i * PERIOD + 1000 * i + 100)
    msg = diagnostics_array(T0, stats, 50, rig.cycle, "/driver_node", 0)
    by_name = {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}
    assert set(by_name) == {LOOP_DIAG_NAME, DRIVE_STATUS_NAME, WATCHDOG_DIAG_NAME}
    loop = by_name[LOOP_DIAG_NAME]
    for key in ("period_mean_us", "period_std_us", "period_min_us", "period_max_us",
                "lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us",
                "overruns", "commands_late", "commands_missing", "commands_clamped"):
        assert key in loop
    assert float(loop["lateness_max_us"]) == pytest.approx(49.0)
    assert int(loop["commands_on_time"]) == rig.cycle.command_stats.on_time == 5
    assert by_name[WATCHDOG_DIAG_NAME]["state"] == "running"


# =============================================================================================
# The params file and the table
# =============================================================================================
def test_driver_yaml_matches_the_parameter_table_exactly():
    data = yaml.safe_load((CONFIG / "driver.yaml").read_text())
    assert list(data) == [NODE_NAME]
    params = data[NODE_NAME]["ros__parameters"]
    specs = {s.name: s for s in NODE_PARAM_SPECS}
    assert set(params) == set(specs)
    for name, value in params.items():
        specs[name].check_value(value, "config/driver.yaml")
        assert value == pytest.approx(specs[name].default) if isinstance(value, float) \
            else value == specs[name].default, name


# =============================================================================================
# Topic level: the node as a process
# =============================================================================================
def _diag_values(msg, name: str) -> dict[str, str] | None:
    for status in msg.status:
        if status.name == name:
            return {kv.key: kv.value for kv in status.values} | {"_message": status.message}
    return None


class StateProbe(TopicProbe):
    """MOTOR_STATE probe that also answers every state with fn(state) on CURRENT_COMMAND
    (None: no answer). One callback per state keeps the test process light enough to answer
    within a cycle or two on a busy machine."""

    def __init__(self, node) -> None:
        self.fn: Callable[[MotorState], float | None] | None = None
        self.sent: list[tuple[int, float]] = []
        self.sent_at: list[int] = []
        spec = topics.CURRENT_COMMAND
        self.pub = node.create_publisher(spec.msg_type, spec.name, spec.qos)
        self._cmd = CurrentCommand(0, 0.0).to_msg()
        super().__init__(node, topics.MOTOR_STATE)

    def _on_msg(self, msg) -> None:
        fn = self.fn
        if fn is not None:
            state = MotorState.from_msg(msg)
            iq = fn(state)
            if iq is not None:
                self._cmd.header.stamp = msg.header.stamp
                self._cmd.effort[0] = iq
                self.pub.publish(self._cmd)
                self.sent.append((state.stamp_ns, iq))
                self.sent_at.append(time.monotonic_ns())
        super()._on_msg(msg)


class EventsSession:
    """rclpy on its own Context with an EventsExecutor (about twice as fast per callback as
    the SingleThreadedExecutor, which matters when the test answers 1 kHz states). Nodes are
    created before spinning starts: EventsExecutor.add_node() deadlocks while it spins."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.nodes: list[Any] = []
        self.executor = None
        self._stop = False
        self._thread: threading.Thread | None = None

    def create_node(self, name: str):
        from rclpy.node import Node

        assert self.executor is None, "create nodes before start()"
        node = Node(name, context=self.context)
        self.nodes.append(node)
        return node

    def start(self) -> None:
        from rclpy.experimental import EventsExecutor

        self.executor = EventsExecutor(context=self.context)
        for node in self.nodes:
            self.executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # spin_once in a loop: a spinning EventsExecutor cannot be stopped from another
        # thread (shutdown() and context shutdown both hang in rclpy 7.1.6).
        with contextlib.suppress(Exception):
            while not self._stop:
                self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=2.0)
        for node in self.nodes:
            node.destroy_node()
        self.context.try_shutdown()


class TopicRig:
    """driver_node as a process + a test node with probes, a responder and requests."""

    def __init__(self, session: EventsSession, proc: NodeProcess) -> None:
        self.session = session
        self.proc = proc
        self.node = session.create_node("driver_test")
        self.states = self.responder = StateProbe(self.node)
        self.status = TopicProbe(self.node, topics.DRIVE_STATUS)
        self.diag = TopicProbe(self.node, topics.DIAGNOSTICS)
        spec = topics.DRIVE_REQUEST
        self.req_pub = self.node.create_publisher(spec.msg_type, spec.name, spec.qos)
        session.start()

    def wait_connected(self, timeout: float = 20.0) -> None:
        ok = wait_until(lambda: self.req_pub.get_subscription_count() > 0
                        and self.responder.pub.get_subscription_count() > 0
                        and len(self.states.received) > 50, timeout)
        assert ok, "driver_node not connected\n" + self.proc.output()

    def request(self, kind: DriveRequestKind) -> None:
        self.req_pub.publish(DriveRequest(kind).to_msg())

    def wait_status(self, pred: Callable[[DriveStatus], bool], timeout: float = 5.0) -> DriveStatus:
        ok = self.status.wait_for(lambda r: any(pred(x.value) for x in r), timeout)
        assert ok, f"no such drive status; got {[x.value for x in self.status.received]}"
        return next(x.value for x in self.status.received if pred(x.value))

    def enable(self) -> None:
        n = len(self.status.received)
        self.request(DriveRequestKind.ENABLE)
        ok = self.status.wait_for(
            lambda r: any(x.value.state is DriveState.OPERATION_ENABLED for x in r[n:]), 5.0)
        assert ok, f"not enabled: {[x.value for x in self.status.received]}"

    def diag_after(self, t_ns: int, name: str, timeout: float = 4.0) -> dict[str, str]:
        """Values of status `name` in the first /diagnostics received after t_ns."""
        ok = self.diag.wait_for(lambda r: any(x.recv_ns > t_ns for x in r), timeout)
        assert ok, "no /diagnostics"
        msg = next(x.msg for x in self.diag.received if x.recv_ns > t_ns)
        values = _diag_values(msg, name)
        assert values is not None, f"/diagnostics without {name}"
        return values

    def states_since(self, t_ns: int) -> list[MotorState]:
        return [x.value for x in list(self.states.received) if x.recv_ns >= t_ns]

    def command(self, iq: float) -> None:
        """One command answering the newest state received."""
        newest = self.states.received[-1].msg
        msg = CurrentCommand(0, iq).to_msg()
        msg.header.stamp = newest.header.stamp
        self.responder.pub.publish(msg)

    def command_until(self, iq: float, done: Callable[[], bool], timeout: float = 5.0,
                      every_s: float = 0.005, keep_enabled: bool = False) -> bool:
        """Send iq every few ms (each answering the newest state) until done() or timeout.
        Robust to a test process that falls behind: whichever command is fresh enough wins.
        keep_enabled: re-enable after a watchdog stop (for tests not about the watchdog)."""
        end = time.monotonic() + timeout
        last_enable = 0.0
        while time.monotonic() < end:
            self.command(iq)
            if done():
                return True
            latest = self.status.received[-1].value if self.status.received else None
            if keep_enabled and latest is not None and latest.safe_stop \
                    and "watchdog" in latest.fault and time.monotonic() - last_enable > 0.05:
                self.request(DriveRequestKind.ENABLE)
                last_enable = time.monotonic()
            time.sleep(every_s)
        return done()

    def seen_iq(self, iq: float, since_ns: int) -> Callable[[], bool]:
        return lambda: any(abs(s.iq_actual - iq) < Q for s in self.states_since(since_ns))

    def statuses_since(self, t_ns: int) -> list[DriveStatus]:
        return [x.value for x in list(self.status.received) if x.recv_ns >= t_ns]


_OCCUPIED: set[int] = set()  # domains found with strangers on them (skipped for the run)


def _graph_is_empty(domain: int, listen_s: float = 2.0) -> bool:
    """No other ROS node shows up on the domain within listen_s (discovery under load can
    take a second or more)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = Node("domain_check", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + listen_s
        others: list[str] = []
        while time.monotonic() < end and not others:
            ex.spin_once(timeout_sec=0.05)
            others = [n for n in node.get_node_names() if n != "domain_check"]
        ex.shutdown()
        node.destroy_node()
        return not others
    finally:
        ctx.try_shutdown()


@contextlib.contextmanager
def leased_domain() -> Iterator[int]:
    for domain in topic_domains():
        if domain in _OCCUPIED:
            continue
        lock = open(f"/tmp/evrr_test_ros_domain_{domain}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        try:
            if _graph_is_empty(domain):
                yield domain
                return
            _OCCUPIED.add(domain)
        finally:
            lock.close()  # releases the flock
    pytest.fail("no free ROS domain for this test (all leased or occupied by strangers)")


@pytest.fixture
def topic_rig(tmp_path, monkeypatch):
    """factory(**overrides) -> TopicRig with driver_node running (own domain)."""
    started: list[tuple[NodeProcess, EventsSession]] = []
    leases = contextlib.ExitStack()

    def start(**overrides: Any) -> TopicRig:
        override = tmp_path / f"override-{len(started)}.yaml"
        override.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": overrides}}))
        for _attempt in range(3):
            lease = contextlib.ExitStack()
            domain = lease.enter_context(leased_domain())
            monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
            monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            proc = NodeProcess(
                [VENV_BIN / "driver_node", "--ros-args",
                 "--params-file", CONFIG / "platform_1dof.yaml",
                 "--params-file", CONFIG / "driver.yaml", "--params-file", override],
                domain_id=domain, log_path=tmp_path / f"driver_node-{len(started)}.log",
                env=ros_env(domain, EVRR_EXIT_WITH_PARENT="1"),
            ).start()
            session = EventsSession(domain)
            try:
                assert proc.wait_for_output("loop running", 30.0), proc.output()
                rig = TopicRig(session, proc)
                rig.wait_connected()
                # Exactly our process publishes the state: a stranger on this domain (an
                # orphan of an interrupted run, slow to be discovered) would garble it.
                ours = rig.node.count_publishers(topics.MOTOR_STATE.name) == 1
            except BaseException:
                session.close()
                proc.stop()
                lease.close()
                raise
            if ours:
                started.append((proc, session))
                leases.push(lease)
                return rig
            _OCCUPIED.add(domain)  # try the next domain
            session.close()
            proc.stop()
            lease.close()
        raise AssertionError("no ROS domain without strangers found")

    with leases:
        yield start
        for proc, session in started:
            session.close()
            code = proc.stop()
            assert code == 0, f"driver_node exit {code}\n{proc.output()}"


def _ramp(k: int, period: int = 16) -> float:
    """Distinct consecutive command values, 0.1 A apart (> 3x the Iq quantisation); a value
    repeats only after `period` commands (make that longer than the watchdog in cycles where
    runs of equal values are measured)."""
    return 1.0 + 0.1 * (k % period)


# Instant current loop, feedback at the period's end: the node's own timing is what is tested.
SIM_FAST = {"sim.current_loop_tau": 1e-6, "sim.sample_at_sync": False}
# Tests not about lateness: tolerate a test process that falls behind (this machine is
# shared); a watchdog trip in between is re-armed by an explicit enable where a test needs it.
TOLERANT = {"command_max_age_cycles": 63, "watchdog_ms": 100.0}


def test_node_runs_its_other_threads_fifo_below_the_loop(topic_rig):
    """executor_sched_priority as shipped (40): with the loop at SCHED_FIFO 50, no thread of
    driver_node is left at SCHED_OTHER (executor, Fast DDS receive threads), none above 40
    but the loop's."""
    rig = topic_rig()
    out = rig.proc.output()
    if "not permitted" in out:
        pytest.skip(f"SCHED_FIFO not permitted on this machine:\n{out}")
    policies = thread_policies(rig.proc.proc.pid)
    loop = [k for k, v in policies.items() if v == (os.SCHED_FIFO, 50)]
    served = [k for k, v in policies.items() if v == (os.SCHED_FIFO, 40)]
    assert len(loop) == 1, policies
    assert len(served) == len(policies) - 1 and any(n.startswith("dds.") for _, n in served), \
        policies
    # Threads started later by a raised thread inherit its policy: the count logged at start
    # may be lower than what is there now.
    logged = re.search(r"other threads: (\d+) at 40", out)
    assert logged and 0 < int(logged.group(1)) <= len(served), out


def test_node_sim_rate_enable_sequence_and_no_current_before_enable(topic_rig):
    rig = topic_rig(**SIM_FAST)
    first = rig.wait_status(lambda s: True)
    assert first.state is DriveState.SWITCH_ON_DISABLED and not first.safe_stop
    assert first.backend == "sim"
    # ~1 kHz, stamped on the loop's clock.
    t0 = time.monotonic_ns()
    time.sleep(2.0)
    window = rig.states_since(t0)
    stamps = [s.stamp_ns for s in window]
    bad = [(i, a, b) for i, (a, b) in enumerate(itertools.pairwise(stamps)) if b <= a]
    assert not bad, (bad[:5], len(bad), len(stamps))
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    periods = sorted(b - a for a, b in itertools.pairwise(stamps))
    median_period_us = periods[len(periods) // 2] / 1e3
    print(f"sim motor_state: {rate:.0f} Hz over 2 s, median period {median_period_us:.1f} us")
    # The median is the loop's rhythm; the mean also carries the machine's stalls (skipped
    # cycles), so it only gets a loose bound on this shared machine.
    assert 900.0 <= median_period_us <= 1100.0
    assert 500.0 <= rate <= 1050.0, rate
    # Commands while disabled: no current.
    rig.responder.fn = lambda s: 5.0
    time.sleep(0.3)
    rig.responder.fn = None
    assert all(s.iq_actual == 0.0 for s in rig.states_since(t0))
    t_enable = time.monotonic_ns()
    rig.enable()
    seq = [x.value.state for x in rig.status.received]
    i = seq.index(DriveState.OPERATION_ENABLED)
    assert seq[i - 2:i + 1] == [DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON,
                                DriveState.OPERATION_ENABLED]
    time.sleep(0.2)
    assert all(s.iq_actual == 0.0 for s in rig.states_since(t_enable))  # enabled, no command
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    assert 900.0 <= float(diag["period_mean_us"]) <= 2000.0
    t_disable = time.monotonic_ns()
    rig.request(DriveRequestKind.DISABLE)
    assert rig.status.wait_for(
        lambda r: any(x.recv_ns > t_disable and x.value.state is DriveState.SWITCH_ON_DISABLED
                      for x in r), 5.0)


def test_node_sim_commands_apply_at_the_next_cycle_or_the_previous_stays(topic_rig):
    rig = topic_rig(**SIM_FAST, command_max_age_cycles=1, watchdog_ms=100.0)
    applied_next = held = 0
    # How many answers make it within one cycle depends on the machine's load (two DDS hops
    # and a Python callback): up to three 2 s windows to see some.
    for _window in range(3):
        rig.enable()
        counter = itertools.count()
        rig.responder.sent.clear()
        rig.responder.fn = lambda s, c=counter: _ramp(next(c), period=40)
        t0 = time.monotonic_ns()
        time.sleep(2.0)
        rig.responder.fn = None
        time.sleep(0.05)
        sent = dict(rig.responder.sent)
        states = rig.states_since(t0)
        # Strict mode: a test process that falls behind for 100 ms trips the watchdog (all
        # its answers are then late); judge the cycles before a safe stop.
        stops = [s for s in rig.statuses_since(t0) if s.safe_stop]
        if stops:
            assert "watchdog" in stops[0].fault, stops[0]
            states = [s for s in states if s.stamp_ns < stops[0].stamp_ns]
        for prev, nxt in itertools.pairwise(states):
            if prev.stamp_ns not in sent or abs(sent[prev.stamp_ns] - prev.iq_actual) < Q:
                continue  # unanswered, or answered with the value already in force
            if abs(nxt.iq_actual - sent[prev.stamp_ns]) < Q:
                applied_next += 1
            else:
                # Not on time: the previous command stays in force (never applied late).
                assert abs(nxt.iq_actual - prev.iq_actual) < Q, (prev, nxt, sent[prev.stamp_ns])
                held += 1
        if applied_next:
            break
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    print(f"strict: {applied_next} applied at the next cycle, {held} held; "
          f"on time {diag['commands_on_time']}, late {diag['commands_late']}, "
          f"superseded {diag['commands_superseded']}")
    assert int(diag["commands_late_applied"]) == 0
    assert applied_next >= 1, (applied_next, held, diag)
    assert int(diag["commands_on_time"]) >= applied_next


def _watchdog_reaction(rig: TopicRig, since_ns: int, watchdog_ms: float) -> None:
    """From the motor states since since_ns: the cycle that applied the last command before
    the first zero-current state, and that zero state, are at most watchdog_ms + 1 cycle
    apart, by count and by stamps (the stamps being wake-up times, the loop's measured
    lateness is the only extra)."""
    states = rig.states_since(since_ns)
    zero = next(i for i, s in enumerate(states) if i > 0 and s.iq_actual == 0.0
                and states[i - 1].iq_actual != 0.0)
    first = zero - 1
    while first > 0 and abs(states[first - 1].iq_actual - states[zero - 1].iq_actual) < 1e-9:
        first -= 1
    cycles = zero - first
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    lateness_max_ms = float(diag["lateness_max_total_us"]) / 1e3
    elapsed_ms = (states[zero].stamp_ns - states[first].stamp_ns) / 1e6
    print(f"watchdog {watchdog_ms} ms: zero current {cycles} cycles / {elapsed_ms:.2f} ms "
          f"after the last command (loop lateness max {lateness_max_ms:.2f} ms)")
    assert cycles <= watchdog_ms + 1, cycles
    assert elapsed_ms <= watchdog_ms + 1.0 + lateness_max_ms, (elapsed_ms, lateness_max_ms)
    assert all(s.iq_actual == 0.0 for s in states[zero:zero + 50])


def test_node_sim_watchdog_stops_current_within_watchdog_plus_one_cycle(topic_rig):
    watchdog_ms = 20.0
    rig = topic_rig(**SIM_FAST, watchdog_ms=watchdog_ms, command_max_age_cycles=63)
    rig.enable()
    counter = itertools.count()
    t_start = time.monotonic_ns()
    rig.responder.fn = lambda s: _ramp(next(counter), period=40)
    assert wait_until(lambda: any(s.iq_actual != 0.0 for s in rig.states_since(t_start)), 10.0)
    time.sleep(0.3)
    rig.responder.fn = None
    status = rig.wait_status(lambda s: s.safe_stop, timeout=10.0)
    assert "watchdog" in status.fault
    time.sleep(0.2)
    # Whether the trip came when we stopped or earlier (a stall of this test process longer
    # than the watchdog), it must come within watchdog_ms + 1 cycle of the last command.
    _watchdog_reaction(rig, t_start, watchdog_ms)
    rig.wait_status(lambda s: s.safe_stop and s.state is DriveState.SWITCH_ON_DISABLED)
    wd = rig.diag_after(time.monotonic_ns(), WATCHDOG_DIAG_NAME)
    assert wd["state"] == "tripped" and int(wd["trips"]) >= 1
    # Commands after the trip are ignored; an explicit enable restores control.
    t_ignored = time.monotonic_ns()
    rig.command_until(2.0, lambda: False, timeout=0.2)
    assert all(s.iq_actual == 0.0 for s in rig.states_since(t_ignored))
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    assert int(diag["commands_ignored_safe_stop"]) > 0
    rig.enable()
    t_enabled = time.monotonic_ns()
    assert rig.command_until(2.0, rig.seen_iq(2.0, t_enabled))


def _enable_and_get_current(rig: TopicRig, iq: float, attempts: int = 3) -> int:
    """Enable and stream iq until it flows; returns the monotonic time it was seen."""
    for _ in range(attempts):
        rig.enable()
        t = time.monotonic_ns()
        if rig.command_until(iq, rig.seen_iq(iq, t), timeout=3.0):
            return time.monotonic_ns()
    raise AssertionError(f"no {iq} A after {attempts} enables")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_node_sim_non_finite_command_safe_stops(topic_rig, bad):
    rig = topic_rig(**SIM_FAST, **TOLERANT)
    for _attempt in range(3):
        # From the moment the current was seen: a test process that stalls before sending the
        # bad command lets the watchdog (100 ms) stop the drive first, and that stop must count.
        t_bad = _enable_and_get_current(rig, 3.0)
        rig.command(bad)
        assert rig.status.wait_for(
            lambda r, t=t_bad: any(x.recv_ns > t and x.value.safe_stop for x in r), 5.0)
        stop = next(s for s in rig.statuses_since(t_bad) if s.safe_stop)
        if "non-finite" in stop.fault:
            break
        assert "watchdog" in stop.fault, stop  # this process stalled: try again
    else:
        raise AssertionError("the non-finite command never reached an enabled drive")
    time.sleep(0.05)
    after = [s for s in rig.states_since(t_bad) if s.stamp_ns > stop.stamp_ns]
    assert after and all(s.iq_actual == 0.0 for s in after)
    rig.wait_status(lambda s: s.safe_stop and s.state is DriveState.SWITCH_ON_DISABLED)
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    assert int(diag["commands_non_finite"]) >= 1


def test_node_sim_non_finite_reject_policy_clamp_and_events_executor(topic_rig):
    rig = topic_rig(**SIM_FAST, **TOLERANT, command_nan_policy="reject", iq_limit_a=10.0,
                    executor="events")
    t0 = time.monotonic_ns()
    _enable_and_get_current(rig, 2.0)
    # Beyond the 10 A limit: clamped.
    assert rig.command_until(50.0, rig.seen_iq(10.0, t0), keep_enabled=True)
    assert rig.command_until(-50.0, rig.seen_iq(-10.0, t0), keep_enabled=True)
    for _attempt in range(3):
        for _ in range(5):
            rig.command(math.nan)
            time.sleep(0.005)
        if int(rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)["commands_non_finite"]):
            break
        # A stall of this process let the watchdog stop the drive first (the NaNs were then
        # ignored under the safe stop): current again, then the NaNs again.
        rig.command_until(-50.0, rig.seen_iq(-10.0, time.monotonic_ns()), keep_enabled=True)
    rig.command_until(-50.0, lambda: False, timeout=1.0, keep_enabled=True)
    rig.request(DriveRequestKind.DISABLE)
    states = rig.states_since(t0)
    assert max(abs(s.iq_actual) for s in states) == pytest.approx(10.0, abs=Q)
    stops = [x.value for x in rig.status.received if x.value.safe_stop]
    assert all("watchdog" in s.fault for s in stops), stops  # never for the NaNs
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    assert int(diag["commands_clamped"]) > 10
    assert int(diag["commands_rejected"]) >= 1 and int(diag["commands_non_finite"]) >= 1
    warnings = rig.proc.output().count("clamped")
    assert 1 <= warnings <= 4  # throttled to one a second over ~1.5 s of clamping


def test_node_sim_drive_fault_reaches_drive_status_and_diagnostics(topic_rig):
    rig = topic_rig(**SIM_FAST, **TOLERANT,
                    **{"sim.peak_current": 5.0, "sim.overcurrent_trip": 6.0})
    faulted = None
    for _attempt in range(3):
        rig.enable()
        t = time.monotonic_ns()
        # Above the simulated drive's 6 A trip level.
        rig.command_until(8.0, lambda t=t: any(s.state is DriveState.FAULT and s.safe_stop
                                               for s in rig.statuses_since(t)), timeout=3.0)
        faulted = next((s for s in rig.statuses_since(t)
                        if s.state is DriveState.FAULT and s.safe_stop), None)
        if faulted is not None:
            break
        rig.request(DriveRequestKind.FAULT_RESET)  # a watchdog stop came first: again
    assert faulted is not None, [x.value for x in rig.status.received]
    assert faulted.error_code == ERROR_OVERCURRENT and "0x2310" in faulted.fault
    drive = rig.diag_after(time.monotonic_ns(), DRIVE_STATUS_NAME)
    assert drive["_message"] == "FAULT" and drive["safe_stop"] == "true"
    assert drive["error_code"] == "0x2310"
    t_reset = time.monotonic_ns()
    rig.request(DriveRequestKind.FAULT_RESET)
    rig.wait_status(lambda s: s.state is DriveState.SWITCH_ON_DISABLED and not s.safe_stop
                    and s.stamp_ns > faulted.stamp_ns)
    assert all(s.iq_actual == 0.0 for s in rig.states_since(t_reset))


def test_node_canopen_emulated_enable_commands_and_watchdog(topic_rig):
    watchdog_ms = 50.0
    rig = topic_rig(backend="canopen", **SIM_FAST, **{"canopen.emulate": True},
                    command_max_age_cycles=63, watchdog_ms=watchdog_ms)
    first = rig.wait_status(lambda s: True)
    assert first.backend == "canopen"
    t0 = time.monotonic_ns()
    time.sleep(1.0)
    stamps = [s.stamp_ns for s in rig.states_since(t0)]
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    rig.enable()
    counter = itertools.count()
    t_cmd = time.monotonic_ns()
    rig.responder.fn = lambda s: _ramp(next(counter), period=70)
    assert wait_until(lambda: any(s.iq_actual != 0.0 for s in rig.states_since(t_cmd)), 10.0)
    time.sleep(0.3)
    rig.responder.fn = None
    t_stop = time.monotonic_ns()
    status = rig.wait_status(lambda s: s.safe_stop and "watchdog" in s.fault, timeout=10.0)
    assert status.backend == "canopen"
    time.sleep(0.2)
    assert all(s.iq_actual == 0.0 for s in rig.states_since(t_stop + 200_000_000))
    _watchdog_reaction(rig, t_cmd, watchdog_ms)
    diag = rig.diag_after(time.monotonic_ns(), LOOP_DIAG_NAME)
    print(f"canopen emulated: rate {rate:.0f} Hz, lateness p99 {diag['lateness_p99_us']} us, "
          f"work p50 {diag['work_p50_us']} us, overruns {diag['overruns']}")
    assert rate >= 500.0, rate  # an in-process emulated slave shares the 2 busy cores


# =============================================================================================
# Composition hook, in-process (no DDS hop between controller and driver)
# =============================================================================================
def test_node_cycle_hook_in_process(monkeypatch):
    from rclpy.parameter import Parameter

    lease = leased_domain()
    domain = lease.__enter__()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    session = RosSession(domain)
    node = None
    try:
        probe_node = session.create_node("hook_probe")
        commands = TopicProbe(probe_node, topics.CURRENT_COMMAND)
        states = TopicProbe(probe_node, topics.MOTOR_STATE)
        node = DriverNode(
            cycle_hook=lambda s: 1.5,
            context=session.context,
            parameter_overrides=[Parameter("sched_priority", value=0),
                                 Parameter("lock_memory", value=False),
                                 Parameter("sim.current_loop_tau", value=1e-6)],
        )
        session.executor.add_node(node)
        node.cycle.submit_request(DriveRequestKind.ENABLE)
        assert commands.wait_for(lambda r: len(r) > 200, 10.0)
        assert states.wait_for(lambda r: abs(r[-1].value.iq_actual - 1.5) < Q, 5.0)
        stamps = {x.value.stamp_ns for x in states.received}
        answered = [x.value.answers_stamp_ns for x in commands.received]
        assert sum(a in stamps for a in answered) >= 0.9 * len(answered)
        assert node.cycle.command_stats.late == 0
        # Start-up settings are read-only: a runtime change is refused, not silently ignored.
        result = node.set_parameters([Parameter("watchdog_ms", value=50.0)])[0]
        assert not result.successful
        assert node.get_parameter("watchdog_ms").value == 5.0
    finally:
        if node is not None:
            node.close()
            session.executor.remove_node(node)
            node.destroy_node()
        session.close()
        lease.__exit__(None, None, None)


# =============================================================================================
# Executor choice: resolved like rclpy resolves parameters
# =============================================================================================
def test_executor_choice_follows_rclpy_precedence(tmp_path, monkeypatch):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    monkeypatch.setenv("ROS_DOMAIN_ID", str(CONFIG_ERROR_DOMAIN))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    events = tmp_path / "events.yaml"
    events.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": {"executor": "events"}}}))
    wildcard = tmp_path / "wild.yaml"
    wildcard.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"executor": "events"}}}))
    platform, driver = str(CONFIG / "platform_1dof.yaml"), str(CONFIG / "driver.yaml")
    cases = [
        [driver],
        [driver, str(events)],
        [platform, driver, "-p", "executor:=events"],
        [driver, platform, "-p", "executor:=events"],
        [driver, "-p", "executor:=events"],
        [str(wildcard), driver],
        [driver, str(wildcard)],
        [platform, driver, "-p", "driver_node:executor:=events"],
        [driver, "-p", "driver_node:executor:=events", "-p", "executor:=single"],
        [platform, str(events), driver, "-p", "other_node:executor:=events"],
    ]
    for case in cases:
        argv = ["driver_node", "--ros-args"]
        it = iter(case)
        for a in it:
            argv += ["-p", next(it)] if a == "-p" else ["--params-file", a]
        ctx = Context()
        rclpy.init(args=argv, context=ctx)
        try:
            node = Node(NODE_NAME, context=ctx)
            expected = node._parameter_overrides["executor"].value
            node.destroy_node()
        finally:
            ctx.try_shutdown()
        assert executor_choice(argv) == expected, case
    with pytest.raises(ParameterConfigError, match="executor"):
        executor_choice(["x", "--ros-args", "-p", "executor:=multi"])


# =============================================================================================
# Bad configuration: exit 2, quickly, naming the cause; the loop never starts
# =============================================================================================
BAD_CONFIGS = [
    ({"backend": "ethercat"}, "backend"),
    ({"backend": "canopen", "canopen.node_id": 200}, "canopen.node_id"),
    ({"control_rate_hz": 5000}, "control_rate_hz"),
    ({"watchdog_ms": 0.5}, "watchdog_ms"),
    ({"control_rate_hz": 100, "watchdog_ms": 5.0}, "watchdog_ms"),
    ({"iq_limit_a": 1000.0}, "iq_limit_a"),
    ({"cpu_affinity": [-3]}, "cpu_affinity"),
    ({"sched_priority": 30, "executor_sched_priority": 40}, "must be below sched_priority (30)"),
    ({"no_such_parameter": 1}, "no_such_parameter"),
    ({"sim.q2_0": 0.5}, "sim.q2_0"),
    ({"executor": "multi"}, "executor"),
    ({"backend": "canopen", "canopen.emulate": True, "iq_limit_a": 100.0},
     "refused 0x6073 max current = 3333"),
    ({"backend": "canopen", "canopen.interface": "virtual", "canopen.channel": "evrr-nobody",
      "canopen.sdo_timeout_s": 0.05}, "did not come up"),
]


def test_bad_configuration_exits_2_without_starting_the_loop(tmp_path):
    env_domain = CONFIG_ERROR_DOMAIN
    procs = []
    for i, (overrides, _) in enumerate(BAD_CONFIGS):
        override = tmp_path / f"bad-{i}.yaml"
        override.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": overrides}}))
        procs.append(NodeProcess(
            [VENV_BIN / "driver_node", "--ros-args",
             "--params-file", CONFIG / "platform_1dof.yaml",
             "--params-file", CONFIG / "driver.yaml", "--params-file", override],
            domain_id=env_domain, log_path=tmp_path / f"bad-{i}.log",
            env=ros_env(env_domain, EVRR_EXIT_WITH_PARENT="1")).start())
    failures = []
    t0 = time.monotonic()
    for proc, (overrides, needle) in zip(procs, BAD_CONFIGS, strict=True):
        try:
            code = proc.wait(timeout=max(1.0, 60.0 - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            proc.stop()
            failures.append(f"{overrides}: still running")
            continue
        out = proc.output()
        if code != 2 or needle not in out or "loop running" in out:
            failures.append(f"{overrides}: exit {code}, output:\n{out}")
    assert not failures, "\n".join(failures)


def test_missing_params_file_exits_2(tmp_path):
    proc = NodeProcess([VENV_BIN / "driver_node", "--ros-args", "--params-file",
                        tmp_path / "nope.yaml"], domain_id=CONFIG_ERROR_DOMAIN,
                       log_path=tmp_path / "nope.log").start()
    assert proc.wait(timeout=30.0) == 2
    assert "nope.yaml" in proc.output()
