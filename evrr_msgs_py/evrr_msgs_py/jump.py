"""Controller and monitor outputs about the jump: phase, operator command, report."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from std_msgs.msg import String

from .drive import ContractError


class JumpPhase(enum.StrEnum):
    IDLE = "idle"
    POSITIONING = "positioning"
    READY = "ready"  # positioned and settled, waiting for the start command
    BURST = "burst"
    FLIGHT = "flight"
    LANDING = "landing"
    DONE = "done"
    FAULT = "fault"


PHASE_STATUS_NAME = "evrr/jump_phase"


@dataclass(slots=True)
class PhaseTransition:
    """/evrr/jump_phase, diagnostic_msgs/DiagnosticStatus, latched (depth 10).

    message: the new phase; values: previous phase, reason, stamp_ns (the motor-state stamp at
    which it happened), q2 [rad] at the transition. level ERROR for the fault phase.
    """

    phase: JumpPhase
    previous: JumpPhase
    reason: str
    stamp_ns: int
    q2: float = math.nan

    def to_msg(self) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=DiagnosticStatus.ERROR if self.phase == JumpPhase.FAULT else DiagnosticStatus.OK,
            name=PHASE_STATUS_NAME,
            message=self.phase.value,
            hardware_id="jump_controller",
            values=[
                KeyValue(key="previous", value=self.previous.value),
                KeyValue(key="reason", value=self.reason),
                KeyValue(key="stamp_ns", value=str(self.stamp_ns)),
                KeyValue(key="q2_rad", value=repr(self.q2)),
            ],
        )

    @classmethod
    def from_msg(cls, msg: DiagnosticStatus) -> PhaseTransition:
        values = {kv.key: kv.value for kv in msg.values}
        try:
            return cls(
                phase=JumpPhase(msg.message),
                previous=JumpPhase(values["previous"]),
                reason=values.get("reason", ""),
                stamp_ns=int(values["stamp_ns"]),
                q2=float(values.get("q2_rad", "nan")),
            )
        except (KeyError, ValueError) as exc:
            raise ContractError(f"jump phase message malformed: {exc}") from exc


class JumpCommandKind(enum.StrEnum):
    POSITION = "position"  # enable the drive's current and move to the initial angle
    START = "start"  # fire the burst (only when READY)
    ABORT = "abort"  # safe stop from any phase
    RESET = "reset"  # back to IDLE after DONE or FAULT


@dataclass(slots=True)
class JumpCommand:
    """/evrr/jump_command, std_msgs/String: operator command to the jump controller."""

    kind: JumpCommandKind

    def to_msg(self) -> String:
        return String(data=self.kind.value)

    @classmethod
    def from_msg(cls, msg: String) -> JumpCommand:
        try:
            return cls(JumpCommandKind(msg.data.strip().lower()))
        except ValueError as exc:
            allowed = ", ".join(k.value for k in JumpCommandKind)
            raise ContractError(f"unknown jump command {msg.data!r}; allowed: {allowed}") from exc


REPORT_STATUS_NAME = "evrr/jump_report"


@dataclass(slots=True)
class JumpReport:
    """/evrr/jump_report, diagnostic_msgs/DiagnosticStatus, latched; one per jump.

    Every numeric field is a value keyed by its name (units in the name); phase durations
    are keyed 'phase_s.<phase>'. complete=False with 'missing' naming what was not seen;
    'clock' says whether the run was on real time or the lockstep simulation clock.

    Jump height three ways (evrr_model.md §10), all *predicted* by the monitor from the
    encoder (the CoM ballistic from its take-off state, the leg's pose in flight from q2):
    estimated_height_m is (a), the paper's H, the CoM apex above its straight-leg height;
    predicted_torso_rise_m is (b), the torso's apex above its crouched start (the burst);
    predicted_foot_clearance_m is (c), the foot's apex above the ground. Measured apexes come
    only from a simulation's ground truth (`analyze` of a bag with /evrr/sim_truth). A report
    without a key (an older bag) reads it as NaN.
    """

    peak_joint_torque_nm: float = math.nan
    peak_joint_speed_rad_s: float = math.nan
    peak_joint_power_w: float = math.nan
    max_motor_speed_rpm: float = math.nan
    takeoff_angle_rad: float = math.nan
    takeoff_time_s: float = math.nan
    takeoff_com_velocity_m_s: float = math.nan
    estimated_height_m: float = math.nan
    phase_durations_s: dict[str, float] = field(default_factory=dict)
    complete: bool = False
    missing: str = ""
    clock: str = ""  # the run's clock: realtime | lockstep ('' = not said)
    # Added after the fields above (positional construction keeps its meaning).
    predicted_torso_rise_m: float = math.nan
    predicted_foot_clearance_m: float = math.nan

    def numeric_items(self) -> list[tuple[str, float]]:
        return [
            (f.name, getattr(self, f.name))
            for f in fields(self)
            if f.type in ("float", float)
        ]

    def to_msg(self) -> DiagnosticStatus:
        values = [KeyValue(key=k, value=repr(float(v))) for k, v in self.numeric_items()]
        values += [KeyValue(key=f"phase_s.{p}", value=repr(d)) for p, d in self.phase_durations_s.items()]
        values += [
            KeyValue(key="complete", value=str(self.complete).lower()),
            KeyValue(key="missing", value=self.missing),
        ]
        if self.clock:
            values.append(KeyValue(key="clock", value=self.clock))
        return DiagnosticStatus(
            level=DiagnosticStatus.OK if self.complete else DiagnosticStatus.WARN,
            name=REPORT_STATUS_NAME,
            message="jump report" if self.complete else f"partial jump report: {self.missing}",
            hardware_id="monitor",
            values=values,
        )

    @classmethod
    def from_msg(cls, msg: DiagnosticStatus) -> JumpReport:
        report = cls()
        numeric = {name for name, _ in report.numeric_items()}
        for kv in msg.values:
            if kv.key in numeric:
                setattr(report, kv.key, float(kv.value))
            elif kv.key.startswith("phase_s."):
                report.phase_durations_s[kv.key.removeprefix("phase_s.")] = float(kv.value)
            elif kv.key == "complete":
                report.complete = kv.value == "true"
            elif kv.key == "missing":
                report.missing = kv.value
            elif kv.key == "clock":
                report.clock = kv.value
        return report
