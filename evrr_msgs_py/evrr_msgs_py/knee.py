"""Monitor outputs: the knee joint state, CoM velocity and joint power (evrr_model.md §6)."""

from __future__ import annotations

from dataclasses import dataclass

from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from .drive import ContractError, _single
from .stamps import ns_from_time, time_from_ns

KNEE_JOINT = "knee"


@dataclass(slots=True)
class KneeState:
    """/evrr/knee_state, sensor_msgs/JointState, one joint 'knee'.

    position: q2 [rad] (0 straight, negative flexed); velocity: omega_J [rad/s];
    effort: tau_J [N m]. header.stamp: the motor state's stamp it was computed from.
    """

    stamp_ns: int
    q2: float
    omega_j: float
    tau_j: float

    def to_msg(self) -> JointState:
        msg = JointState()
        msg.header.stamp = time_from_ns(self.stamp_ns)
        msg.header.frame_id = KNEE_JOINT
        msg.name = [KNEE_JOINT]
        msg.position = [self.q2]
        msg.velocity = [self.omega_j]
        msg.effort = [self.tau_j]
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> KneeState:
        return cls(
            stamp_ns=ns_from_time(msg.header.stamp),
            q2=_single(msg.position, "position", "KneeState"),
            omega_j=_single(msg.velocity, "velocity", "KneeState"),
            tau_j=_single(msg.effort, "effort", "KneeState"),
        )


@dataclass(slots=True)
class ComVelocity:
    """/evrr/com_velocity, geometry_msgs/TwistStamped: twist.linear.z = vertical CoM speed
    [m/s] = J(q2) * q2_dot during stance (frame 'world', z up)."""

    stamp_ns: int
    vertical: float

    def to_msg(self) -> TwistStamped:
        msg = TwistStamped()
        msg.header.stamp = time_from_ns(self.stamp_ns)
        msg.header.frame_id = "world"
        msg.twist.linear.z = float(self.vertical)
        return msg

    @classmethod
    def from_msg(cls, msg: TwistStamped) -> ComVelocity:
        if msg.header.frame_id not in ("world", ""):
            raise ContractError(f"ComVelocity frame must be 'world', got {msg.header.frame_id!r}")
        return cls(stamp_ns=ns_from_time(msg.header.stamp), vertical=float(msg.twist.linear.z))


@dataclass(slots=True)
class JointPower:
    """/evrr/joint_power, std_msgs/Float64: P_J = tau_J * omega_J [W] (= tau_m * omega_m)."""

    watts: float

    def to_msg(self) -> Float64:
        return Float64(data=float(self.watts))

    @classmethod
    def from_msg(cls, msg: Float64) -> JointPower:
        return cls(watts=float(msg.data))
