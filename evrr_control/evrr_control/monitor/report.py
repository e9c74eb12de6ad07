"""The jump report, accumulated from the sample stream and the phase transitions (ROS-free).

Used live by the monitor node and offline by the analysis. Samples and transitions come on
different topics, so nothing here relies on arrival order: every quantity is placed by its
stamp (a transition's stamp is the motor-state stamp at which the controller switched).

Windows and definitions:
- the burst window runs from the (last) burst transition to the transition that ends it
  (flight = take-off, or a fault), both stamps included;
- peak joint torque and speed are the largest |tau_J|, |omega_J| in the burst window, peak
  joint power the largest P_J (positive = the motor driving the extension), max motor rpm the
  largest |omega_m|;
- take-off is the controller's flight transition; its sample is the last one stamped at or
  before it; take-off time is counted from the start of the burst;
- the jump height three ways (monitor.heights), predicted from that sample: (a) H, (b) the
  torso's rise from its height at the burst's first sample, (c) the foot's clearance;
- without any phase transition (a bag lacking /evrr/jump_phase) the whole record is the
  window and take-off is estimated from the kinematics: after the CoM-velocity peak, the first
  sample where the CoM decelerates at g or more (ground reaction force reaches zero);
- time in each phase: from entering it to the next transition (or the last sample); the
  terminal phases done/fault get none.
A report lists in `missing` everything that kept it from being complete.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from evrr_msgs_py.jump import JumpPhase, JumpReport, PhaseTransition

from .formulas import KneeMonitorModel, KneeSample, rpm
from .heights import Heights, predict_heights

TERMINAL_PHASES = frozenset({JumpPhase.DONE, JumpPhase.FAULT})
NS = 1e-9
_FIELDS = ("q2", "omega_j", "tau_j", "power", "com_velocity", "motor_speed")


@dataclass(frozen=True)
class Takeoff:
    stamp_ns: int
    q2: float
    com_velocity: float
    source: str  # "controller" (flight transition) or "kinematic estimate"


@dataclass(frozen=True)
class PhaseInterval:
    phase: JumpPhase
    start_ns: int
    end_ns: int | None  # None: still in it at the end of the data
    reason: str


def estimate_takeoff_index(t_s: np.ndarray, com_velocity: np.ndarray, g: float,
                           smooth: int = 5) -> int | None:
    """Index of the kinematic take-off estimate, or None when the CoM never rises.

    The CoM velocity is smoothed (moving average over `smooth` samples) before differencing
    so that encoder quantisation does not trigger the a <= -g test early.
    """
    if len(com_velocity) < 3:
        return None
    v = np.asarray(com_velocity, dtype=float)
    if smooth > 1 and len(v) >= smooth:
        kernel = np.ones(smooth) / smooth
        v = np.convolve(v, kernel, mode="same")
    i_peak = int(np.argmax(v))
    if not v[i_peak] > 0.0:
        return None
    accel = np.gradient(v, np.asarray(t_s, dtype=float))
    after = np.nonzero(accel[i_peak:] <= -g)[0]
    return i_peak + int(after[0]) if after.size else i_peak


def _order_ties(trs: list[PhaseTransition]) -> None:
    """Transitions sharing a stamp (two switches on one motor state) in chain order:
    one whose 'previous' is the other's phase comes after it."""
    for _ in range(len(trs)):
        swapped = False
        for i in range(len(trs) - 1):
            a, b = trs[i], trs[i + 1]
            if a.stamp_ns == b.stamp_ns and a.previous == b.phase and b.previous != a.phase:
                trs[i], trs[i + 1] = b, a
                swapped = True
        if not swapped:
            return


class JumpReportBuilder:
    """Collects one jump's samples and transitions; build() returns the (partial) report.

    A transition out of done/fault starts a new jump: the previous one's data is dropped.
    At most `max_samples` samples are kept (the oldest go first).
    """

    def __init__(self, model: KneeMonitorModel, max_samples: int = 120_000) -> None:
        if max_samples < 10:
            raise ValueError(f"max_samples must be >= 10, got {max_samples}")
        self.model = model
        self._samples: deque[KneeSample] = deque(maxlen=max_samples)
        self._transitions: list[PhaseTransition] = []
        self._seen: set[tuple[str, int]] = set()
        self.samples_total = 0

    # -- input ------------------------------------------------------------------------------
    def add_sample(self, sample: KneeSample) -> None:
        self._samples.append(sample)
        self.samples_total += 1

    def add_transition(self, transition: PhaseTransition) -> bool:
        """Add a transition; False if it was a duplicate (latched topics repeat history)."""
        key = (transition.phase.value, transition.stamp_ns)
        if key in self._seen:
            return False
        if transition.previous in TERMINAL_PHASES and transition.phase not in TERMINAL_PHASES:
            self.reset()
        self._seen.add(key)
        self._transitions.append(transition)
        self._transitions.sort(key=lambda t: t.stamp_ns)
        _order_ties(self._transitions)
        return True

    def reset(self) -> None:
        self._samples.clear()
        self._transitions.clear()
        self._seen.clear()
        self.samples_total = 0

    # -- state ------------------------------------------------------------------------------
    @property
    def sample_count(self) -> int:
        return len(self._samples)

    @property
    def transitions(self) -> list[PhaseTransition]:
        return list(self._transitions)

    @property
    def phase(self) -> JumpPhase | None:
        return self._transitions[-1].phase if self._transitions else None

    @property
    def finished(self) -> bool:
        return self.phase in TERMINAL_PHASES

    def arrays(self) -> dict[str, np.ndarray]:
        """The kept samples as arrays (stamp_ns int64 plus the KneeSample float fields)."""
        samples = sorted(self._samples, key=lambda s: s.stamp_ns)
        out = {"stamp_ns": np.array([s.stamp_ns for s in samples], dtype=np.int64)}
        for name in (*_FIELDS, "iq", "motor_torque"):
            out[name] = np.array([getattr(s, name) for s in samples], dtype=float)
        return out

    def phase_intervals(self, last_stamp_ns: int | None = None) -> list[PhaseInterval]:
        trs = self._transitions
        out = []
        for i, tr in enumerate(trs):
            end = trs[i + 1].stamp_ns if i + 1 < len(trs) else last_stamp_ns
            out.append(PhaseInterval(tr.phase, tr.stamp_ns, end, tr.reason))
        return out

    # -- report -----------------------------------------------------------------------------
    def build(self) -> JumpReport:
        report = JumpReport()
        missing: list[str] = []
        data = self.arrays()
        stamps = data["stamp_ns"]
        last_ns = int(stamps[-1]) if stamps.size else None
        if not stamps.size:
            missing.append("no motor_state samples")

        report.phase_durations_s = self._phase_durations(last_ns)
        window, takeoff, t_start = self._window(data, missing)

        if window is not None and window.any():
            report.peak_joint_torque_nm = float(np.max(np.abs(data["tau_j"][window])))
            report.peak_joint_speed_rad_s = float(np.max(np.abs(data["omega_j"][window])))
            report.peak_joint_power_w = float(np.max(data["power"][window]))
            report.max_motor_speed_rpm = rpm(float(np.max(np.abs(data["motor_speed"][window]))))
        elif stamps.size:
            missing.append("no motor_state samples in the burst window")

        if takeoff is not None:
            report.takeoff_angle_rad = takeoff.q2
            report.takeoff_com_velocity_m_s = takeoff.com_velocity
            if t_start is not None:
                report.takeoff_time_s = (takeoff.stamp_ns - t_start) * NS
            if math.isfinite(takeoff.com_velocity) and math.isfinite(takeoff.q2):
                report.estimated_height_m = self.model.height_at_takeoff(
                    takeoff.q2, takeoff.com_velocity)
                heights = self.predicted_heights(data, takeoff, t_start,
                                                 report.estimated_height_m)
                report.predicted_torso_rise_m = heights.torso_rise_m
                report.predicted_foot_clearance_m = heights.foot_clearance_m
            if takeoff.source != "controller":
                missing.append(f"take-off from the {takeoff.source}")

        self._terminal_notes(missing)
        report.missing = "; ".join(dict.fromkeys(missing))
        report.complete = not missing
        return report

    def takeoff(self) -> Takeoff | None:
        return self._window(self.arrays(), [])[1]

    def heights(self) -> Heights:
        """The predicted heights with their apex stamps (the report holds the values)."""
        data = self.arrays()
        _, takeoff, t_start = self._window(data, [])
        if takeoff is None or not (math.isfinite(takeoff.com_velocity)
                                   and math.isfinite(takeoff.q2)):
            return Heights()
        h = self.model.height_at_takeoff(takeoff.q2, takeoff.com_velocity)
        return self.predicted_heights(data, takeoff, t_start, h)

    def predicted_heights(self, data: dict[str, np.ndarray], takeoff: Takeoff,
                          t_start: int | None, height_m: float) -> Heights:
        """The three heights predicted from the take-off state (monitor.heights)."""
        stamps = data["stamp_ns"]
        i_to = int(np.searchsorted(stamps, takeoff.stamp_ns, side="right")) - 1
        if i_to < 0 or stamps[i_to] != takeoff.stamp_ns:
            return Heights(height_m=height_m)
        i_start = None if t_start is None else int(np.searchsorted(stamps, t_start))
        return predict_heights(self.model.leg, self.model.g, stamps, data["q2"], i_start, i_to,
                               takeoff.com_velocity, height_m)

    # -- internals --------------------------------------------------------------------------
    def _phase_durations(self, last_ns: int | None) -> dict[str, float]:
        durations: dict[str, float] = {}
        for iv in self.phase_intervals(last_ns):
            if iv.phase in TERMINAL_PHASES or iv.end_ns is None:
                continue
            durations[iv.phase.value] = durations.get(iv.phase.value, 0.0) + max(
                0, iv.end_ns - iv.start_ns) * NS
        return durations

    def _window(self, data: dict[str, np.ndarray], missing: list[str]
                ) -> tuple[np.ndarray | None, Takeoff | None, int | None]:
        """(burst-window mask, take-off, burst start stamp) with notes added to missing."""
        stamps = data["stamp_ns"]
        trs = self._transitions
        if not trs:
            missing.append("no jump_phase transitions")
            if not stamps.size:
                return None, None, None
            return self._kinematic_window(data, missing)
        bursts = [i for i, t in enumerate(trs) if t.phase == JumpPhase.BURST]
        if not bursts:
            missing.append("no burst phase")
            return None, None, None
        i_burst = bursts[-1]
        t0 = trs[i_burst].stamp_ns
        end = trs[i_burst + 1] if i_burst + 1 < len(trs) else None
        t1 = end.stamp_ns if end is not None else (int(stamps[-1]) if stamps.size else t0)
        window = (stamps >= t0) & (stamps <= t1) if stamps.size else None
        if end is None:
            missing.append("no take-off (burst still running at the end of the data)")
            return window, None, t0
        if end.phase != JumpPhase.FLIGHT:
            missing.append(f"no take-off: the burst ended in {end.phase.value} ({end.reason})")
            return window, None, t0
        before = np.nonzero(stamps <= end.stamp_ns)[0] if stamps.size else np.array([], int)
        if before.size and stamps[before[-1]] >= t0:
            i = int(before[-1])
            takeoff = Takeoff(int(stamps[i]), float(data["q2"][i]),
                              float(data["com_velocity"][i]), "controller")
        else:
            missing.append("no motor_state sample at take-off")
            takeoff = Takeoff(end.stamp_ns, end.q2, math.nan, "controller")
        return window, takeoff, t0

    def _kinematic_window(self, data: dict[str, np.ndarray], missing: list[str]
                          ) -> tuple[np.ndarray | None, Takeoff | None, int | None]:
        stamps = data["stamp_ns"]
        t_s = (stamps - stamps[0]) * NS
        i = estimate_takeoff_index(t_s, data["com_velocity"], self.model.g)
        if i is None:
            missing.append("no take-off (the CoM never rises)")
            return np.ones(stamps.shape, bool), None, None
        window = np.arange(stamps.size) <= i
        missing.append("take-off time unknown without a burst transition")
        return window, Takeoff(int(stamps[i]), float(data["q2"][i]),
                               float(data["com_velocity"][i]), "kinematic estimate"), None

    def _terminal_notes(self, missing: list[str]) -> None:
        if not self._transitions:
            return
        last = self._transitions[-1]
        if last.phase == JumpPhase.FAULT:
            missing.append(f"jump ended in fault: {last.reason or 'no reason given'}")
        elif last.phase != JumpPhase.DONE:
            missing.append(f"landing not finished (last phase {last.phase.value})")
