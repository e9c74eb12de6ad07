"""Driver <-> controller contract: motor state, current command, drive status, drive requests.

Units: motor shaft angle in rad, motor speed in rad/s, q-axis current in A (the drive's native
quantity; torque is derived downstream with K_T so the recorded bag keeps the raw measurement).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from .stamps import ns_from_time, time_from_ns

MOTOR_JOINT = "knee_motor"


class ContractError(ValueError):
    """A ROS message does not fit the topic contract."""


def _single(values, what: str, msg_name: str) -> float:
    if len(values) != 1:
        raise ContractError(f"{msg_name}.{what} must hold exactly one value, got {len(values)}")
    return float(values[0])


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
        return cls(
            answers_stamp_ns=ns_from_time(msg.header.stamp),
            iq_command=_single(msg.effort, "effort", "CurrentCommand"),
        )

    @property
    def is_finite(self) -> bool:
        return math.isfinite(self.iq_command)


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


DRIVE_STATUS_NAME = "evrr/knee_drive"


@dataclass(slots=True)
class DriveStatus:
    """/evrr/drive_status, diagnostic_msgs/DiagnosticStatus, latched, published on every change.

    message: the CiA 402 state; values: statusword, error_code (CiA 402 0x603F, hex),
    fault (text: why the drive or the driver stopped), backend, safe_stop (true while the
    driver holds the drive in a safe stop).
    """

    state: DriveState
    statusword: int
    error_code: int = 0
    fault: str = ""
    backend: str = ""
    safe_stop: bool = False
    stamp_ns: int = 0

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
            name=DRIVE_STATUS_NAME,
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
        if msg.name != DRIVE_STATUS_NAME:
            raise ContractError(f"DriveStatus.name must be {DRIVE_STATUS_NAME!r}, got {msg.name!r}")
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
    "MOTOR_JOINT",
    "ContractError",
    "CurrentCommand",
    "DriveRequest",
    "DriveRequestKind",
    "DriveState",
    "DriveStatus",
    "MotorState",
]
