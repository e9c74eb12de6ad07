"""Every topic of the stack: name, standard message type, QoS, contract class, meaning.

The only place topic names and QoS are written; nodes, the recorder, the replay tool and the
tests look them up here.
"""

from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Header, String

from . import drive, jump, knee, lockstep, qos, sim

NAMESPACE = "/evrr"


@dataclass(frozen=True)
class TopicSpec:
    name: str
    msg_type: type
    qos: QoSProfile
    contract: type | None
    publisher: str
    description: str

    @property
    def type_name(self) -> str:
        """ROS type name as 'pkg/msg/Type' (what rosbag2 and ros2 topic show)."""
        module = self.msg_type.__module__.split(".")[0]
        return f"{module}/msg/{self.msg_type.__name__}"


MOTOR_STATE = TopicSpec(
    f"{NAMESPACE}/motor_state", JointState, qos.STATE_STREAM, drive.MotorState, "driver_node",
    "every 1 kHz cycle: motor angle [rad], motor speed [rad/s], Iq actual [A] (effort)",
)
CURRENT_COMMAND = TopicSpec(
    f"{NAMESPACE}/current_command", JointState, qos.COMMAND_STREAM, drive.CurrentCommand,
    "jump_controller", "Iq command [A] (effort), stamped with the motor state it answers",
)
DRIVE_STATUS = TopicSpec(
    f"{NAMESPACE}/drive_status", DiagnosticStatus, qos.LATCHED, drive.DriveStatus, "driver_node",
    "CiA 402 state, statusword, error code, fault text; on every change (latched)",
)
DRIVE_REQUEST = TopicSpec(
    f"{NAMESPACE}/drive_request", String, qos.REQUEST, drive.DriveRequest, "operator/controller",
    "explicit power-state request: enable | disable | quick_stop | fault_reset",
)
JUMP_COMMAND = TopicSpec(
    f"{NAMESPACE}/jump_command", String, qos.REQUEST, jump.JumpCommand, "operator",
    "jump controller command: position | start | abort | reset",
)
JUMP_PHASE = TopicSpec(
    f"{NAMESPACE}/jump_phase", DiagnosticStatus, qos.LATCHED, jump.PhaseTransition,
    "jump_controller", "every phase transition with its reason (latched, depth 10)",
)
KNEE_STATE = TopicSpec(
    f"{NAMESPACE}/knee_state", JointState, qos.SENSOR_DATA, knee.KneeState, "monitor",
    "q2 [rad], omega_J [rad/s], tau_J [N m] through k(q2)",
)
JOINT_POWER = TopicSpec(
    f"{NAMESPACE}/joint_power", Float64, qos.SENSOR_DATA, knee.JointPower, "monitor",
    "P_J = tau_J * omega_J [W]",
)
COM_VELOCITY = TopicSpec(
    f"{NAMESPACE}/com_velocity", TwistStamped, qos.SENSOR_DATA, knee.ComVelocity, "monitor",
    "vertical CoM velocity J(q2) q2_dot [m/s] in twist.linear.z",
)
JUMP_REPORT = TopicSpec(
    f"{NAMESPACE}/jump_report", DiagnosticStatus, qos.LATCHED_SINGLE, jump.JumpReport, "monitor",
    "per-jump report: peaks, take-off, the jump height three ways (predicted), phase "
    "durations (latched)",
)
SIM_TRUTH = TopicSpec(
    f"{NAMESPACE}/sim_truth", JointState, qos.STATE_STREAM, sim.SimTruth, "driver_node (sim)",
    "simulated hardware ground truth: q2, CoM height/velocity, hip height, ground force, contact",
)
LOCKSTEP = TopicSpec(
    f"{NAMESPACE}/lockstep", Header, qos.LOCKSTEP, lockstep.LockstepPermit,
    "lockstep participants",
    "clock: lockstep only: frame_id = participant, stamp = simulation time the clock may reach",
)
DIAGNOSTICS = TopicSpec(
    "/diagnostics", DiagnosticArray, qos.DIAGNOSTICS, None, "all nodes",
    "loop timing, drive status, watchdog, once a second (diagnostic_msgs/DiagnosticArray)",
)

ALL_TOPICS: tuple[TopicSpec, ...] = (
    MOTOR_STATE, CURRENT_COMMAND, DRIVE_STATUS, DRIVE_REQUEST, JUMP_COMMAND, JUMP_PHASE,
    KNEE_STATE, JOINT_POWER, COM_VELOCITY, JUMP_REPORT, SIM_TRUTH, LOCKSTEP, DIAGNOSTICS,
)
# Simulation time (clock: lockstep): published by the driver every cycle. Not a contract topic
# of the recording (a bag's stamps carry the same time).
CLOCK = TopicSpec(
    "/clock", Clock, qos.CLOCK, None, "driver_node (lockstep)",
    "simulation time, one message per control period (rosgraph_msgs/Clock)",
)
BY_NAME: dict[str, TopicSpec] = {t.name: t for t in ALL_TOPICS}
# The 1 kHz streams whose writers and participants' readers are transient-local on the lockstep
# clock (qos.late_joining; stream_qos).
LOCKSTEP_STREAMS = (MOTOR_STATE.name, CURRENT_COMMAND.name, SIM_TRUTH.name)


def stream_qos(spec: TopicSpec, lockstep: bool) -> QoSProfile:
    """The QoS a node uses for spec on its clock: the contract's, made transient-local on the
    lockstep clock for the 1 kHz streams."""
    return qos.late_joining(spec.qos) if lockstep and spec.name in LOCKSTEP_STREAMS else spec.qos


def spec(name: str) -> TopicSpec:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"{name!r} is not a contract topic; known: {', '.join(BY_NAME)}") from None
