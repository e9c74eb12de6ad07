"""driver_node: the per-cycle rules on the sim backend in-process (synthetic time, exact), then
the node as a real process on its topics (sim and canopen emulated backends), the composition
hook in-process, the params file against the table, and bad configurations (exit 2).

Topic-level runs use ROS_DOMAIN_ID 30..38 (39 for the configuration-error runs) with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. Parameters are changed with an extra params file after
config/driver.yaml: rclpy lets a node-specific params-file entry beat `-p` when a '/**' file
comes first (tests/test_executor_rule.py shows rcl's order), so `-p` cannot override
driver.yaml.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from evrr_control.platform_params import build_platform
from evrr_drivers.drive import make_drive
from evrr_drivers.driver.config import (
    ALL_PARAM_SPECS,
    NODE_NAME,
    NODE_PARAM_SPECS,
    DriverConfig,
    drive_config,
)
from evrr_drivers.driver.cycle import DriverCycle
from evrr_drivers.driver.diagnostics import LOOP_DIAG_NAME, WATCHDOG_DIAG_NAME, diagnostics_array
from evrr_drivers.driver.node import DriverNode
from evrr_drivers.loop_stats import LoopStats
from evrr_drivers.sim.simulated_elmo import ERROR_OVERCURRENT
from evrr_msgs_py.domain_lease import try_lease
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
from sensor_msgs.msg import JointState

from evrr_msgs_py import topics
from tests.support.ros_processes import (
    DOMAINS,
    HUNG_PROCESS_S,
    VENV_BIN,
    NodeProcess,
    RosSession,
    TopicProbe,
    ros_env,
    run_few_at_a_time,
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
# Topic-level logic tests run the driver on its lockstep clock, this test's node its only
# participant and the source of its commands: every state is answered before the next one.
LOCKSTEP_ME = "driver_test"
START_CYCLES = 100  # the lockstep rig's first permit: the clock runs that far, then waits
LOCKSTEP_PARAMS = {"clock": "lockstep", "use_sim_time": True,
                   "lockstep.participants": [LOCKSTEP_ME],
                   "lockstep.command_source": LOCKSTEP_ME}


# =============================================================================================
# The cycle, in-process, synthetic time (exact cycle counting)
# =============================================================================================
def _cdr(data: bytes, msg_type: type) -> Any:
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, msg_type)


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
            # The cycle publishes exact CDR bytes: decoded as a subscriber would.
            publish_state=lambda m: self.states.append(MotorState.from_msg(_cdr(m, JointState))),
            publish_status=lambda m: self.statuses.append(
                DriveStatus.from_msg(_cdr(m, DiagnosticStatus))),
            publish_truth=lambda m: self.truths.append(_cdr(m, JointState)),
            publish_command=lambda m: self.commands.append(
                CurrentCommand.from_msg(_cdr(m, JointState))),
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


def test_the_current_limit_is_bounded_by_the_motor_models_peak_current():
    """iq_limit_a may not exceed model.motor.iq_peak (92 A on the platform): the bound is the
    model's value, named in the table and in the refusal, and follows a different motor."""
    values = {s.name: s.default for s in ALL_PARAM_SPECS}
    assert DriverConfig.from_values(values | {"iq_limit_a": 92.0}).iq_limit_a == 92.0
    with pytest.raises(ParameterConfigError) as info:
        DriverConfig.from_values(values | {"iq_limit_a": 150.0})
    assert str(info.value) == (
        "node 'driver_node': parameter 'iq_limit_a' = 150 A is outside [0.1, 92] A: at most "
        "the motor's peak current 'model.motor.iq_peak' = 92 A (config/platform_1dof.yaml)")
    bigger = values | {"model.motor.iq_peak": 120.0, "iq_limit_a": 110.0}
    assert DriverConfig.from_values(bigger).iq_limit_a == 110.0
    with pytest.raises(ParameterConfigError, match=r"\[0.1, 120\] A"):
        DriverConfig.from_values(bigger | {"iq_limit_a": 121.0})
    spec = next(s for s in NODE_PARAM_SPECS if s.name == "iq_limit_a")
    assert spec.allowed_text() == "[0.1, model.motor.iq_peak] A"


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

    def __init__(self, node, lockstep: bool = False) -> None:
        self.fn: Callable[[MotorState], float | None] | None = None
        self.sent: list[tuple[int, float]] = []
        self.sent_at: list[int] = []
        spec = topics.CURRENT_COMMAND
        self.pub = node.create_publisher(spec.msg_type, spec.name,
                                         topics.stream_qos(spec, lockstep))
        self._cmd = CurrentCommand(0, 0.0).to_msg()
        super().__init__(node, topics.MOTOR_STATE,
                         qos=topics.stream_qos(topics.MOTOR_STATE, lockstep))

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
    """driver_node as a process + a test node with probes, a responder and requests.

    lockstep=True: the driver on its lockstep clock with this test node as its one
    participant and command source: the responder answers every state (0 A unless fn says
    otherwise; fn returning None leaves a state unanswered), and hold(t) stops the clock at
    the state stamped t so that what the test does next takes effect at a known cycle."""

    def __init__(self, session: EventsSession, proc: NodeProcess, lockstep: bool = False) -> None:
        from evrr_msgs_py import qos

        self.session = session
        self.proc = proc
        self.lockstep = lockstep
        self.node = session.create_node(LOCKSTEP_ME)
        self.states = self.responder = StateProbe(self.node, lockstep)
        self.status = TopicProbe(self.node, topics.DRIVE_STATUS)
        self.diag = TopicProbe(self.node, topics.DIAGNOSTICS)
        spec = topics.DRIVE_REQUEST
        # Lockstep: requests acknowledged before the clock is let go (qos.ACKED_REQUEST).
        self.req_pub = self.node.create_publisher(
            spec.msg_type, spec.name, qos.ACKED_REQUEST if lockstep else spec.qos)
        self.permits = None
        if lockstep:
            from evrr_msgs_py.lockstep import PermitPublisher

            self.responder.fn = lambda s: 0.0
            self.permits = PermitPublisher(self.node, LOCKSTEP_ME)
            self.permits.permit(START_CYCLES * PERIOD)  # the clock then moves by hold()
        session.start()

    def wait_connected(self, timeout: float = 20.0) -> None:
        ok = wait_until(lambda: self.req_pub.get_subscription_count() > 0
                        and self.responder.pub.get_subscription_count() > 0
                        and len(self.states.received) > 50, timeout)
        assert ok, "driver_node not connected\n" + self.proc.output()

    def request(self, kind: DriveRequestKind) -> None:
        self.req_pub.publish(DriveRequest(kind).to_msg())
        if self.lockstep:
            from rclpy.duration import Duration

            assert self.req_pub.wait_for_all_acked(Duration(seconds=10.0)), "request not acked"

    # -- lockstep ---------------------------------------------------------------------------
    def newest_stamp(self) -> int:
        received = self.states.received
        return received[-1].value.stamp_ns if received else 0

    def hold(self, stamp_ns: int, timeout: float = 30.0) -> None:
        """Stop the clock at the state stamped stamp_ns (seen and answered)."""
        self.permits.permit(stamp_ns)
        assert wait_until(lambda: self.newest_stamp() >= stamp_ns, timeout), \
            f"clock at {self.newest_stamp()}, not {stamp_ns}\n{self.proc.output()[-2000:]}"
        assert self.newest_stamp() == stamp_ns, "the clock ran past its permit"

    def advance(self, cycles: int = 20) -> int:
        """Let the (held) clock run `cycles` periods; returns the stamp it is held at."""
        stamp = self.newest_stamp() + cycles * PERIOD
        self.hold(stamp)
        return stamp

    def wait_stamp(self, stamp_ns: int, timeout: float = 60.0) -> None:
        assert wait_until(lambda: self.newest_stamp() >= stamp_ns, timeout), \
            f"clock at {self.newest_stamp()}, not {stamp_ns}\n{self.proc.output()[-2000:]}"

    def states_between(self, lo_ns: int, hi_ns: int) -> list[MotorState]:
        return [x.value for x in list(self.states.received) if lo_ns <= x.value.stamp_ns <= hi_ns]

    def diag_at_least(self, name: str, key: str, value: int, timeout: float = 30.0
                      ) -> dict[str, str]:
        """The first /diagnostics status `name` whose counter `key` reached value."""
        def found() -> dict[str, str] | None:
            for x in list(self.diag.received):
                v = _diag_values(x.msg, name)
                if v is not None and int(v.get(key, "0")) >= value:
                    return v
            return None
        assert wait_until(lambda: found() is not None, timeout), \
            f"no {name} with {key} >= {value}"
        return found()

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
        # The leases every run of ours takes (domain_lease); DOMAINS' ids are leased already.
        lease = try_lease(domain) if OWN_RANGE else None
        if OWN_RANGE and lease is None:
            continue
        try:
            if _graph_is_empty(domain):
                yield domain
                return
            _OCCUPIED.add(domain)
        finally:
            if lease is not None:
                lease.release()
    pytest.fail("no free ROS domain for this test (all leased or occupied by strangers)")


@pytest.fixture
def topic_rig(tmp_path, monkeypatch):
    """factory(**overrides) -> TopicRig with driver_node running (own domain)."""
    started: list[tuple[NodeProcess, EventsSession]] = []
    leases = contextlib.ExitStack()

    def start(lockstep: bool = False, **overrides: Any) -> TopicRig:
        if lockstep:
            overrides = {**LOCKSTEP_PARAMS, **overrides}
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
                assert proc.wait_for_output("drive disabled until an 'enable' request", 30.0), \
                    proc.output()
                rig = TopicRig(session, proc, lockstep=lockstep)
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


def _enable_at_hold(rig: TopicRig) -> int:
    """With the clock held, enable; returns the stamp of the OPERATION_ENABLED status (the
    clock is held again right after it)."""
    held = rig.advance()
    n = len(rig.status.received)
    rig.request(DriveRequestKind.ENABLE)
    rig.hold(held + 10 * PERIOD)
    enabled = [x.value for x in rig.status.received[n:]
               if x.value.state is DriveState.OPERATION_ENABLED]
    assert enabled, f"not enabled: {[x.value for x in rig.status.received]}"
    return enabled[0].stamp_ns


def test_node_lockstep_stamps_enable_sequence_and_no_current_before_enable(topic_rig):
    rig = topic_rig(lockstep=True, **SIM_FAST)
    first = rig.wait_status(lambda s: True)
    assert first.state is DriveState.SWITCH_ON_DISABLED and not first.safe_stop
    assert first.backend == "sim" and first.stamp_ns == PERIOD
    # Commands while disabled: no current. One state per period of simulation time.
    rig.responder.fn = lambda s: 5.0
    held = rig.advance(500)
    window = rig.states_between(0, held)
    assert [s.stamp_ns for s in window] == list(range(PERIOD, held + PERIOD, PERIOD))
    assert all(s.iq_actual == 0.0 for s in window)
    # The enable request, sent with the clock held at t, acts at t + 1 period; each CiA 402
    # transition takes one cycle.
    rig.responder.fn = lambda s: 0.0
    n = len(rig.status.received)
    rig.request(DriveRequestKind.ENABLE)
    rig.hold(held + 10 * PERIOD)
    seq = [(x.value.state, x.value.stamp_ns) for x in rig.status.received[n:]]
    assert seq == [(DriveState.READY_TO_SWITCH_ON, held + PERIOD),
                   (DriveState.SWITCHED_ON, held + 2 * PERIOD),
                   (DriveState.OPERATION_ENABLED, held + 3 * PERIOD)], seq
    # Enabled, zero commanded: no current.
    rig.hold(held + 1300 * PERIOD)  # past a second of simulation time: /diagnostics
    assert all(s.iq_actual == 0.0 for s in rig.states_between(held, held + 1300 * PERIOD))
    diag = rig.diag_at_least(LOOP_DIAG_NAME, "cycles_total", 1)
    assert diag["clock"] == "lockstep" and diag["lockstep_lost"] == ""
    held = rig.advance()
    rig.request(DriveRequestKind.DISABLE)
    rig.advance()
    rig.wait_status(lambda s: s.state is DriveState.SWITCH_ON_DISABLED and s.stamp_ns > held)


def test_node_lockstep_every_command_applies_at_the_next_cycle(topic_rig):
    rig = topic_rig(lockstep=True, **SIM_FAST)
    enabled = _enable_at_hold(rig)
    held = rig.newest_stamp()
    rig.responder.fn = lambda s: _ramp((s.stamp_ns - held) // PERIOD, period=40)
    end = held + 1000 * PERIOD
    rig.hold(end + 1000 * PERIOD)  # and a /diagnostics after the window
    sent = dict(rig.responder.sent)
    states = rig.states_between(held, end + PERIOD)
    for prev, nxt in itertools.pairwise(states):
        assert prev.stamp_ns in sent, f"state {prev.stamp_ns} not answered"
        assert abs(nxt.iq_actual - sent[prev.stamp_ns]) < Q, (prev, nxt, sent[prev.stamp_ns])
    diag = rig.diag_at_least(LOOP_DIAG_NAME, "commands_on_time", 1000)
    assert int(diag["commands_late"]) == 0 and int(diag["commands_missing"]) == 0, diag
    assert enabled < held


def test_node_lockstep_lost_command_source_safe_stops_at_the_next_cycle(topic_rig):
    rig = topic_rig(lockstep=True, **SIM_FAST, **{"lockstep.timeout_ms": 1000.0})
    _enable_at_hold(rig)
    last = rig.newest_stamp() + 100 * PERIOD
    rig.responder.fn = lambda s: 2.0 if s.stamp_ns <= last else None
    rig.permits.forever()  # lost, we no longer hold the clock anyway
    stop = rig.wait_status(lambda s: s.safe_stop, timeout=30.0)
    # The state after `last` goes unanswered; after the wall-clock limit the next cycle sends
    # zero current (the safe stop), the one after quick-stops; the clock goes on without us.
    assert "lockstep: no command from 'driver_test'" in stop.fault, stop
    assert stop.stamp_ns == last + 2 * PERIOD, (stop, last)
    rig.wait_stamp(last + 200 * PERIOD)
    states = rig.states_between(last - 10 * PERIOD, last + 200 * PERIOD)
    assert all(abs(s.iq_actual - 2.0) < Q for s in states if s.stamp_ns <= last + PERIOD)
    assert all(s.iq_actual == 0.0 for s in states if s.stamp_ns >= stop.stamp_ns)
    rig.wait_status(lambda s: s.safe_stop and s.state is DriveState.SWITCH_ON_DISABLED)
    diag = rig.diag_at_least(WATCHDOG_DIAG_NAME, "safe_stops", 1)
    assert diag["safe_stop_reason"].startswith("lockstep: no command"), diag


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_node_lockstep_non_finite_command_safe_stops(topic_rig, bad):
    rig = topic_rig(lockstep=True, **SIM_FAST)
    _enable_at_hold(rig)
    at = rig.newest_stamp() + 50 * PERIOD
    rig.responder.fn = lambda s: bad if s.stamp_ns == at else 3.0
    rig.hold(at + 1500 * PERIOD)
    stop = rig.wait_status(lambda s: s.safe_stop)
    assert "non-finite" in stop.fault and stop.stamp_ns == at + PERIOD, (stop, at)
    states = rig.states_between(at - 20 * PERIOD, at + 100 * PERIOD)
    assert all(abs(s.iq_actual - 3.0) < Q for s in states if s.stamp_ns <= at)
    assert all(s.iq_actual == 0.0 for s in states if s.stamp_ns > at)
    rig.wait_status(lambda s: s.safe_stop and s.state is DriveState.SWITCH_ON_DISABLED)
    diag = rig.diag_at_least(LOOP_DIAG_NAME, "commands_non_finite", 1)
    assert int(diag["commands_non_finite"]) == 1 and int(diag["commands_ignored_safe_stop"]) > 0


def test_node_lockstep_reject_policy_clamp_and_single_executor(topic_rig):
    # The non-default executor (events is the shipped one, every other test's).
    rig = topic_rig(lockstep=True, **SIM_FAST, command_nan_policy="reject", iq_limit_a=10.0,
                    executor="single")
    _enable_at_hold(rig)
    t0 = rig.newest_stamp()

    def k(s) -> int:  # cycles since t0
        return (s.stamp_ns - t0) // PERIOD

    # Answers to the states k cycles after t0 (the one at t0 went out before: 0 A): up to 1500
    # +50 A, then -50 A (both beyond the 10 A limit) to 3000, 3 NaNs (fewer than the 5 ms
    # watchdog: a NaN is no fresh command), then 2 A; each acts at the next cycle.
    rig.responder.fn = lambda s: (50.0 if k(s) < 1500 else -50.0 if k(s) < 3000
                                  else math.nan if k(s) < 3003 else 2.0)
    rig.hold(t0 + 4200 * PERIOD)  # and a /diagnostics after the window
    states = {s.stamp_ns: s.iq_actual for s in rig.states_between(t0, t0 + 3200 * PERIOD)}

    def iq(cycles: int) -> float:
        return states[t0 + cycles * PERIOD]

    assert all(abs(iq(c) - 10.0) < Q for c in range(2, 1501))
    assert all(abs(iq(c) + 10.0) < Q for c in range(1501, 3004))  # NaNs: the previous stays
    assert all(abs(iq(c) - 2.0) < Q for c in range(3004, 3200))
    assert not [x.value for x in rig.status.received if x.value.safe_stop]
    diag = rig.diag_at_least(LOOP_DIAG_NAME, "commands_rejected", 3)
    assert int(diag["commands_clamped"]) == 2999, diag
    assert int(diag["commands_rejected"]) == 3 and int(diag["commands_non_finite"]) == 3, diag
    # Warned once a second of (simulation) time: at the first clamp, 1 s and 2 s later.
    assert rig.proc.output().count("clamped (total") == 3, rig.proc.output()[-3000:]


def test_node_lockstep_drive_fault_reaches_drive_status_and_diagnostics(topic_rig):
    rig = topic_rig(lockstep=True, **SIM_FAST,
                    **{"sim.peak_current": 5.0, "sim.overcurrent_trip": 6.0})
    _enable_at_hold(rig)
    at = rig.newest_stamp()
    rig.responder.fn = lambda s: 8.0  # above the simulated drive's 6 A trip level
    rig.hold(at + 1200 * PERIOD)
    faulted = rig.wait_status(lambda s: s.state is DriveState.FAULT and s.safe_stop)
    assert faulted.error_code == ERROR_OVERCURRENT and "0x2310" in faulted.fault
    # The first 8 A command answers the state after the hold and acts one cycle later; the
    # drive trips in that period and its statusword says so at the next exchange.
    assert faulted.stamp_ns == at + 3 * PERIOD, (faulted, at)

    def fault_diag() -> dict[str, str] | None:
        for x in list(rig.diag.received):
            drive = _diag_values(x.msg, DRIVE_STATUS_NAME)
            if drive is not None and drive["_message"] == "FAULT":
                return drive
        return None
    assert wait_until(lambda: fault_diag() is not None, 30.0), "no FAULT on /diagnostics"
    drive = fault_diag()
    assert drive["safe_stop"] == "true"
    assert drive["error_code"] == "0x2310"
    rig.responder.fn = lambda s: 0.0
    held = rig.advance()
    rig.request(DriveRequestKind.FAULT_RESET)
    rig.advance(100)
    reset = rig.wait_status(lambda s: s.state is DriveState.SWITCH_ON_DISABLED
                            and not s.safe_stop and s.stamp_ns > faulted.stamp_ns)
    assert reset.stamp_ns == held + PERIOD, (reset, held)
    assert all(s.iq_actual == 0.0 for s in rig.states_between(held, held + 100 * PERIOD))


def test_node_lockstep_canopen_emulated_commands_and_lost_source(topic_rig):
    rig = topic_rig(lockstep=True, backend="canopen", **SIM_FAST, **{"canopen.emulate": True},
                    **{"lockstep.timeout_ms": 1000.0})
    first = rig.wait_status(lambda s: True)
    assert first.backend == "canopen"
    _enable_at_hold(rig)
    held = rig.newest_stamp()
    last = held + 500 * PERIOD
    rig.responder.fn = lambda s: (_ramp((s.stamp_ns - held) // PERIOD, period=70)
                                  if s.stamp_ns <= last else None)
    rig.permits.forever()
    stop = rig.wait_status(lambda s: s.safe_stop, timeout=30.0)
    assert stop.backend == "canopen" and "lockstep: no command" in stop.fault, stop
    assert stop.stamp_ns == last + 2 * PERIOD, (stop, last)
    rig.wait_stamp(last + 100 * PERIOD)
    sent = dict(rig.responder.sent)
    states = rig.states_between(held, last + 100 * PERIOD)
    # Over CANopen too, each command acts at the next cycle (per-mille units: 0.03 A).
    for prev, nxt in itertools.pairwise([s for s in states if s.stamp_ns <= last + PERIOD]):
        assert abs(nxt.iq_actual - sent[prev.stamp_ns]) < Q, (prev, nxt, sent[prev.stamp_ns])
    assert all(s.iq_actual == 0.0 for s in states if s.stamp_ns >= stop.stamp_ns)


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
    """Real time: the watchdog's stop measured against the loop's own counted lateness (what
    holds on any load)."""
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
    # (An explicit enable restoring control is logic: the lockstep tests and the cycle tests
    # show it; here a stall of this test process longer than the watchdog would trip it again.)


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
        # Every command answers a state of the same cycle. The two probes match the driver's
        # publishers at different moments and take the two streams in no fixed order, so
        # only commands answering states inside the received states' span are compared:
        # both streams are reliable, so inside it every state was received.
        stamps = {x.value.stamp_ns for x in states.received}
        answered = [x.value.answers_stamp_ns for x in commands.received]
        inside = [a for a in answered if min(stamps) <= a <= max(stamps)]
        assert len(inside) >= 100
        assert [a for a in inside if a not in stamps] == []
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
# Bad configuration: exit 2, quickly, naming the cause; the loop never starts
# =============================================================================================
BAD_CONFIGS = [
    ({"backend": "ethercat"}, "backend"),
    ({"backend": "canopen", "canopen.node_ids": [200]}, "canopen.node_ids"),
    ({"control_rate_hz": 5000}, "control_rate_hz"),
    ({"watchdog_ms": 0.5}, "watchdog_ms"),
    ({"control_rate_hz": 100, "watchdog_ms": 5.0}, "watchdog_ms"),
    ({"iq_limit_a": 1000.0}, "iq_limit_a"),
    ({"iq_limit_a": 150.0}, "parameter 'iq_limit_a' = 150 A is outside [0.1, 92] A: at most "
                            "the motor's peak current 'model.motor.iq_peak' = 92 A"),
    ({"cpu_affinity": [-3]}, "cpu_affinity"),
    ({"sched_priority": 30, "executor_sched_priority": 40}, "must be below sched_priority (30)"),
    ({"no_such_parameter": 1}, "no_such_parameter"),
    ({"sim.q2_0": 0.5}, "sim.q2_0"),
    ({"executor": "multi"}, "executor"),
    # Within the motor's peak but above the drive's own (80 A): the drive refuses 0x6073.
    ({"backend": "canopen", "canopen.emulate": True, "sim.peak_current": 80.0,
      "iq_limit_a": 90.0}, "refused 0x6073 max current = 3000"),
    ({"backend": "canopen", "canopen.interface": "virtual", "canopen.channel": "evrr-nobody",
      "canopen.sdo_timeout_s": 0.05}, "did not come up"),
    # The lockstep clock drives simulated hardware only: refused before anything is enabled.
    ({"clock": "lockstep", "backend": "canopen"}, "parameter 'clock' = 'lockstep' needs a "
                                                  "simulated drive"),
    ({"clock": "wallclock"}, "clock"),
    ({"lockstep.real_time_factor": -1.0}, "lockstep.real_time_factor"),
    ({"lockstep.timeout_ms": 0.0}, "lockstep.timeout_ms"),
    ({"lockstep.command_source": "jump_controller"}, "must be one of lockstep.participants"),
    ({"lockstep.participants": ["monitor", "monitor"]}, "names a node twice"),
]


def test_bad_configuration_exits_2_without_starting_the_loop(tmp_path):
    env_domain = CONFIG_ERROR_DOMAIN

    def starter(i: int, overrides: dict):
        def start() -> NodeProcess:
            override = tmp_path / f"bad-{i}.yaml"
            override.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": overrides}}))
            return NodeProcess(
                [VENV_BIN / "driver_node", "--ros-args",
                 "--params-file", CONFIG / "platform_1dof.yaml",
                 "--params-file", CONFIG / "driver.yaml", "--params-file", override],
                domain_id=env_domain, log_path=tmp_path / f"bad-{i}.log",
                env=ros_env(env_domain, EVRR_EXIT_WITH_PARENT="1")).start()
        return start

    results = run_few_at_a_time([starter(i, o) for i, (o, _) in enumerate(BAD_CONFIGS)])
    failures = []
    for (code, out), (overrides, needle) in zip(results, BAD_CONFIGS, strict=True):
        if code is None:
            failures.append(f"{overrides}: still running after {HUNG_PROCESS_S:g} s")
        elif code != 2 or needle not in out or "loop running" in out:
            failures.append(f"{overrides}: exit {code}, output:\n{out}")
    assert not failures, "\n".join(failures)


def test_missing_params_file_exits_2(tmp_path):
    proc = NodeProcess([VENV_BIN / "driver_node", "--ros-args", "--params-file",
                        tmp_path / "nope.yaml"], domain_id=CONFIG_ERROR_DOMAIN,
                       log_path=tmp_path / "nope.log").start()
    assert proc.wait(timeout=30.0) == 2
    assert "nope.yaml" in proc.output()
