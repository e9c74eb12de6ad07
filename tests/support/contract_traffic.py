"""Numbered sample traffic for every contract topic, shared by the publisher and subscriber
test programs (contract_pub, contract_sub).

Sample number n of a topic is a contract value that carries n (in its stamp or a numeric field;
the two request topics carry only an enum, so they cycle through it). The receiver compares the
i-th message it got with sample i: equal for every i and as many as were sent means no loss,
no duplicate and no reordering.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from evrr_msgs_py.lockstep import LockstepPermit
from evrr_msgs_py.stamps import ns_from_time, time_from_ns
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from evrr_msgs_py import (
    ComVelocity,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    JointPower,
    JumpCommand,
    JumpCommandKind,
    JumpPhase,
    JumpReport,
    KneeState,
    MotorState,
    PhaseTransition,
    SimTruth,
    topics,
)

_PHASES = list(JumpPhase)
_STATES = list(DriveState)
_DRIVE_REQUESTS = list(DriveRequestKind)
_JUMP_COMMANDS = list(JumpCommandKind)


def sample_value(spec: topics.TopicSpec, n: int) -> Any:
    """Sample n of the topic: a contract value (or, for /diagnostics, a comparable tuple)."""
    t = n * 1_000_000  # a 1 kHz stamp [ns]
    x = n * 1e-3
    contract = spec.contract
    if contract is MotorState:
        return MotorState(t, x, -x, 0.5 * x)
    if contract is CurrentCommand:
        return CurrentCommand(t, x)
    if contract is DriveStatus:
        return DriveStatus(_STATES[n % len(_STATES)], n & 0xFFFF, stamp_ns=t, backend="test")
    if contract is DriveRequest:
        return DriveRequest(_DRIVE_REQUESTS[n % len(_DRIVE_REQUESTS)])
    if contract is JumpCommand:
        return JumpCommand(_JUMP_COMMANDS[n % len(_JUMP_COMMANDS)])
    if contract is PhaseTransition:
        return PhaseTransition(_PHASES[n % len(_PHASES)], _PHASES[(n + 1) % len(_PHASES)],
                               f"sample {n}", t, x)
    if contract is KneeState:
        return KneeState(t, -x, x, 2 * x)
    if contract is ComVelocity:
        return ComVelocity(t, x)
    if contract is JointPower:
        return JointPower(float(n))
    if contract is JumpReport:
        return JumpReport(float(n), x, x, x, x, x, x, x, {"burst": x}, True, "", "lockstep", x,
                          x)
    if contract is SimTruth:
        return SimTruth(t, x, x, x, x, x, x, n % 2 == 0)
    if contract is LockstepPermit:
        return LockstepPermit(f"participant_{n % 3}", t)
    if spec is topics.DIAGNOSTICS:
        return (t, f"sample {n}")
    raise KeyError(f"no samples for topic {spec.name}")


def sample_msg(spec: topics.TopicSpec, n: int) -> Any:
    value = sample_value(spec, n)
    if spec is topics.DIAGNOSTICS:
        msg = DiagnosticArray(status=[DiagnosticStatus(name="evrr/test", message=value[1])])
        msg.header.stamp = time_from_ns(value[0])
        return msg
    return value.to_msg()


def decode(spec: topics.TopicSpec, msg: Any) -> Any:
    """What the receiver compares with sample_value (through the contract's from_msg)."""
    if spec is topics.DIAGNOSTICS:
        return (ns_from_time(msg.header.stamp), msg.status[0].message)
    return spec.contract.from_msg(msg)


def lossless_qos(spec: topics.TopicSpec) -> QoSProfile:
    """The topic's contract QoS made lossless: reliable, keep all (durability kept)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL, depth=spec.qos.depth,
        reliability=ReliabilityPolicy.RELIABLE, durability=spec.qos.durability,
    )


def qos_for(spec: topics.TopicSpec, mode: str) -> QoSProfile:
    if mode == "contract":
        return spec.qos
    if mode == "lossless":
        return lossless_qos(spec)
    raise ValueError(f"qos mode {mode!r} unknown; allowed: contract, lossless")


def topic_list(text: str) -> list[topics.TopicSpec]:
    """'all' or comma-separated topic names -> specs."""
    if text == "all":
        return list(topics.ALL_TOPICS)
    return [topics.spec(name) for name in text.split(",")]
