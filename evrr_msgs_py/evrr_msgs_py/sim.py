"""Ground truth from the simulated hardware (sim backend only), for validation and reports."""

from __future__ import annotations

from dataclasses import dataclass

from sensor_msgs.msg import JointState

from .drive import ContractError
from .stamps import ns_from_time, time_from_ns

SIM_TRUTH_FIELDS = ("q2", "q2_dot", "com_height", "com_velocity", "hip_height", "ground_force", "in_contact")


@dataclass(slots=True)
class SimTruth:
    """/evrr/sim_truth, sensor_msgs/JointState used as a stamped named-value record:
    name = SIM_TRUTH_FIELDS, position = the values. Units: q2 [rad], q2_dot [rad/s],
    com_height / hip_height [m] above the ground (the ankle's level in stance; in flight the
    ankle is hip_height - h(q2) above it, h the leg's hip-over-ankle height), com_velocity
    [m/s], ground_force [N], in_contact 1.0/0.0."""

    stamp_ns: int
    q2: float
    q2_dot: float
    com_height: float
    com_velocity: float
    hip_height: float
    ground_force: float
    in_contact: bool

    def to_msg(self) -> JointState:
        msg = JointState()
        msg.header.stamp = time_from_ns(self.stamp_ns)
        msg.header.frame_id = "sim_truth"
        msg.name = list(SIM_TRUTH_FIELDS)
        msg.position = [
            self.q2, self.q2_dot, self.com_height, self.com_velocity, self.hip_height,
            self.ground_force, 1.0 if self.in_contact else 0.0,
        ]
        return msg

    @classmethod
    def from_msg(cls, msg: JointState) -> SimTruth:
        if tuple(msg.name) != SIM_TRUTH_FIELDS or len(msg.position) != len(SIM_TRUTH_FIELDS):
            raise ContractError(f"SimTruth names must be {SIM_TRUTH_FIELDS}, got {tuple(msg.name)}")
        v = [float(x) for x in msg.position]
        return cls(ns_from_time(msg.header.stamp), v[0], v[1], v[2], v[3], v[4], v[5], v[6] > 0.5)
