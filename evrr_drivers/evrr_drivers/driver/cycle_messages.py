"""The driver cycle's messages as CDR bytes: fixed-layout templates of MotorStates,
CurrentCommand and SimTruth (CdrTemplate), and the raw publish they go out through."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from evrr_control.recording.recorder import CdrTemplate
from evrr_msgs_py.drive import MOTOR_JOINT, CurrentCommand, MotorStates
from evrr_msgs_py.sim import SimTruth

Publish = Callable[[Any], None]
_STAMP_END = 12  # CDR: 4 bytes of encapsulation, then header.stamp (sec, nanosec)


# Every message of the cycle goes out as exact CDR bytes packed in one struct call (CdrTemplate,
# a microsecond or two, where filling and publishing a message object costs ~14 us), with
# zeroed padding: a serialized message object carries whatever the middleware's buffer held
# before in its padding bytes, so two identical runs would not record identical bytes.
def _state_cdr(joints: Sequence[str] = (MOTOR_JOINT,)) -> CdrTemplate:
    """Values per axis in axis order: (angle, speed, Iq) of axis 0, then of axis 1, ..."""
    joints = tuple(joints)
    return CdrTemplate(lambda st, v: MotorStates(st, joints, tuple(v[0::3]), tuple(v[1::3]),
                                                 tuple(v[2::3])).to_msg(), 3 * len(joints))


def _command_cdr(joint: str = MOTOR_JOINT) -> CdrTemplate:
    def build(stamp_ns: int, values) -> Any:
        msg = CurrentCommand(stamp_ns, values[0]).to_msg()
        msg.header.frame_id = joint
        msg.name = [joint]
        return msg
    return CdrTemplate(build, 1)


def _truth_cdr() -> CdrTemplate:
    def build(stamp_ns: int, values) -> Any:
        msg = SimTruth(stamp_ns, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False).to_msg()
        msg.position = [float(v) for v in values]
        return msg
    return CdrTemplate(build, 7)


def raw_publish(publisher: Any) -> Publish:
    """publisher.publish for the cycle's CDR bytes without rclpy's per-call type dispatch and
    handle guard (about half of a publish that no reader matches): the loop publishes bytes
    only, and it is stopped before any publisher is destroyed (_teardown, then destroy_node)."""
    return publisher.handle.publish_raw


def _truth_values(t: SimTruth) -> tuple[float, ...]:
    return (t.q2, t.q2_dot, t.com_height, t.com_velocity, t.hip_height, t.ground_force,
            1.0 if t.in_contact else 0.0)


def _values_of_sim_truth(drive: Any) -> tuple[int, tuple[float, ...]] | None:
    """drive.sim_truth() as SimDrive.sim_truth_values() gives it: (stamp_ns, the values)."""
    t = drive.sim_truth()
    return None if t is None else (t.stamp_ns, _truth_values(t))
