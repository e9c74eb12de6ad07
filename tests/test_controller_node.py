"""jump_controller as a real process, fed by a test rclpy node with scripted motor states.

Lock-step: each scripted state is published and its command awaited before the next one, so
the assertions are about order and content, not timing. Checked: the latched phase sequence
(idle, positioning, ready, burst, flight, landing, done, then fault when the state stream
stops), every command answers its state's stamp, Iq = iq_peak during the burst, take-off
detected on the first state past the angle, rejected and unknown commands logged with nothing
published but zero commands, the drive requests, exit 0 on SIGINT.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
import yaml
from evrr_control.platform_params import default_platform
from evrr_msgs_py.drive import DriveRequestKind, DriveState, DriveStatus, MotorState
from evrr_msgs_py.jump import JumpCommand, JumpCommandKind, JumpPhase
from std_srvs.srv import Trigger

from evrr_msgs_py import topics
from tests.support.ros_processes import VENV_BIN, TopicProbe, thread_policies, wait_until

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
PLATFORM = default_platform()
TR = PLATFORM.transmission
MS = 1_000_000
# Short dwell times keep the script short; a generous stale time keeps the wall-clock
# watchdog out of a loaded machine's way until the test stops the stream on purpose.
TEST_PARAMS = {"settle_time": 0.01, "landing_settle_time": 0.01, "stale_state_ms": 1000.0}


class Script:
    def __init__(self, node, proc) -> None:
        self.node, self.proc = node, proc
        self.phases = TopicProbe(node, topics.JUMP_PHASE)
        self.commands = TopicProbe(node, topics.CURRENT_COMMAND)
        self.requests = TopicProbe(node, topics.DRIVE_REQUEST)
        self.state_pub = node.create_publisher(topics.MOTOR_STATE.msg_type,
                                               topics.MOTOR_STATE.name, topics.MOTOR_STATE.qos)
        self.status_pub = node.create_publisher(topics.DRIVE_STATUS.msg_type,
                                                topics.DRIVE_STATUS.name,
                                                topics.DRIVE_STATUS.qos)
        self.jump_pub = node.create_publisher(topics.JUMP_COMMAND.msg_type,
                                              topics.JUMP_COMMAND.name, topics.JUMP_COMMAND.qos)
        self.stamp = 2 * 10**9
        self.sent: list[int] = []

    def connected(self) -> bool:
        return (self.state_pub.get_subscription_count() >= 1
                and self.status_pub.get_subscription_count() >= 1
                and self.jump_pub.get_subscription_count() >= 1
                and self.node.count_publishers(topics.CURRENT_COMMAND.name) >= 1
                and bool(self.phases.received))

    def state(self, q2: float, wj: float = 0.0) -> float:
        """Publish one state, wait for the command answering it, return its Iq."""
        self.stamp += MS
        stamp = self.stamp
        self.sent.append(stamp)
        self.state_pub.publish(MotorState(stamp, float(TR.motor_angle(q2)),
                                          float(TR.ratio(q2)) * wj, 0.0).to_msg())
        ok = self.commands.wait_for(
            lambda rs: any(r.value.answers_stamp_ns == stamp for r in rs), timeout=10.0)
        assert ok, f"no command answered stamp {stamp}\n{self.proc.output()}"
        return next(r.value.iq_command for r in reversed(self.commands.received)
                    if r.value.answers_stamp_ns == stamp)

    def status(self, state: DriveState, axis: str = "knee", fault: str = "") -> None:
        self.status_pub.publish(DriveStatus(state, 0x0027 if state is DriveState.OPERATION_ENABLED
                                            else 0x0040, fault=fault, backend="test",
                                            axis=axis).to_msg())

    def call(self, kind: str):
        """The jump command as a service (~/<kind>, std_srvs/Trigger): its answer."""
        client = self.clients[kind]
        assert client.wait_for_service(timeout_sec=30.0), f"/jump_controller/{kind} missing"
        future = client.call_async(Trigger.Request())
        assert wait_until(future.done, 30.0), f"/jump_controller/{kind}: no answer"
        return future.result()

    def command(self, text: str) -> None:
        from std_msgs.msg import String

        self.jump_pub.publish(String(data=text))

    def phase_list(self) -> list[JumpPhase]:
        return [v.phase for v in self.phases.values()]

    def wait_phase(self, phase: JumpPhase, timeout: float = 10.0):
        ok = self.phases.wait_for(lambda rs: any(r.value.phase is phase for r in rs), timeout)
        assert ok, f"no {phase.value} phase; got {self.phase_list()}\n{self.proc.output()}"
        return next(r.value for r in self.phases.received if r.value.phase is phase)

    def wait_log(self, text: str, timeout: float = 10.0) -> None:
        assert wait_until(lambda: text in self.proc.output(), timeout), self.proc.output()


@pytest.fixture(params=["events", "single"])
def controller(request, tmp_path, node_process, ros_session):
    extra = tmp_path / "test_params.yaml"
    # The executor from the params file (the node's declared parameter; no own option).
    extra.write_text(yaml.safe_dump({"jump_controller": {
        "ros__parameters": TEST_PARAMS | {"executor": request.param}}}))
    node = ros_session.create_node("controller_script")
    # Service clients before the server's process (rmw_fastrtps drops an answer to a client
    # whose reply reader the server has not matched yet).
    clients = {k: node.create_client(Trigger, f"/jump_controller/{k}")
               for k in ("position", "start", "abort", "reset")}
    proc = node_process([VENV_BIN / "jump_controller", "--ros-args",
                         "--params-file", CONFIG / "platform_1dof.yaml",
                         "--params-file", CONFIG / "jump_controller.yaml",
                         "--params-file", extra], name="jump_controller")
    script = Script(node, proc)
    script.clients = clients
    assert wait_until(script.connected, timeout=30.0), proc.output()
    script.wait_log(f"executor: {request.param}")
    cfg = yaml.safe_load((CONFIG / "jump_controller.yaml").read_text())
    script.cfg = cfg["jump_controller"]["ros__parameters"] | TEST_PARAMS
    yield script
    if proc.running:
        assert proc.stop() == 0, proc.output()


def test_a_scripted_jump_over_the_topics(controller):
    s = controller
    cfg = s.cfg
    q0, detect = cfg["q2_0"], cfg["q2_takeoff_detect"]
    started = s.wait_phase(JumpPhase.IDLE)
    assert started.reason == "controller started"
    s.status(DriveState.SWITCH_ON_DISABLED)

    # Idle: zero commands, each answering its own state.
    assert [s.state(q0) for _ in range(5)] == [0.0] * 5

    # A start before positioning and an unknown command: rejected, logged, nothing moves.
    s.command("start")
    s.wait_log("rejected jump command 'start': not positioned")
    answer = s.call("start")  # the same refusal as a service: the reason in the answer
    assert not answer.success, answer
    assert answer.message == "not positioned: 'start' is accepted only in ready (phase is idle)"
    s.command("jump!")
    s.wait_log("rejected jump command: unknown jump command 'jump!'")
    assert [s.state(q0) for _ in range(5)] == [0.0] * 5
    assert s.phase_list() == [JumpPhase.IDLE] and not s.requests.received

    # Positioning: the drive is asked to enable; current only once it reports enabled.
    s.command("position")
    s.wait_phase(JumpPhase.POSITIONING)
    assert s.requests.wait_count(1, timeout=10.0)
    assert s.requests.values()[0].kind is DriveRequestKind.ENABLE
    assert s.state(q0) == 0.0  # the drive still reports SWITCH_ON_DISABLED
    s.status(DriveState.OPERATION_ENABLED)
    for _ in range(200):
        if s.state(q0) > 0.0:
            break
        time.sleep(0.005)
    else:
        raise AssertionError("the controller never saw the enabled drive")
    for _ in range(100):
        s.state(q0)
        if JumpPhase.READY in s.phase_list():
            break
    s.wait_phase(JumpPhase.READY, timeout=1.0)

    # Burst: iq_peak on every state until the first one past the take-off angle.
    s.command("start")
    s.wait_phase(JumpPhase.BURST)
    angles = [q0 + (detect - 1e-4 - q0) * i / 19 for i in range(20)]
    assert [s.state(q, 8.0) for q in angles] == [cfg["iq_peak"]] * 20
    iq = s.state(detect + 1e-4, 25.0)
    flight = s.wait_phase(JumpPhase.FLIGHT)
    assert flight.stamp_ns == s.stamp and iq < 0.0

    # A second start during the jump: rejected, the jump goes on.
    s.command("start")
    s.wait_log("rejected jump command 'start': a jump is already in progress")
    answer = s.call("start")  # no state sent since: still in flight
    assert not answer.success and answer.message == "a jump is already in progress (phase " \
        "flight)", answer

    s.state(cfg["q2_flight"])
    s.wait_phase(JumpPhase.LANDING)
    s.state(cfg["q2_landing"] - 0.15, -4.0)  # touchdown
    for _ in range(100):
        s.state(cfg["q2_landing"])
        if JumpPhase.DONE in s.phase_list():
            break
    s.wait_phase(JumpPhase.DONE, timeout=1.0)

    # The state stream stops: the wall-clock watchdog faults and asks for a quick stop.
    fault = s.wait_phase(JumpPhase.FAULT, timeout=10.0)
    assert "stale" in fault.reason
    assert s.requests.wait_for(
        lambda rs: any(r.value.kind is DriveRequestKind.QUICK_STOP for r in rs), 5.0)

    assert s.phase_list() == [JumpPhase.IDLE, JumpPhase.POSITIONING, JumpPhase.READY,
                              JumpPhase.BURST, JumpPhase.FLIGHT, JumpPhase.LANDING,
                              JumpPhase.DONE, JumpPhase.FAULT]
    # One command per state, in order, each stamped with the state it answers.
    assert [c.answers_stamp_ns for c in s.commands.values()] == s.sent


def test_abort_and_reset_over_the_topics(controller):
    s = controller
    q0 = s.cfg["q2_0"]
    s.wait_phase(JumpPhase.IDLE)
    s.status(DriveState.OPERATION_ENABLED)
    assert s.state(q0) == 0.0  # a state first: 'position' needs a known joint angle
    s.command(JumpCommand(JumpCommandKind.POSITION).to_msg().data)
    s.wait_phase(JumpPhase.POSITIONING)
    for _ in range(200):
        if s.state(q0) > 0.0:
            break
        time.sleep(0.005)
    s.command("abort")
    fault = s.wait_phase(JumpPhase.FAULT)
    assert fault.reason == "abort command"
    assert [s.state(q0) for _ in range(5)] == [0.0] * 5
    s.command("reset")
    assert s.phases.wait_for(lambda rs: rs[-1].value.phase is JumpPhase.IDLE, 10.0)
    assert s.requests.wait_for(lambda rs: len(rs) >= 3, 10.0)
    kinds = [r.kind for r in s.requests.values()]
    assert kinds == [DriveRequestKind.ENABLE, DriveRequestKind.QUICK_STOP,
                     DriveRequestKind.DISABLE]


def test_only_its_own_axis_drive_status_counts(controller):
    """A driver of N axes publishes one drive status per axis (field `axis`): a fault on
    another axis is not taken as the knee's (the driver then safe-stops every axis anyway,
    which the knee's own status reports); the knee's own fault faults the jump."""
    s = controller
    q0 = s.cfg["q2_0"]
    s.wait_phase(JumpPhase.IDLE)
    s.status(DriveState.OPERATION_ENABLED)
    assert s.state(q0) == 0.0  # a state first: 'position' needs a known joint angle
    s.command("position")
    s.wait_phase(JumpPhase.POSITIONING)
    for _ in range(200):  # until the controller has taken the enabled status
        if s.state(q0) > 0.0:
            break
        time.sleep(0.005)
    else:
        raise AssertionError("the controller never saw the enabled drive")

    s.status(DriveState.FAULT, axis="hip", fault="hip overcurrent")
    s.wait_log("drive status of axis 'hip' ignored (this controller's axis: 'knee')")
    # Every state after it (same reliable stream, in order): still positioning, current on.
    assert all(s.state(q0) > 0.0 for _ in range(20)), s.proc.output()
    assert JumpPhase.FAULT not in s.phase_list()

    s.status(DriveState.FAULT, fault="knee overcurrent")
    s.state(q0)
    fault = s.wait_phase(JumpPhase.FAULT)
    assert fault.reason.startswith("drive fault: FAULT") and "knee overcurrent" in fault.reason


def test_a_separate_controller_runs_its_threads_fifo_40(controller):
    """executor_sched_priority as shipped: every thread of the jump_controller process (the
    executor, Fast DDS's) at SCHED_FIFO 40, below the driver loop's 50."""
    s = controller
    assert s.proc.wait_for_output("jump controller ready", 10.0), s.proc.output()
    out = s.proc.output()
    if "not permitted" in out:
        pytest.skip(f"SCHED_FIFO not permitted on this machine:\n{out}")
    policies = thread_policies(s.proc.proc.pid)
    assert policies and all(v == (os.SCHED_FIFO, 40) for v in policies.values()), policies
    assert any(name.startswith("dds.") for _, name in policies), policies


def test_composed_the_controllers_axis_must_be_the_drivers_first(node_process):
    """jump_pipeline steps the controller with the driver's first axis's state: another
    `axis` is refused at the driver's configure, exit 2, naming the parameter; nothing was
    enabled."""
    proc = node_process([VENV_BIN / "jump_pipeline", "--ros-args",
                         "--params-file", CONFIG / "platform_1dof.yaml",
                         "--params-file", CONFIG / "driver.yaml",
                         "--params-file", CONFIG / "jump_controller.yaml",
                         "-p", "jump_controller:axis:=hip"], name="jump_pipeline")
    code = proc.wait(60)
    out = proc.output()
    assert code == 2, out
    assert ("node '/jump_controller': parameter 'axis' is 'hip', but composed the controller "
            "jumps the driver's first axis, 'knee' (its axes: knee)") in out, out
    assert "Traceback" not in out and "OPERATION_ENABLED" not in out, out
