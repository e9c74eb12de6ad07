"""The jump report accumulated from samples and phase transitions (ROS-free)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from evrr_control.analysis.synthetic import ScriptedJump, scripted_jump
from evrr_control.monitor.formulas import KneeMonitorModel, KneeSample
from evrr_control.monitor.report import JumpReportBuilder, estimate_takeoff_index
from evrr_control.platform_params import default_platform
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase as P
from evrr_msgs_py.jump import JumpReport, PhaseTransition
from evrr_msgs_py.sim import SimTruth
from hypothesis import given, settings
from hypothesis import strategies as st

from evrr_msgs_py import topics

PLATFORM = default_platform()
MODEL = KneeMonitorModel(PLATFORM.transmission, PLATFORM.leg, PLATFORM.kt,
                         PLATFORM.plant_params.g)
T0 = 5_000_000_000
MS = 1_000_000


def make_samples(n: int = 400, q_start: float = -2.27, q_end: float = -0.6) -> list[KneeSample]:
    """An extension from q_start to q_end over n ms with a current profile; q2 not uniform."""
    out = []
    for i in range(n):
        x = i / (n - 1)
        q2 = q_start + (q_end - q_start) * x * x
        q2_dot = (q_end - q_start) * 2 * x / ((n - 1) * 1e-3)
        k = float(PLATFORM.transmission.ratio(q2))
        iq = 92.0 * (1.0 - 0.5 * x)
        out.append(MODEL.sample(T0 + i * MS, float(PLATFORM.transmission.motor_angle(q2)),
                                q2_dot * k, iq))
    return out


def tr(phase, prev, i, reason="r", q2=math.nan) -> PhaseTransition:
    return PhaseTransition(phase, prev, reason, T0 + i * MS, q2)


def full_jump(samples, burst_i=50, flight_i=300, landing_i=350, done_i=399):
    return [
        tr(P.POSITIONING, P.IDLE, 0), tr(P.READY, P.POSITIONING, 20),
        tr(P.BURST, P.READY, burst_i), tr(P.FLIGHT, P.BURST, flight_i),
        tr(P.LANDING, P.FLIGHT, landing_i), tr(P.DONE, P.LANDING, done_i),
    ]


def build(samples, transitions) -> JumpReport:
    b = JumpReportBuilder(MODEL)
    for s in samples:
        b.add_sample(s)
    for t in transitions:
        b.add_transition(t)
    return b.build()


def test_complete_report_values():
    samples = make_samples()
    report = build(samples, full_jump(samples))
    assert report.complete, report.missing
    assert report.missing == ""
    window = [s for s in samples if T0 + 50 * MS <= s.stamp_ns <= T0 + 300 * MS]
    assert report.peak_joint_torque_nm == pytest.approx(max(abs(s.tau_j) for s in window))
    assert report.peak_joint_speed_rad_s == pytest.approx(max(abs(s.omega_j) for s in window))
    assert report.peak_joint_power_w == pytest.approx(max(s.power for s in window))
    rpm = max(abs(s.motor_speed) for s in window) * 60 / (2 * math.pi)
    assert report.max_motor_speed_rpm == pytest.approx(rpm)
    to = samples[300]
    assert report.takeoff_angle_rad == pytest.approx(to.q2)
    assert report.takeoff_com_velocity_m_s == pytest.approx(to.com_velocity)
    assert report.takeoff_time_s == pytest.approx(0.25)
    y = float(PLATFORM.leg.com_height(to.q2))
    expected_h = to.com_velocity**2 / (2 * 9.81) + y - float(PLATFORM.leg.com_height(0.0))
    assert report.estimated_height_m == pytest.approx(expected_h)
    assert report.phase_durations_s == pytest.approx(
        {"positioning": 0.020, "ready": 0.030, "burst": 0.250, "flight": 0.050,
         "landing": 0.049})
    # The contract message round-trips.
    again = JumpReport.from_msg(report.to_msg())
    assert again.complete and again.estimated_height_m == pytest.approx(expected_h)


def test_peaks_exclude_samples_outside_the_burst():
    samples = make_samples()
    # A huge torque spike at landing must not be the peak joint torque of the jump.
    spike = samples[360]
    samples[360] = KneeSample(spike.stamp_ns, spike.q2, 99.0, 9999.0, 1e6, 0.0, 9000.0, 0.0,
                              0.0, spike.ratio)
    report = build(samples, full_jump(samples))
    assert report.peak_joint_torque_nm < 9999.0
    assert report.max_motor_speed_rpm < 9000.0 * 60 / (2 * math.pi)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**31 - 1))
def test_arrival_order_does_not_matter(seed):
    samples = make_samples(200, -2.2, -0.7)
    transitions = full_jump(samples, 20, 150, 170, 199)
    reference = build(samples, transitions)
    events = [("s", s) for s in samples] + [("t", t) for t in transitions]
    random.Random(seed).shuffle(events)
    # Keep the causal order of the transitions themselves (a new jump needs done first).
    order = iter(sorted((e for e in events if e[0] == "t"), key=lambda e: e[1].stamp_ns))
    events = [next(order) if e[0] == "t" else e for e in events]
    b = JumpReportBuilder(MODEL)
    for kind, item in events:
        (b.add_sample if kind == "s" else b.add_transition)(item)
    got = b.build()
    assert got.complete == reference.complete
    for name, value in reference.numeric_items():
        assert getattr(got, name) == pytest.approx(value, nan_ok=True), name
    assert got.phase_durations_s == pytest.approx(reference.phase_durations_s)


def test_duplicate_transitions_are_ignored():
    samples = make_samples()
    transitions = full_jump(samples)
    b = JumpReportBuilder(MODEL)
    for s in samples:
        b.add_sample(s)
    for t in transitions:
        assert b.add_transition(t)
    assert not b.add_transition(transitions[2])  # a latched topic redelivers its history
    assert b.build().phase_durations_s["burst"] == pytest.approx(0.25)


def test_fault_during_burst_gives_a_partial_report():
    samples = make_samples()
    transitions = [tr(P.READY, P.POSITIONING, 0), tr(P.BURST, P.READY, 50),
                   tr(P.FAULT, P.BURST, 200, "motor speed limit")]
    report = build(samples, transitions)
    assert not report.complete
    assert "no take-off" in report.missing and "fault" in report.missing
    assert "motor speed limit" in report.missing
    assert math.isnan(report.estimated_height_m)
    window = [s for s in samples if T0 + 50 * MS <= s.stamp_ns <= T0 + 200 * MS]
    assert report.peak_joint_torque_nm == pytest.approx(max(abs(s.tau_j) for s in window))
    assert "fault" not in report.phase_durations_s
    msg = report.to_msg()
    assert msg.level == msg.WARN and "partial" in msg.message


def test_burst_still_running_and_landing_not_finished():
    samples = make_samples()
    report = build(samples, [tr(P.BURST, P.READY, 50)])
    assert not report.complete and "burst still running" in report.missing
    report = build(samples, full_jump(samples)[:5])
    assert not report.complete and "landing not finished" in report.missing
    assert math.isfinite(report.estimated_height_m)


def test_no_samples_and_no_burst():
    report = build([], [tr(P.POSITIONING, P.IDLE, 0)])
    assert not report.complete
    assert "no motor_state samples" in report.missing and "no burst phase" in report.missing
    assert math.isnan(report.peak_joint_torque_nm)


def test_a_new_jump_after_done_starts_afresh():
    samples = make_samples()
    b = JumpReportBuilder(MODEL)
    for s in samples:
        b.add_sample(s)
    for t in full_jump(samples):
        b.add_transition(t)
    assert b.finished and b.sample_count == len(samples)
    b.add_transition(PhaseTransition(P.IDLE, P.DONE, "reset", T0 + 500 * MS))
    assert not b.finished and b.sample_count == 0
    assert "no burst phase" in b.build().missing


def test_sample_buffer_is_bounded():
    b = JumpReportBuilder(MODEL, max_samples=100)
    for s in make_samples(400):
        b.add_sample(s)
    assert b.sample_count == 100 and b.samples_total == 400
    with pytest.raises(ValueError):
        JumpReportBuilder(MODEL, max_samples=5)


def test_kinematic_takeoff_index_on_an_analytic_profile():
    t = np.arange(0, 0.3, 1e-3)
    # Accelerate at 10 m/s^2 to t = 0.2 s, then decelerate at 2 g: take-off is the first
    # sample after the peak (a <= -g).
    v = np.where(t <= 0.2, 10.0 * t, 2.0 - 2 * 9.81 * (t - 0.2))
    i = estimate_takeoff_index(t, v, 9.81, smooth=1)
    assert 199 <= i <= 202
    assert estimate_takeoff_index(t, -v, 9.81) is None
    assert estimate_takeoff_index(t[:2], v[:2], 9.81) is None


def test_kinematic_takeoff_estimate_on_the_simulated_plant():
    # Without any phase topic, the monitor's own take-off estimate lands near the plant's real
    # take-off (ground force reaching zero) and gives a similar height estimate.
    states, truth = [], []
    for ev in scripted_jump(script=ScriptedJump(max_s=1.0)):
        if ev.spec is topics.MOTOR_STATE:
            states.append(MotorState.from_msg(ev.msg))
        elif ev.spec is topics.SIM_TRUTH:
            truth.append(SimTruth.from_msg(ev.msg))
    b = JumpReportBuilder(MODEL)
    for s in states:
        b.add_sample(MODEL.sample(s.stamp_ns, s.motor_angle, s.motor_speed, s.iq_actual))
    report = b.build()
    assert not report.complete
    assert "kinematic estimate" in report.missing and "no jump_phase" in report.missing
    takeoff = b.takeoff()
    assert takeoff is not None and takeoff.source == "kinematic estimate"
    real = next(t for t in truth if not t.in_contact)
    assert abs(takeoff.stamp_ns - real.stamp_ns) <= 10 * MS
    y_s = float(PLATFORM.leg.com_height(0.0))
    apex = max(t.com_height for t in truth)
    assert report.estimated_height_m == pytest.approx(apex - y_s, rel=0.25)


def test_the_operator_report_names_the_backend_and_the_paper_figures() -> None:
    from evrr_drivers.jump_cli import format_report

    report = JumpReport(268.4, 22.97, 1510.1, 3407.4, -0.633, 0.242, 2.664, 0.3246,
                        {"burst": 0.242}, True)
    sim = format_report(report)
    assert "sim backend" in sim and "simulated" in sim
    assert "0.325 m" in sim and "0.63 m" in sim and "1500 W" in sim and "3000 rpm" in sim
    real = format_report(report, "canopen")
    # A run on the canopen backend may be the real platform: never called "simulated".
    assert "canopen backend" in real and "simulated" not in real
    partial = format_report(JumpReport(complete=False, missing="no take-off"))
    assert "PARTIAL report: no take-off" in partial
