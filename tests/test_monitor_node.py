"""The monitor as a real process fed by a test publisher: knee state, report, bag."""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml
from evrr_control.analysis.bag_reader import read_bag
from evrr_control.analysis.synthetic import ScriptedJump, scripted_jump
from evrr_control.monitor.node import MONITOR_PARAM_SPECS
from evrr_control.platform_params import default_platform
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase, JumpReport, PhaseTransition
from evrr_msgs_py.params import check_mapping
from evrr_msgs_py.params_file import load_params_file

from evrr_msgs_py import topics
from tests.support.ros_processes import TopicProbe, thread_policies, wait_until

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"
MONITOR = Path(sys.executable).parent / "monitor"
KT = 9.37 / 92.0
R, S0, Q = 0.047, 0.259, 0.010
INPUTS = (topics.MOTOR_STATE, topics.CURRENT_COMMAND, topics.JUMP_PHASE)


def ratio_paper(q2: float) -> float:
    theta = q2 + math.pi
    return (2 * math.pi * R * (S0 + R) * math.sin(theta)
            / (Q * math.sqrt((S0 + R) ** 2 + R**2 - 2 * R * (S0 + R) * math.cos(theta))))


def monitor_argv(tmp_path: Path, **params) -> list[str]:
    # Node-specific overrides in a params file given last: `-p` after a '/**' file would lose
    # against the node's own section (rcl merges per node name in order of first appearance).
    override = tmp_path / "monitor_override.yaml"
    override.write_text(yaml.safe_dump({"monitor": {"ros__parameters": params}}))
    return [str(MONITOR), "--ros-args", "--params-file", str(CONFIG / "platform_1dof.yaml"),
            "--params-file", str(CONFIG / "monitor.yaml"), "--params-file", str(override)]


class Feeder:
    """Publishes the scripted jump's input topics in real time (1 kHz)."""

    def __init__(self, session, script: ScriptedJump | None = None) -> None:
        self.node = session.create_node("jump_feeder")
        self.pubs = {s.name: self.node.create_publisher(s.msg_type, s.name, s.qos)
                     for s in INPUTS}
        self.events = [e for e in scripted_jump(script=script, with_truth=False)]
        self.sent_states: list[MotorState] = []

    def wait_for_monitor(self, timeout: float = 30.0) -> None:
        # One (raw) subscription of the monitor per input: it records and computes.
        ok = wait_until(lambda: all(p.get_subscription_count() >= 1
                                    for p in self.pubs.values()), timeout)
        assert ok, "the monitor's subscriptions did not appear"
        # Matching is not symmetric: give the monitor's readers time to match our writers too
        # (volatile samples sent before that are not delivered).
        time.sleep(1.0)

    def publish(self, until_ns: int | None = None, start_index: int = 0) -> int:
        t_first = self.events[0].log_time_ns
        start = time.monotonic()
        i = start_index
        for i in range(start_index, len(self.events)):
            ev = self.events[i]
            if until_ns is not None and ev.log_time_ns > until_ns:
                return i
            due = start + (ev.log_time_ns - t_first) * 1e-9 - (
                (self.events[start_index].log_time_ns - t_first) * 1e-9)
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.pubs[ev.spec.name].publish(ev.msg)
            if ev.spec is topics.MOTOR_STATE:
                self.sent_states.append(MotorState.from_msg(ev.msg))
        return len(self.events)


def recorded_stamps(bag: Path, topic: str) -> list[int]:
    """Header stamps of a topic read with the independent rosbags reader."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        out = []
        for c, _, raw in reader.messages(conns):
            st = store.deserialize_cdr(raw, c.msgtype).header.stamp
            out.append(st.sec * 1_000_000_000 + st.nanosec)
    return out


def test_monitor_publishes_knee_state_report_and_records_the_bag(ros_session, node_process,
                                                                 tmp_path):
    bag = tmp_path / "bag"
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(bag)), name="monitor")
    probe_node = ros_session.create_node("probe")
    knee = TopicProbe(probe_node, topics.KNEE_STATE)
    report_probe = TopicProbe(probe_node, topics.JUMP_REPORT)
    feeder = Feeder(ros_session)
    feeder.wait_for_monitor()
    knee_sub_ok = wait_until(lambda: feeder.node.count_subscribers(topics.KNEE_STATE.name) >= 1,
                             10.0)
    assert knee_sub_ok
    feeder.publish()
    assert report_probe.wait_count(1, 15.0), proc.output()
    report: JumpReport = report_probe.values()[-1]
    assert report.complete, report.missing

    # tau_J = K_T * Iq * k(q2) on every knee state received (k from the paper's formula).
    by_stamp = {s.stamp_ns: s for s in feeder.sent_states}
    tr = default_platform().transmission
    received = knee.values()
    # Best-effort topic: how many arrive depends on the machine's load; each one must be right.
    assert received, "no knee state received"
    for ks in received:
        s = by_stamp[ks.stamp_ns]
        q2 = float(tr.joint_angle(s.motor_angle))
        assert ks.q2 == pytest.approx(q2, abs=1e-12)
        assert ks.tau_j == pytest.approx(KT * s.iq_actual * ratio_paper(q2), rel=1e-9, abs=1e-9)
        assert ks.omega_j == pytest.approx(s.motor_speed / ratio_paper(q2), rel=1e-9, abs=1e-9)

    # The report's peak joint torque over the burst, recomputed independently.
    phases = [PhaseTransition.from_msg(e.msg) for e in feeder.events
              if e.spec is topics.JUMP_PHASE]
    t0 = next(p.stamp_ns for p in phases if p.phase == JumpPhase.BURST)
    t1 = next(p.stamp_ns for p in phases if p.phase == JumpPhase.FLIGHT)
    burst = [s for s in feeder.sent_states if t0 <= s.stamp_ns <= t1]
    peak = max(abs(KT * s.iq_actual * ratio_paper(float(tr.joint_angle(s.motor_angle))))
               for s in burst)
    assert report.peak_joint_torque_nm == pytest.approx(peak, rel=1e-9)
    assert report.takeoff_time_s == pytest.approx((t1 - t0) * 1e-9)

    assert proc.stop(signal.SIGINT, timeout=20) == 0, proc.output()
    assert "bag closed" in proc.output()
    # Every published motor-state sample is in the bag, read by rosbags.
    assert recorded_stamps(bag, topics.MOTOR_STATE.name) == [s.stamp_ns
                                                            for s in feeder.sent_states]
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in doc["topics_with_message_count"]}
    assert counts[topics.MOTOR_STATE.name] == len(feeder.sent_states)
    assert counts[topics.JUMP_PHASE.name] == len(phases)
    assert counts[topics.JUMP_REPORT.name] == 1
    assert counts[topics.KNEE_STATE.name] == len(feeder.sent_states)
    # On the recorded samples too: tau_J = K_T * Iq * k(q2).
    read = read_bag(bag, [topics.MOTOR_STATE.name, topics.KNEE_STATE.name])
    states = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: MotorState.from_msg(m)
              for _, m in read.get(topics.MOTOR_STATE.name)}
    for _, m in read.get(topics.KNEE_STATE.name):
        s = states[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
        k = ratio_paper(float(tr.joint_angle(s.motor_angle)))
        assert m.effort[0] == pytest.approx(KT * s.iq_actual * k, rel=1e-9, abs=1e-9)
    assert counts.get(topics.DIAGNOSTICS.name, 0) >= 1
    assert "evrr.model_parameters" in doc["custom_data"]


def test_sigkill_of_the_monitor_leaves_a_readable_bag(ros_session, node_process, tmp_path):
    bag = tmp_path / "killed"
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(bag)), name="monitor")
    feeder = Feeder(ros_session)
    feeder.wait_for_monitor()
    half = feeder.events[len(feeder.events) // 2].log_time_ns
    feeder.publish(until_ns=half)
    sent = [s.stamp_ns for s in feeder.sent_states]

    def recorded_stamps() -> list[int]:
        read = read_bag(bag)
        return [MotorState.from_msg(m).stamp_ns for _, m in read.get(topics.MOTOR_STATE.name)]

    # The open bag on disk, read as a crash would leave it, until it holds every state sent
    # (the writer finishes a chunk bag_flush_period after its first message; the bound is
    # only for a hung monitor): then SIGKILL loses none of them.
    assert wait_until(lambda: recorded_stamps() == sent, 60.0, period=0.1), \
        f"{len(recorded_stamps())} of {len(sent)} states on disk before the kill"
    assert proc.stop(signal.SIGKILL, timeout=10) == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    read = read_bag(bag)
    stamps = [MotorState.from_msg(m).stamp_ns for _, m in read.get(topics.MOTOR_STATE.name)]
    assert stamps == sent
    assert any("truncated" in p for p in read.problems)


def test_sigterm_mid_jump_closes_the_bag_with_a_partial_report(ros_session, node_process,
                                                               tmp_path):
    bag = tmp_path / "term"
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(bag)), name="monitor")
    feeder = Feeder(ros_session, ScriptedJump(ready_s=0.1))
    feeder.wait_for_monitor()
    phases = [PhaseTransition.from_msg(e.msg) for e in feeder.events
              if e.spec is topics.JUMP_PHASE]
    flight = next(p.stamp_ns for p in phases if p.phase == JumpPhase.FLIGHT)
    feeder.publish(until_ns=flight + 50_000_000)  # stop in the flight phase
    time.sleep(0.5)
    assert proc.stop(signal.SIGTERM, timeout=20) == 0, proc.output()
    assert "partial jump report" in proc.output()
    read = read_bag(bag)
    assert read.raw.complete
    reports = [JumpReport.from_msg(m) for _, m in read.get(topics.JUMP_REPORT.name)]
    assert len(reports) == 1 and not reports[0].complete
    assert "landing not finished" in reports[0].missing
    assert math.isfinite(reports[0].estimated_height_m)  # take-off was seen
    assert len(read.get(topics.MOTOR_STATE.name)) == len(feeder.sent_states)


def test_params_file_matches_the_table():
    sections = load_params_file(CONFIG / "monitor.yaml")
    assert list(sections) == ["monitor"]
    params = sections["monitor"]
    assert set(params) == {s.name for s in MONITOR_PARAM_SPECS}
    check_mapping(MONITOR_PARAM_SPECS, params, "config/monitor.yaml")
    for s in MONITOR_PARAM_SPECS:
        assert params[s.name] == s.default, s.name


def test_bad_parameters_stop_the_monitor_with_a_clear_error(node_process, tmp_path):
    used = tmp_path / "used"
    used.mkdir()
    (used / "something").write_text("x")
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(used)), name="monitor_used")
    assert proc.wait(timeout=30) == 2
    assert "bag_dir" in proc.output() and "not empty" in proc.output()
    (tmp_path / "sub").mkdir()
    proc = node_process(monitor_argv(tmp_path / "sub", min_ratio=-1.0, record=False),
                        name="monitor_ratio")
    assert proc.wait(timeout=30) == 2
    assert "min_ratio" in proc.output()
    (tmp_path / "sub2").mkdir()
    proc = node_process(monitor_argv(tmp_path / "sub2", executor="fastest"),
                        name="monitor_exec")
    assert proc.wait(timeout=30) == 2
    assert "executor" in proc.output()


def test_lockstep_permit_waits_for_both_driver_streams(ros_session, node_process, tmp_path):
    """On the lockstep clock the monitor's permit is how far it has recorded the driver's
    streams: with the ground truth behind the motor state, the truth decides. (The end of a
    lockstep run waits for this permit; a permit on the motor state alone once stopped a run
    with its last 94 truth samples unrecorded.)"""
    lead_ns = 500_000_000
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(tmp_path / "bag"), use_sim_time=True,
                                     lockstep_lead_ms=lead_ns / 1e6), name="monitor")
    node = ros_session.create_node("lockstep_feeder")
    permits = TopicProbe(node, topics.LOCKSTEP)
    pubs = {s.name: node.create_publisher(s.msg_type, s.name, topics.stream_qos(s, True))
            for s in (topics.MOTOR_STATE, topics.SIM_TRUTH)}
    script = list(scripted_jump(with_truth=True))
    states = [e.msg for e in script if e.spec is topics.MOTOR_STATE][:200]
    truths = [e.msg for e in script if e.spec is topics.SIM_TRUTH][:300]
    assert len(states) == 200 and len(truths) == 300
    stamp = [MotorState.from_msg(m).stamp_ns for m in states]

    def newest_permit() -> int:
        mine = [p.until_ns for p in permits.values() if p.participant == "monitor"]
        return mine[-1] if mine else -1

    assert wait_until(lambda: newest_permit() >= 0 and all(
        p.get_subscription_count() >= 1 for p in pubs.values()), 30.0), proc.output()
    assert newest_permit() == lead_ns  # nothing recorded yet: the lead itself
    for m in states:
        pubs[topics.MOTOR_STATE.name].publish(m)
    for m in truths[:121]:
        pubs[topics.SIM_TRUTH.name].publish(m)
    # States recorded to #199, truth to #120: the permit settles on the truth. (Permits on the
    # motor state alone come every 50 states: #49, #99, ... never #120.)
    assert wait_until(lambda: newest_permit() == stamp[120] + lead_ns, 30.0), \
        (newest_permit(), proc.output())
    for m in truths[121:]:
        pubs[topics.SIM_TRUTH.name].publish(m)
    # The truth ahead now: the motor state decides.
    assert wait_until(lambda: newest_permit() == stamp[199] + lead_ns, 30.0), \
        (newest_permit(), proc.output())
    assert proc.stop(signal.SIGINT, timeout=20) == 0, proc.output()


@pytest.mark.parametrize("priority", [0, 30])
def test_sched_priority_sets_every_monitor_thread_or_none(node_process, tmp_path, priority):
    """sched_priority 30: every thread of the process (executor, bag writer, Fast DDS's) at
    SCHED_FIFO 30; 0 (shipped): all left at SCHED_OTHER."""
    proc = node_process(monitor_argv(tmp_path, bag_dir=str(tmp_path / "bag"),
                                     sched_priority=priority), name="monitor")
    assert proc.wait_for_output("monitoring /evrr/motor_state", 30.0), proc.output()
    out = proc.output()
    if priority and "not permitted" in out:
        pytest.skip(f"SCHED_FIFO not permitted on this machine:\n{out}")
    policies = thread_policies(proc.proc.pid)
    expected = (os.SCHED_FIFO, priority) if priority else (os.SCHED_OTHER, 0)
    assert policies and all(v == expected for v in policies.values()), policies
    assert f"threads at SCHED_FIFO {priority}: " in out, out
    assert proc.stop() == 0, proc.output()
