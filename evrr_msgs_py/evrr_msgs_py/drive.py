"""Driver <-> controller contract: motor state, current command, drive status, drive requests.

Units: motor shaft angle in rad, motor speed in rad/s, q-axis current in A (the drive's native
quantity; torque is derived downstream with K_T so the recorded bag keeps the raw measurement).

N axes (one driver, one bus): the motor state and the current command carry one joint per axis,
named '<axis>_motor' (joint_name), in the driver's axis order; MotorStates / CurrentCommands are
their N-axis forms. With the one default axis 'knee' they are exactly the one-joint messages
below. MotorState / CurrentCommand read the knee's joint from an N-joint message, so a knee
reader works unchanged beside other axes. Each axis has its own DriveStatus ('evrr/<axis>_drive').
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from .stamps import ns_from_time, time_from_ns

DEFAULT_AXIS = "knee"
_JOINT_SUFFIX = "_motor"


def joint_name(axis: str) -> str:
    """The joint an axis is published as: 'knee' -> 'knee_motor'."""
    return axis + _JOINT_SUFFIX


MOTOR_JOINT = joint_name(DEFAULT_AXIS)


class ContractError(ValueError):
    """A ROS message does not fit the topic contract."""


def _single(values, what: str, msg_name: str) -> float:
    if len(values) != 1:
        raise ContractError(f"{msg_name}.{what} must hold exactly one value, got {len(values)}")
    return float(values[0])


def _knee_index(msg: JointState, msg_name: str) -> int | None:
    """Where the knee's joint is in an N-joint message; None for a one-joint message (read as
    the knee whatever its name, as before there were axes)."""
    names = msg.name
    if len(names) <= 1:
        return None
    try:
        return list(names).index(MOTOR_JOINT)
    except ValueError:
        raise ContractError(f"{msg_name}: no joint {MOTOR_JOINT!r} among {list(names)}") from None


def _at(values, i: int, n: int, what: str, msg_name: str) -> float:
    if len(values) != n:
        raise ContractError(f"{msg_name}.{what} must hold one value per joint ({n}), got "
                            f"{len(values)}")
    return float(values[i])


@dataclass(slots=True)
class MotorState:
    """/evrr/motor_state, sensor_msgs/JointState, one joint 'knee_motor', published every cycle.

    position: motor shaft angle theta_m [rad] (encoder, homed); velocity: omega_m [rad/s];
    effort: Iq actual [A]. header.stamp: the cycle's time; a command answering this state
    copies it.
    """

    stamp_ns: int
    motor_angle: float  # rad
    motor_speed: float  # rad/s
    iq_actual: float  # A

    def to_msg(self) -> JointState:
        msg = JointState()
        msg.header.stamp = time_from_ns(self.stamp_ns)
        msg.header.frame_id = MOTOR_JOINT
        msg.name = [MOTOR_JOINT]
        msg.position = [self.motor_angle]
        msg.velocity = [self.motor_speed]
        msg.effort = [self.iq_actual]
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> MotorState:
        """The knee: the one joint, or the joint 'knee_motor' of an N-axis message."""
        i = _knee_index(msg, "MotorState")
        if i is not None:
            n = len(msg.name)
            return cls(ns_from_time(msg.header.stamp),
                       _at(msg.position, i, n, "position", "MotorState"),
                       _at(msg.velocity, i, n, "velocity", "MotorState"),
                       _at(msg.effort, i, n, "effort", "MotorState"))
        return cls(
            stamp_ns=ns_from_time(msg.header.stamp),
            motor_angle=_single(msg.position, "position", "MotorState"),
            motor_speed=_single(msg.velocity, "velocity", "MotorState"),
            iq_actual=_single(msg.effort, "effort", "MotorState"),
        )


@dataclass(slots=True)
class CurrentCommand:
    """/evrr/current_command, sensor_msgs/JointState, one joint 'knee_motor'.

    effort: Iq command [A]; header.stamp: the stamp of the MotorState it answers (the driver
    applies it at the next cycle and measures how late it came).
    """

    answers_stamp_ns: int
    iq_command: float  # A

    def to_msg(self) -> JointState:
        msg = JointState()
        msg.header.stamp = time_from_ns(self.answers_stamp_ns)
        msg.header.frame_id = MOTOR_JOINT
        msg.name = [MOTOR_JOINT]
        msg.effort = [self.iq_command]
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> CurrentCommand:
        """The knee's command: the one joint, or the joint 'knee_motor' of an N-axis one."""
        i = _knee_index(msg, "CurrentCommand")
        if i is not None:
            return cls(ns_from_time(msg.header.stamp),
                       _at(msg.effort, i, len(msg.name), "effort", "CurrentCommand"))
        return cls(
            answers_stamp_ns=ns_from_time(msg.header.stamp),
            iq_command=_single(msg.effort, "effort", "CurrentCommand"),
        )

    @property
    def is_finite(self) -> bool:
        return math.isfinite(self.iq_command)


def _joint_message(stamp_ns: int, joints: tuple[str, ...]) -> JointState:
    msg = JointState()
    msg.header.stamp = time_from_ns(stamp_ns)
    msg.header.frame_id = joints[0]  # the first axis's joint, as the one-axis message has it
    msg.name = list(joints)
    return msg


@dataclass(slots=True)
class MotorStates:
    """/evrr/motor_state of an N-axis driver: one joint per axis (joints = '<axis>_motor', in
    the driver's axis order), position / velocity / effort as MotorState's, one per joint;
    header.frame_id is the first joint. One axis 'knee': exactly MotorState's message."""

    stamp_ns: int
    joints: tuple[str, ...]
    motor_angle: tuple[float, ...]  # rad
    motor_speed: tuple[float, ...]  # rad/s
    iq_actual: tuple[float, ...]  # A

    def to_msg(self) -> JointState:
        msg = _joint_message(self.stamp_ns, self.joints)
        msg.position = list(self.motor_angle)
        msg.velocity = list(self.motor_speed)
        msg.effort = list(self.iq_actual)
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> MotorStates:
        joints = tuple(msg.name)
        n = len(joints)
        if n == 0 or len(set(joints)) != n:
            raise ContractError(f"MotorStates.name must name each joint once, got {list(joints)}")
        fields = []
        for what in ("position", "velocity", "effort"):
            values = getattr(msg, what)
            if len(values) != n:
                raise ContractError(f"MotorStates.{what} must hold one value per joint ({n}), "
                                    f"got {len(values)}")
            fields.append(tuple(float(v) for v in values))
        return cls(ns_from_time(msg.header.stamp), joints, *fields)

    def axis(self, i: int) -> MotorState:
        """Joint i as a one-axis MotorState."""
        return MotorState(self.stamp_ns, self.motor_angle[i], self.motor_speed[i],
                          self.iq_actual[i])


@dataclass(slots=True)
class CurrentCommands:
    """/evrr/current_command for N axes: effort[i] is the Iq command [A] of joint name[i];
    header.stamp: the motor state it answers. The driver takes a command that names each of
    its commanded axes once (any order), or names none and holds one effort per commanded axis
    (axis order); anything else is refused and counted. One joint: CurrentCommand's message."""

    answers_stamp_ns: int
    joints: tuple[str, ...]
    iq_command: tuple[float, ...]  # A

    def to_msg(self) -> JointState:
        msg = _joint_message(self.answers_stamp_ns, self.joints)
        msg.effort = list(self.iq_command)
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> CurrentCommands:
        """As sent (the names may be empty: positional); which axes it may name is the
        driver's to judge."""
        joints, efforts = tuple(msg.name), tuple(float(v) for v in msg.effort)
        if joints and len(joints) != len(efforts):
            raise ContractError(f"CurrentCommands: {len(joints)} names but {len(efforts)} "
                                "efforts")
        return cls(ns_from_time(msg.header.stamp), joints, efforts)


class DriveState(enum.StrEnum):
    """CiA 402 power states (statusword decoded), plus DISCONNECTED for a silent drive."""

    NOT_READY_TO_SWITCH_ON = "NOT_READY_TO_SWITCH_ON"
    SWITCH_ON_DISABLED = "SWITCH_ON_DISABLED"
    READY_TO_SWITCH_ON = "READY_TO_SWITCH_ON"
    SWITCHED_ON = "SWITCHED_ON"
    OPERATION_ENABLED = "OPERATION_ENABLED"
    QUICK_STOP_ACTIVE = "QUICK_STOP_ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT_REACTION_ACTIVE"
    FAULT = "FAULT"
    DISCONNECTED = "DISCONNECTED"


_STATUS_PREFIX, _STATUS_SUFFIX = "evrr/", "_drive"


def drive_status_name(axis: str) -> str:
    """The DiagnosticStatus name of an axis's drive: 'knee' -> 'evrr/knee_drive'."""
    return _STATUS_PREFIX + axis + _STATUS_SUFFIX


DRIVE_STATUS_NAME = drive_status_name(DEFAULT_AXIS)


@dataclass(slots=True)
class DriveStatus:
    """/evrr/drive_status, diagnostic_msgs/DiagnosticStatus, latched, published on every change.

    name: 'evrr/<axis>_drive' (one status per axis, each published when it changes; the knee's
    is 'evrr/knee_drive'); message: the CiA 402 state; values: statusword, error_code (CiA 402
    0x603F, hex), fault (text: why the drive or the driver stopped), backend, safe_stop (true
    while the driver holds the drive, and so every axis, in a safe stop). A reader of one axis
    keeps the statuses whose `axis` is its own.
    """

    state: DriveState
    statusword: int
    error_code: int = 0
    fault: str = ""
    backend: str = ""
    safe_stop: bool = False
    stamp_ns: int = 0
    axis: str = DEFAULT_AXIS

    @property
    def level(self) -> bytes:
        if self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE) or self.safe_stop:
            return DiagnosticStatus.ERROR
        if self.state != DriveState.OPERATION_ENABLED:
            return DiagnosticStatus.WARN
        return DiagnosticStatus.OK

    def to_msg(self) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=self.level,
            name=drive_status_name(self.axis),
            message=self.state.value,
            hardware_id=self.backend,
            values=[
                KeyValue(key="statusword", value=f"0x{self.statusword:04X}"),
                KeyValue(key="error_code", value=f"0x{self.error_code:04X}"),
                KeyValue(key="fault", value=self.fault),
                KeyValue(key="safe_stop", value=str(self.safe_stop).lower()),
                KeyValue(key="stamp_ns", value=str(self.stamp_ns)),
            ],
        )

    @classmethod
    def from_msg(cls, msg: DiagnosticStatus) -> DriveStatus:
        name = msg.name
        axis = name[len(_STATUS_PREFIX):-len(_STATUS_SUFFIX)]
        if not (name.startswith(_STATUS_PREFIX) and name.endswith(_STATUS_SUFFIX) and axis):
            raise ContractError(f"DriveStatus.name must be 'evrr/<axis>_drive' (the knee's "
                                f"{DRIVE_STATUS_NAME!r}), got {name!r}")
        values = {kv.key: kv.value for kv in msg.values}
        try:
            return cls(
                state=DriveState(msg.message),
                statusword=int(values["statusword"], 16),
                error_code=int(values.get("error_code", "0x0"), 16),
                fault=values.get("fault", ""),
                backend=msg.hardware_id,
                safe_stop=values.get("safe_stop", "false") == "true",
                stamp_ns=int(values.get("stamp_ns", "0")),
                axis=axis,
            )
        except (KeyError, ValueError) as exc:
            raise ContractError(f"DriveStatus message malformed: {exc}") from exc


class DriveRequestKind(enum.StrEnum):
    ENABLE = "enable"  # shutdown -> switch on -> enable operation (with zero current)
    DISABLE = "disable"  # zero current, then disable voltage
    QUICK_STOP = "quick_stop"
    FAULT_RESET = "fault_reset"


@dataclass(slots=True)
class DriveRequest:
    """/evrr/drive_request, std_msgs/String: an explicit power-state request to the driver."""

    kind: DriveRequestKind

    def to_msg(self) -> String:
        return String(data=self.kind.value)

    @classmethod
    def from_msg(cls, msg: String) -> DriveRequest:
        try:
            return cls(DriveRequestKind(msg.data.strip().lower()))
        except ValueError as exc:
            allowed = ", ".join(k.value for k in DriveRequestKind)
            raise ContractError(f"unknown drive request {msg.data!r}; allowed: {allowed}") from exc


__all__ = [
    "DEFAULT_AXIS",
    "DRIVE_STATUS_NAME",
    "MOTOR_JOINT",
    "ContractError",
    "CurrentCommand",
    "CurrentCommands",
    "DriveRequest",
    "DriveRequestKind",
    "DriveState",
    "DriveStatus",
    "MotorState",
    "MotorStates",
    "drive_status_name",
    "joint_name",
]
