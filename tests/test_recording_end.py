"""The recording ends where the run ends: a recorder that closes while its subscriptions still
hold delivered messages writes them first (evrr_msgs_py.drain). Here the recorder's node is
never spun at all, so everything in the bag can only have come from close(). (Destroying the
subscriptions with samples still queued in them once lost the last 2.9 s of a run, the whole
jump included, with "dropped 0" in the log.)"""

from __future__ import annotations

from pathlib import Path

from evrr_control.analysis.bag_reader import read_bag
from evrr_control.analysis.synthetic import ScriptedJump, scripted_jump
from evrr_control.recording.mcap_bag import McapBagWriter
from evrr_control.recording.recorder import BagRecorder, serialize_for_bag
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase, PhaseTransition
from rclpy.duration import Duration
from rclpy.node import Node

from evrr_msgs_py import topics
from tests.support.ros_processes import wait_until

RECORDED = (topics.MOTOR_STATE, topics.JUMP_PHASE)


def test_closing_recorder_writes_every_message_still_queued(ros_session, tmp_path: Path) -> None:
    node = Node("recorder_under_test", context=ros_session.context)  # no executor has it
    recorder = BagRecorder(node, McapBagWriter(tmp_path / "bag"), RECORDED, depth_floor=5000)
    feeder = ros_session.create_node("jump_feeder")
    pubs = {s.name: feeder.create_publisher(s.msg_type, s.name, s.qos) for s in RECORDED}
    assert wait_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 30)
    events = [e for e in scripted_jump(script=ScriptedJump(), with_truth=False)
              if e.spec in RECORDED]
    for e in events:
        pubs[e.spec.name].publish(serialize_for_bag(e.msg))
    for name, pub in pubs.items():  # in the recorder's subscriptions now, not yet taken
        assert pub.wait_for_all_acked(Duration(seconds=30)), name
    summary = recorder.close()
    node.destroy_node()

    read = read_bag(tmp_path / "bag")
    sent_states = [MotorState.from_msg(e.msg).stamp_ns for e in events
                   if e.spec is topics.MOTOR_STATE]
    recorded = [MotorState.from_msg(m).stamp_ns for _, m in read.get(topics.MOTOR_STATE.name)]
    assert recorded == sent_states, (len(recorded), len(sent_states))
    phases = [PhaseTransition.from_msg(m).phase for _, m in read.get(topics.JUMP_PHASE.name)]
    assert {JumpPhase.BURST, JumpPhase.FLIGHT, JumpPhase.LANDING, JumpPhase.DONE} <= set(phases)
    assert summary.dropped == 0
