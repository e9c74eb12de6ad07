"""Recompute a recorded jump from the raw motor state with the model (evrr_model.md §6).

The bag's own /evrr/knee_state etc. are not trusted: q2, omega_J, tau_J, P_J and the CoM
velocity are computed again from /evrr/motor_state (motor angle, speed, Iq actual) with the
knee the bag was recorded with (the monitor stores its model.* parameters in the bag's
custom_data 'evrr.model_parameters'; a params file overrides them; the presets otherwise), and
the jump report is rebuilt from those samples and /evrr/jump_phase. The recorded knee state and
report, when present, are compared with the recomputation. The jump height is given three ways
(evrr_control.monitor.heights): predicted from the take-off state, and measured from the
simulated ground truth when the bag has /evrr/sim_truth.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from evrr_msgs_py.drive import ContractError, CurrentCommand, MotorState
from evrr_msgs_py.jump import JumpPhase, JumpReport, PhaseTransition
from evrr_msgs_py.knee import KneeState
from evrr_msgs_py.params import ParameterConfigError
from evrr_msgs_py.params_file import load_params_file
from evrr_msgs_py.sim import SimTruth

from evrr_msgs_py import topics

from ..model.motor import rad_s_to_rpm
from ..monitor.formulas import DEFAULT_MIN_RATIO, KneeMonitorModel, KneeSample
from ..monitor.heights import LABELS, Heights, measure_heights
from ..monitor.report import JumpReportBuilder, PhaseInterval, Takeoff
from ..platform_params import MODEL_PARAM_SPECS, PREFIX, Platform, build_platform
from .bag_reader import Bag

MODEL_PARAMS_KEY = "evrr.model_parameters"
CLOCK_KEY = "evrr.clock"  # realtime | lockstep (the monitor writes it)
CLOCK_TEXT = {"lockstep": "lockstep (simulation time, deterministic)",
              "realtime": "realtime (the machine's clock)"}
REQUIRED_TOPICS = (topics.MOTOR_STATE, topics.JUMP_PHASE, topics.CURRENT_COMMAND)
_MODEL_SPECS = {s.name: s for s in MODEL_PARAM_SPECS}


@dataclass
class SampleStats:
    count: int = 0
    duration_s: float = math.nan
    median_period_s: float = math.nan
    max_gap_periods: float = math.nan  # largest stamp step in median periods
    non_monotonic: int = 0


@dataclass
class KneeStateCheck:
    matched: int = 0
    max_abs_tau_diff_nm: float = math.nan
    max_abs_q2_diff_rad: float = math.nan


@dataclass
class JumpAnalysis:
    bag_path: Path
    model_source: str
    model: KneeMonitorModel
    platform: Platform
    series: dict[str, np.ndarray]  # stamp_ns and the KneeSample fields, whole recording
    command_stamps_ns: np.ndarray
    command_iq: np.ndarray
    transitions: list[PhaseTransition]
    intervals: list[PhaseInterval]
    report: JumpReport
    takeoff: Takeoff | None
    jumps: int
    missing_topics: list[str]
    problems: list[str]
    stats: SampleStats
    recorded_report: JumpReport | None = None
    knee_check: KneeStateCheck = field(default_factory=KneeStateCheck)
    clock: str = ""  # the run's clock as the recorder wrote it (evrr.clock): '' = not said
    predicted: Heights = field(default_factory=Heights)  # from the take-off state (encoder)
    truth: dict[str, np.ndarray] | None = None  # /evrr/sim_truth: stamp_ns and its fields
    measured: Heights | None = None  # the apexes in the truth (None: no /evrr/sim_truth)

    @property
    def complete(self) -> bool:
        return self.report.complete and not self.missing_topics

    @property
    def t0_ns(self) -> int:
        burst = [t.stamp_ns for t in self.transitions if t.phase == JumpPhase.BURST]
        if burst:
            return burst[-1]
        stamps = self.series["stamp_ns"]
        return int(stamps[0]) if stamps.size else 0


# --------------------------------------------------------------------------- the model
def model_values_from_files(paths: Sequence[Path]) -> dict[str, Any]:
    """'model.*' parameters of ROS params files (any section), checked against the table."""
    values: dict[str, Any] = {}
    for path in paths:
        for section, params in load_params_file(Path(path)).items():
            for key, value in params.items():
                if not str(key).startswith(PREFIX + "."):
                    continue
                spec = _MODEL_SPECS.get(key)
                if spec is None:
                    raise ParameterConfigError(
                        f"params file {path}: unknown model parameter '{key}' in '{section}'")
                spec.check_value(value, f"params file {path}")
                values[key] = float(value) if isinstance(spec.default, float) else value
    return values


def platform_for(bag: Bag, overrides: Mapping[str, Any] | None = None,
                 override_source: str = "") -> tuple[Platform, str]:
    """The knee to recompute with: presets <- the bag's recorded model <- overrides."""
    values = {s.name: s.default for s in MODEL_PARAM_SPECS}
    source = "model presets"
    text = bag.raw.custom_data.get(MODEL_PARAMS_KEY)
    if text:
        try:
            recorded = json.loads(text)
            values.update({k: v for k, v in recorded.items() if k in _MODEL_SPECS})
            source = "the bag's recorded model parameters"
        except (json.JSONDecodeError, AttributeError):
            bag.problems.append(f"custom_data {MODEL_PARAMS_KEY} unreadable: using presets")
    if overrides:
        values.update(overrides)
        source = override_source or "given parameters"
    return build_platform(values), source


# --------------------------------------------------------------------------- recompute
def _source_problems(bag: Bag, back: int) -> list[str]:
    """Signs of two publishers on the driver's stream: `back` motor-state stamps that do not
    advance in the order recorded (one driver's never go back; see _motor_states), or the
    monitor's own diagnostics having counted more than one publisher while it recorded."""
    out = []
    if back:
        out.append(f"two sources on {topics.MOTOR_STATE.name}? {back} stamp(s) do not "
                   "advance in recording order (a second driver or a replay on the domain)")
    most = 0
    for _, msg in bag.get(topics.DIAGNOSTICS.name):
        for status in getattr(msg, "status", []):
            for kv in status.values:
                if kv.key == "motor_state_publishers" and kv.value.isdigit():
                    most = max(most, int(kv.value))
    if most > 1:
        out.append(f"two sources on {topics.MOTOR_STATE.name}: the monitor counted {most} "
                   "publishers while recording")
    return out


def _motor_states(bag: Bag) -> tuple[list[MotorState], int, int]:
    """(the motor states sorted by stamp, how many do not fit the contract, how many stamps
    do not advance in the order recorded)."""
    states, bad = [], 0
    for _, msg in bag.get(topics.MOTOR_STATE.name):
        try:
            states.append(MotorState.from_msg(msg))
        except (ContractError, AttributeError, TypeError, ValueError):
            bad += 1
    back = sum(1 for a, b in itertools.pairwise(states) if b.stamp_ns <= a.stamp_ns)
    states.sort(key=lambda s: s.stamp_ns)
    return states, bad, back


def _transitions(bag: Bag) -> tuple[list[PhaseTransition], int]:
    out, bad = [], 0
    for _, msg in bag.get(topics.JUMP_PHASE.name):
        try:
            out.append(PhaseTransition.from_msg(msg))
        except (ContractError, AttributeError, TypeError, ValueError):
            bad += 1
    out.sort(key=lambda t: t.stamp_ns)
    return out, bad


def _sample_stats(stamps: np.ndarray) -> SampleStats:
    st = SampleStats(count=int(stamps.size))
    if stamps.size >= 2:
        d = np.diff(stamps).astype(float) * 1e-9
        st.duration_s = float((stamps[-1] - stamps[0]) * 1e-9)
        st.non_monotonic = int(np.sum(d <= 0))
        positive = d[d > 0]
        if positive.size:
            st.median_period_s = float(np.median(positive))
            st.max_gap_periods = float(np.max(positive) / st.median_period_s)
    return st


def _recorded_report(bag: Bag) -> JumpReport | None:
    msgs = bag.get(topics.JUMP_REPORT.name)
    if not msgs:
        return None
    try:
        return JumpReport.from_msg(msgs[-1][1])
    except (ContractError, AttributeError, TypeError, ValueError):
        return None


def _knee_check(bag: Bag, series: dict[str, np.ndarray]) -> KneeStateCheck:
    check = KneeStateCheck()
    index = {int(s): i for i, s in enumerate(series["stamp_ns"])}
    dtau, dq = [], []
    for _, msg in bag.get(topics.KNEE_STATE.name):
        try:
            ks = KneeState.from_msg(msg)
        except (ContractError, AttributeError, TypeError, ValueError):
            continue
        i = index.get(ks.stamp_ns)
        if i is None:
            continue
        dtau.append(abs(ks.tau_j - series["tau_j"][i]))
        dq.append(abs(ks.q2 - series["q2"][i]))
    if dtau:
        check.matched = len(dtau)
        check.max_abs_tau_diff_nm = float(max(dtau))
        check.max_abs_q2_diff_rad = float(max(dq))
    return check


def _sim_truth(bag: Bag) -> tuple[dict[str, np.ndarray] | None, int]:
    """/evrr/sim_truth as arrays sorted by stamp (None: none in the bag), and how many
    messages do not fit the contract."""
    rows, bad = [], 0
    for _, msg in bag.get(topics.SIM_TRUTH.name):
        try:
            rows.append(SimTruth.from_msg(msg))
        except (ContractError, AttributeError, TypeError, ValueError):
            bad += 1
    if not rows:
        return None, bad
    rows.sort(key=lambda t: t.stamp_ns)
    out = {"stamp_ns": np.array([t.stamp_ns for t in rows], dtype=np.int64),
           "in_contact": np.array([t.in_contact for t in rows], dtype=bool)}
    for name in ("q2", "q2_dot", "com_height", "com_velocity", "hip_height", "ground_force"):
        out[name] = np.array([getattr(t, name) for t in rows], dtype=float)
    return out, bad


def _measured(truth: dict[str, np.ndarray] | None, platform: Platform,
              transitions: list[PhaseTransition]) -> Heights | None:
    """The apexes of the last jump in the truth: from its burst to the next done/fault."""
    if truth is None:
        return None
    bursts = [i for i, t in enumerate(transitions) if t.phase == JumpPhase.BURST]
    start = transitions[bursts[-1]].stamp_ns if bursts else None
    later = transitions[bursts[-1] + 1:] if bursts else []
    end = next((t.stamp_ns for t in later if t.phase in (JumpPhase.DONE, JumpPhase.FAULT)),
               None)
    return measure_heights(platform.leg, truth["stamp_ns"], truth["q2"], truth["com_height"],
                           truth["hip_height"], truth["in_contact"], start, end)


def analyse(bag: Bag, platform: Platform, model_source: str = "",
            min_ratio: float = DEFAULT_MIN_RATIO) -> JumpAnalysis:
    model = KneeMonitorModel(platform.transmission, platform.leg, platform.kt,
                             platform.plant_params.g, min_ratio)
    problems = list(bag.problems)
    missing = [t.name for t in REQUIRED_TOPICS if not bag.get(t.name)]
    states, bad_states, back = _motor_states(bag)
    if bad_states:
        problems.append(f"{bad_states} motor_state message(s) do not fit the contract")
    problems += _source_problems(bag, back)
    transitions, bad_tr = _transitions(bag)
    if bad_tr:
        problems.append(f"{bad_tr} jump_phase message(s) do not fit the contract")

    stamps = np.array([s.stamp_ns for s in states], dtype=np.int64)
    series = model.series([s.motor_angle for s in states], [s.motor_speed for s in states],
                          [s.iq_actual for s in states])
    series["stamp_ns"] = stamps

    commands = []
    for _, msg in bag.get(topics.CURRENT_COMMAND.name):
        try:
            commands.append(CurrentCommand.from_msg(msg))
        except (ContractError, AttributeError, TypeError, ValueError):
            continue
    commands.sort(key=lambda c: c.answers_stamp_ns)

    builder = JumpReportBuilder(model, max_samples=max(10, len(states) + 10))
    # Samples and transitions merged by stamp: a transition out of done/fault resets the
    # builder, so the report is of the last jump in the bag.
    events: list[tuple[int, int, Any]] = [(t.stamp_ns, 0, t) for t in transitions]
    events += [(int(stamps[i]), 1, i) for i in range(stamps.size)]
    events.sort(key=lambda e: (e[0], e[1]))
    fields = ("q2", "omega_j", "tau_j", "power", "com_velocity", "motor_speed", "motor_torque",
              "iq", "ratio")
    for stamp, kind, item in events:
        if kind == 0:
            builder.add_transition(item)
        else:
            builder.add_sample(KneeSample(stamp, *(float(series[f][item]) for f in fields)))
    report = builder.build()
    truth, bad_truth = _sim_truth(bag)
    if bad_truth:
        problems.append(f"{bad_truth} sim_truth message(s) do not fit the contract")
    if missing:
        report.complete = False
        note = "missing topic(s): " + ", ".join(missing)
        report.missing = "; ".join(x for x in (note, report.missing) if x)
    last = int(stamps[-1]) if stamps.size else None
    return JumpAnalysis(
        bag_path=bag.path, model_source=model_source, model=model, platform=platform,
        series=series,
        command_stamps_ns=np.array([c.answers_stamp_ns for c in commands], dtype=np.int64),
        command_iq=np.array([c.iq_command for c in commands], dtype=float),
        transitions=transitions, intervals=builder.phase_intervals(last),
        report=report, takeoff=builder.takeoff(),
        jumps=sum(1 for t in transitions if t.phase == JumpPhase.BURST),
        missing_topics=missing, problems=problems, stats=_sample_stats(stamps),
        recorded_report=_recorded_report(bag), knee_check=_knee_check(bag, series),
        clock=bag.raw.custom_data.get(CLOCK_KEY, ""),
        predicted=builder.heights(), truth=truth,
        measured=_measured(truth, platform, transitions),
    )


# --------------------------------------------------------------------------- output
def _fmt(value: float, scale: float = 1.0, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(value) else f"{value * scale:.{digits}g}"


def format_analysis(a: JumpAnalysis) -> str:
    r = a.report
    deg = 180.0 / math.pi
    lines = [f"EVRR-K jump analysis of {a.bag_path}", f"  model: {a.model_source}",
             f"  clock: {CLOCK_TEXT.get(a.clock, a.clock or 'not recorded (an older bag)')}"]
    st = a.stats
    lines.append(f"  motor_state samples: {st.count} over {_fmt(st.duration_s)} s, median period "
                 f"{_fmt(st.median_period_s, 1e3)} ms, largest gap {_fmt(st.max_gap_periods, 1, 3)}"
                 f" periods")
    lines.append(f"  phase transitions: {len(a.transitions)}; jumps (bursts): {a.jumps}"
                 + ("; report of the last" if a.jumps > 1 else ""))
    rows = [
        ("peak joint torque", _fmt(r.peak_joint_torque_nm), "N m"),
        ("peak joint speed", _fmt(r.peak_joint_speed_rad_s), "rad/s"),
        ("peak joint power", _fmt(r.peak_joint_power_w), "W"),
        ("max motor speed", _fmt(r.max_motor_speed_rpm), "rpm"),
        ("take-off angle", _fmt(r.takeoff_angle_rad),
         f"rad ({_fmt(r.takeoff_angle_rad, deg)} deg)"),
        ("take-off time (from burst)", _fmt(r.takeoff_time_s), "s"),
        ("take-off CoM velocity", _fmt(r.takeoff_com_velocity_m_s), "m/s"),
        ("estimated jump height H", _fmt(r.estimated_height_m), "m"),
    ]
    lines += [f"  {name:<28} {value:>14} {unit}" for name, value, unit in rows]
    for phase, dur in r.phase_durations_s.items():
        lines.append(f"  time in {phase:<20} {dur:>14.4f} s")
    lines += format_heights(a)
    if a.knee_check.matched:
        lines.append(f"  recorded knee_state vs recomputed: {a.knee_check.matched} samples, max "
                     f"|d tau_J| = {a.knee_check.max_abs_tau_diff_nm:.3g} N m, max |d q2| = "
                     f"{a.knee_check.max_abs_q2_diff_rad:.3g} rad")
    if a.recorded_report is not None:
        rec = a.recorded_report
        lines.append(f"  monitor's recorded report: {'complete' if rec.complete else 'partial'}"
                     f", H = {_fmt(rec.estimated_height_m)} m, torso rise "
                     f"{_fmt(rec.predicted_torso_rise_m)} m, foot clearance "
                     f"{_fmt(rec.predicted_foot_clearance_m)} m (predicted), peak tau_J = "
                     f"{_fmt(rec.peak_joint_torque_nm)} N m")
    for p in a.problems:
        lines.append(f"  note: {p}")
    lines.append("  report: complete" if a.complete else f"  PARTIAL report: {r.missing}")
    return "\n".join(lines)


def format_heights(a: JumpAnalysis) -> list[str]:
    """The jump height three ways, predicted beside measured (evrr_model.md §10)."""
    m = a.measured
    lines = [f"  jump height, three ways {'':<40} {'predicted':>10} {'measured':>10}"]
    for key, label in LABELS.items():
        measured = _fmt(getattr(m, key)) if m is not None else "n/a"
        lines.append(f"  {label:<64} {_fmt(getattr(a.predicted, key)):>10} {measured:>10} m")
    lines.append("    predicted: from the take-off state (the CoM ballistic, the leg's pose from "
                 "the encoder)")
    lines.append("    measured: " + ("the apexes in /evrr/sim_truth (the simulation's ground "
                                     "truth)" if m is not None else
                                     "n/a, no /evrr/sim_truth in the bag (a real run measures "
                                     "its apexes outside this stack)"))
    return lines


def _heights_dict(h: Heights | None) -> dict[str, float | None] | None:
    if h is None:
        return None
    return {k: (v if math.isfinite(v) else None) for k, v in
            (("height_m", h.height_m), ("torso_rise_m", h.torso_rise_m),
             ("foot_clearance_m", h.foot_clearance_m))}


def analysis_json(a: JumpAnalysis) -> dict[str, Any]:
    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    r = a.report
    return {
        "bag": str(a.bag_path),
        "model_source": a.model_source,
        "clock": a.clock or None,
        "complete": a.complete,
        "missing": r.missing,
        "missing_topics": a.missing_topics,
        "problems": a.problems,
        "report": {k: clean(v) for k, v in r.numeric_items()},
        "phase_durations_s": r.phase_durations_s,
        "heights": {"predicted": _heights_dict(a.predicted), "measured": _heights_dict(a.measured),
                    "measured_from": topics.SIM_TRUTH.name if a.measured is not None else None},
        "jumps": a.jumps,
        "samples": {k: clean(v) for k, v in vars(a.stats).items()},
        "knee_state_check": {k: clean(v) for k, v in vars(a.knee_check).items()},
        "max_motor_speed_rad_s": clean(float(r.max_motor_speed_rpm) / float(rad_s_to_rpm(1.0)))
        if math.isfinite(r.max_motor_speed_rpm) else None,
    }
