"""EVRR-K topic contract: topic names, QoS, typed dataclasses over standard ROS 2 messages,
parameter tables and the ROS environment rules shared by every node."""

from .drive import (
    ContractError,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
)
from .jump import JumpCommand, JumpCommandKind, JumpPhase, JumpReport, PhaseTransition
from .knee import ComVelocity, JointPower, KneeState
from .sim import SimTruth

__all__ = [
    "ComVelocity",
    "ContractError",
    "CurrentCommand",
    "DriveRequest",
    "DriveRequestKind",
    "DriveState",
    "DriveStatus",
    "JointPower",
    "JumpCommand",
    "JumpCommandKind",
    "JumpPhase",
    "JumpReport",
    "KneeState",
    "MotorState",
    "PhaseTransition",
    "SimTruth",
]
