"""The jump height three ways (evrr_model.md §10): (a) the paper's H, (b) the torso's rise from
the crouch, (c) the foot's clearance; predicted by the monitor from the take-off state,
measured by analyze from /evrr/sim_truth; old bags without the new report keys still read."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from evrr_control.analysis.analyze_cli import EXIT_OK, main
from evrr_control.analysis.synthetic import scripted_jump
from evrr_control.monitor.formulas import KneeMonitorModel
from evrr_control.monitor.heights import (
    PAPER_HEIGHT_M,
    measure_heights,
    paper_height_check,
    predicted_track,
)
from evrr_control.monitor.report import JumpReportBuilder
from evrr_control.platform_params import default_platform
from evrr_control.recording.mcap_bag import BagTopic, McapBagWriter
from evrr_control.recording.recorder import serialize_for_bag
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase as P
from evrr_msgs_py.jump import JumpReport, PhaseTransition
from evrr_msgs_py.sim import SimTruth

from evrr_msgs_py import topics
from tests.test_analyze_cli import write_jump_bag

PLATFORM = default_platform()
LEG = PLATFORM.leg
G = PLATFORM.plant_params.g
MODEL = KneeMonitorModel(PLATFORM.transmission, LEG, PLATFORM.kt, G)
T0 = 5_000_000_000
MS = 1_000_000
NEW_KEYS = ("predicted_torso_rise_m", "predicted_foot_clearance_m")


def ballistic_jump(q2_0: float = -2.27, q2_to: float = -0.65, q2_flight: float | None = None,
                   apex_ms: int = 300):
    """Motor-state samples of a jump with a known flight: a linear extension from q2_0 over
    200 ms, a take-off at q2_to with the CoM speed g * apex_ms (the apex exactly on a
    sample), then the knee held at q2_flight (default: q2_to) for twice the rise time."""
    v = G * apex_ms * 1e-3
    samples = []
    n_burst = 200
    for i in range(n_burst + 1):
        q2 = q2_0 + (q2_to - q2_0) * i / n_burst
        q2_dot = v / float(LEG.com_jacobian(q2_to)) if i == n_burst else (q2_to - q2_0) / 0.2
        k = float(PLATFORM.transmission.ratio(q2))
        samples.append(MODEL.sample(T0 + i * MS, float(PLATFORM.transmission.motor_angle(q2)),
                                    q2_dot * k, 92.0))
    q2_f = q2_to if q2_flight is None else q2_flight
    for j in range(1, 2 * apex_ms + 1):
        samples.append(MODEL.sample(T0 + (n_burst + j) * MS,
                                    float(PLATFORM.transmission.motor_angle(q2_f)), 0.0, 0.0))
    transitions = [PhaseTransition(P.READY, P.POSITIONING, "settled", T0 - 100 * MS),
                   PhaseTransition(P.BURST, P.READY, "start", T0),
                   PhaseTransition(P.FLIGHT, P.BURST, "take-off angle", T0 + n_burst * MS),
                   PhaseTransition(P.LANDING, P.FLIGHT, "touchdown", T0 + (n_burst + 590) * MS),
                   PhaseTransition(P.DONE, P.LANDING, "settled",
                                   T0 + (n_burst + 2 * apex_ms) * MS)]
    return samples, transitions, v


def report_of(samples, transitions) -> JumpReport:
    b = JumpReportBuilder(MODEL)
    for s in samples:
        b.add_sample(s)
    for t in transitions:
        b.add_transition(t)
    return b.build()


# --------------------------------------------------------------------------- predicted
def test_predicted_heights_of_a_known_flight_are_exact() -> None:
    samples, transitions, v = ballistic_jump()
    report = report_of(samples, transitions)
    assert report.complete, report.missing
    rise = v * v / (2 * G)  # the CoM's flight rise, the apex exactly on a sample
    q2_0, q2_to = samples[0].q2, samples[200].q2
    assert report.takeoff_com_velocity_m_s == pytest.approx(v, rel=1e-12)
    assert report.estimated_height_m == pytest.approx(
        rise + float(LEG.com_height(q2_to)) - LEG.com_height_straight, rel=1e-12)
    # The leg held straight-ish in flight: torso and foot rise with the CoM.
    assert report.predicted_torso_rise_m == pytest.approx(
        float(LEG.hip_height(q2_to) - LEG.hip_height(q2_0)) + rise, rel=1e-12)
    assert report.predicted_foot_clearance_m == pytest.approx(rise, rel=1e-12)


def test_a_tuck_in_flight_lifts_the_foot_not_the_com() -> None:
    """The knee flexed to -1.0 rad in flight: the CoM's flight (and so H) unchanged, the foot
    higher by y_CoM,rel(q2_to) - y_CoM,rel(-1.0), the torso by the change of h - y_CoM,rel."""
    samples, transitions, v = ballistic_jump(q2_flight=-1.0)
    straight = report_of(*ballistic_jump()[:2])
    report = report_of(samples, transitions)
    rise = v * v / (2 * G)
    q2_0, q2_to, q2_f = samples[0].q2, samples[200].q2, samples[-1].q2
    assert report.estimated_height_m == pytest.approx(straight.estimated_height_m, rel=1e-12)
    y_to = float(LEG.com_height(q2_to))
    assert report.predicted_foot_clearance_m == pytest.approx(
        y_to + rise - float(LEG.com_height(q2_f)), rel=1e-12)
    assert report.predicted_torso_rise_m == pytest.approx(
        y_to + rise - float(LEG.com_height(q2_f)) + float(LEG.hip_height(q2_f))
        - float(LEG.hip_height(q2_0)), rel=1e-12)
    assert report.predicted_foot_clearance_m > straight.predicted_foot_clearance_m + 0.05


def test_samples_ending_before_the_apex_predict_no_torso_or_foot_height() -> None:
    samples, transitions, _ = ballistic_jump()
    report = report_of(samples[:350], transitions[:3])  # 150 ms into a 300 ms rise
    assert math.isfinite(report.estimated_height_m)
    assert math.isnan(report.predicted_torso_rise_m)
    assert math.isnan(report.predicted_foot_clearance_m)


def test_predicted_track_puts_the_foot_back_on_the_ground_after_the_apex() -> None:
    stamps = np.arange(0, 1000) * MS
    q2 = np.full(stamps.shape, -0.65)
    track = predicted_track(LEG, G, stamps, q2, 100, G * 0.3)
    assert np.all(track.foot[:101] == 0.0)
    assert track.i_touchdown == 100 + 600  # the ballistic CoM back at its take-off height
    assert np.all(track.foot[track.i_touchdown:] == 0.0)
    assert float(np.max(track.foot)) == pytest.approx((G * 0.3) ** 2 / (2 * G), rel=1e-12)
    np.testing.assert_allclose(track.hip - track.foot, LEG.hip_height(q2), rtol=1e-15)
    stopped = predicted_track(LEG, G, stamps, q2, 100, G * 0.3, touchdown_ns=500 * MS)
    assert stopped.i_touchdown == 500


# --------------------------------------------------------------------------- measured
def test_measured_heights_of_a_constructed_truth_are_exact() -> None:
    stamps = np.arange(10) * MS
    q2 = np.array([-2.0] * 3 + [-0.6, -0.8, -1.0, -1.0, -0.9, -1.2, -1.5])
    foot = np.array([0, 0, 0, 0.0, 0.1, 0.3, 0.2, 0.05, 0, 0])
    hip = foot + np.asarray(LEG.hip_height(q2))
    com = foot + np.asarray(LEG.com_height(q2))
    contact = foot == 0.0
    h = measure_heights(LEG, stamps, q2, com, hip, contact, start_ns=1 * MS, end_ns=None)
    assert h.foot_clearance_m == pytest.approx(0.3, rel=1e-12) and h.foot_apex_ns == 5 * MS
    assert h.torso_rise_m == pytest.approx(float(np.max(hip) - hip[1]), rel=1e-12)
    assert h.height_m == pytest.approx(float(np.max(com)) - LEG.com_height_straight, rel=1e-12)
    # Without a burst start the crouch is the lowest torso before take-off.
    q2b = q2.copy()
    q2b[1] = -2.3
    hip_b = foot + np.asarray(LEG.hip_height(q2b))
    h2 = measure_heights(LEG, stamps, q2b, com, hip_b, contact, None, None)
    assert h2.torso_rise_m == pytest.approx(float(np.max(hip_b) - hip_b[1]), rel=1e-12)


def _scripted():
    states, truth, trs = [], [], []
    for ev in scripted_jump():
        if ev.spec is topics.MOTOR_STATE:
            states.append(MotorState.from_msg(ev.msg))
        elif ev.spec is topics.SIM_TRUTH:
            truth.append(SimTruth.from_msg(ev.msg))
        elif ev.spec is topics.JUMP_PHASE:
            trs.append(PhaseTransition.from_msg(ev.msg))
    return states, truth, trs


def test_the_simulated_jump_predicted_and_measured(tmp_path, capsys) -> None:
    """The scripted jump on the plant: analyze's measured apexes are the truth's own maxima,
    and lie a few cm below the prediction (the rail friction acts in flight, the ballistic
    prediction has none)."""
    _, truth, trs = _scripted()
    bag = tmp_path / "bag"
    write_jump_bag(bag)
    js = tmp_path / "r.json"
    assert main([str(bag), "--no-plot", "--json", str(js)]) == EXIT_OK
    out = capsys.readouterr().out
    for text in ("(a) H: CoM apex above its straight-leg height", "(b) torso apex above its "
                 "crouched start", "(c) foot apex clearance above the ground",
                 "measured: the apexes in /evrr/sim_truth"):
        assert text in out, out
    heights = json.loads(js.read_text())["heights"]
    assert heights["measured_from"] == "/evrr/sim_truth"
    burst = next(t.stamp_ns for t in trs if t.phase == P.BURST)
    after = [t for t in truth if t.stamp_ns >= burst]
    m = heights["measured"]
    assert m["height_m"] == pytest.approx(max(t.com_height for t in after)
                                          - LEG.com_height_straight, rel=1e-12)
    assert m["torso_rise_m"] == pytest.approx(max(t.hip_height for t in after)
                                              - after[0].hip_height, rel=1e-12)
    assert m["foot_clearance_m"] == pytest.approx(
        max(t.hip_height - float(LEG.hip_height(t.q2)) for t in after), rel=1e-12)
    p = heights["predicted"]
    report = json.loads(js.read_text())["report"]
    assert p["height_m"] == report["estimated_height_m"]
    assert p["torso_rise_m"] == report["predicted_torso_rise_m"]
    for key in ("height_m", "torso_rise_m", "foot_clearance_m"):
        assert 0.0 < p[key] - m[key] < 0.05, (key, p[key], m[key])
    # The three differ as §10 says: the torso's rise holds the stance stroke, the foot the tuck.
    assert m["height_m"] < m["foot_clearance_m"] < m["torso_rise_m"]


# --------------------------------------------------------------------------- old bags
def test_a_report_without_the_new_keys_reads_them_as_nan() -> None:
    samples, transitions, _ = ballistic_jump()
    msg = report_of(samples, transitions).to_msg()
    assert {kv.key for kv in msg.values} >= set(NEW_KEYS)
    msg.values = [kv for kv in msg.values if kv.key not in NEW_KEYS]
    old = JumpReport.from_msg(msg)
    assert old.complete and math.isfinite(old.estimated_height_m)
    assert math.isnan(old.predicted_torso_rise_m) and math.isnan(old.predicted_foot_clearance_m)


def test_analyze_of_an_old_bag_without_the_new_keys_or_sim_truth(tmp_path, capsys) -> None:
    """A bag recorded before the heights: its /evrr/jump_report lacks the new keys and it has
    no /evrr/sim_truth. analyze reports it whole: predicted heights recomputed, the recorded
    report shown with n/a for what it lacks, measured n/a."""
    keep = {topics.MOTOR_STATE.name, topics.JUMP_PHASE.name, topics.CURRENT_COMMAND.name}
    samples, transitions, _ = ballistic_jump()
    msg = report_of(samples, transitions).to_msg()
    msg.values = [kv for kv in msg.values if kv.key not in NEW_KEYS]
    bag = tmp_path / "old"
    w = McapBagWriter(bag, custom_data={}).open()  # no model parameters, no clock: old
    last = 0
    for ev in scripted_jump():
        if ev.spec.name not in keep:
            continue
        if not w.has_topic(ev.spec.name):
            w.add_topic(BagTopic.from_msg_type(ev.spec.name, ev.spec.msg_type, [ev.spec.qos]))
        w.write(ev.spec.name, serialize_for_bag(ev.msg), ev.log_time_ns)
        last = ev.log_time_ns
    spec = topics.JUMP_REPORT
    w.add_topic(BagTopic.from_msg_type(spec.name, spec.msg_type, [spec.qos]))
    w.write(spec.name, serialize_for_bag(msg), last + 1)
    w.close()
    js = tmp_path / "old.json"
    assert main([str(bag), "--no-plot", "--json", str(js)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "report: complete" in out
    assert "torso rise n/a m, foot clearance n/a m (predicted)" in out, out
    assert "measured: n/a, no /evrr/sim_truth in the bag" in out
    doc = json.loads(js.read_text())
    assert doc["heights"]["measured"] is None and doc["heights"]["measured_from"] is None
    assert all(doc["heights"]["predicted"][k] > 0 for k in
               ("height_m", "torso_rise_m", "foot_clearance_m"))


# --------------------------------------------------------------------------- the paper's 63 cm
def test_the_paper_height_check_on_the_paper_platform() -> None:
    """63 cm as (b) needs about the paper's measured ~15 rad/s at take-off; as (a) or (c)
    about twice that (the README's numbers)."""
    c = paper_height_check(LEG, G, -2.27, -0.63)
    assert c.stroke_m == pytest.approx(float(LEG.hip_height(-0.63) - LEG.hip_height(-2.27)))
    assert 0.43 < c.stroke_m < 0.45
    v = c.joint_speed_rad_s
    assert 15.0 < v["b"] < 18.0 and v["a"] > 30.0 and v["c"] > 29.0
    # Round trip: the speed found gives 63 cm back as (b) with the leg held in flight.
    rise = (v["b"] * float(LEG.com_jacobian(-0.63))) ** 2 / (2 * G)
    assert c.stroke_m + rise == pytest.approx(PAPER_HEIGHT_M, rel=1e-12)


def test_the_operator_report_shows_three_heights_and_the_paper_line() -> None:
    from evrr_drivers.jump_cli import format_report

    report = JumpReport(268.4, 22.97, 1510.1, 3407.4, -0.633, 0.242, 2.664, 0.3246,
                        {"burst": 0.242}, True, predicted_torso_rise_m=0.7982,
                        predicted_foot_clearance_m=0.4154)
    text = format_report(report)
    for line in ("(a) H: CoM apex above its straight-leg height     0.325 m",
                 "(b) torso apex above its crouched start           0.798 m    0.63 m",
                 "(c) foot apex clearance above the ground          0.415 m"):
        assert line in text, text
    lines = [ln for ln in text.splitlines() if "paper's 63 cm: most plausibly (b)" in ln]
    assert len(lines) == 1 and "0.44 m" in lines[0] and "rad/s" in lines[0], text
