"""replay: a recorded bag republished into subscribers with its timing scaled by --rate."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest
from evrr_control.analysis.analyze_cli import main as analyze_main
from evrr_control.analysis.bag_reader import read_raw
from evrr_control.analysis.replay_cli import EXIT_BAD_INPUT
from evrr_control.analysis.replay_cli import main as replay_main
from evrr_control.analysis.synthetic import ScriptedJump, scripted_jump
from evrr_control.recording.mcap_bag import BagTopic, McapBagWriter
from evrr_control.recording.recorder import recording_qos, serialize_for_bag
from evrr_msgs_py.jump import JumpReport

from evrr_msgs_py import topics
from tests.support.ros_processes import TopicProbe

REPLAY = Path(sys.executable).parent / "replay"
REPO = Path(__file__).resolve().parents[1]


def make_bag(bag: Path, script: ScriptedJump, keep: set[str]) -> None:
    w = McapBagWriter(bag).open()
    for ev in scripted_jump(script=script, with_truth=False):
        if ev.spec.name not in keep:
            continue
        if not w.has_topic(ev.spec.name):
            w.add_topic(BagTopic.from_msg_type(ev.spec.name, ev.spec.msg_type, [ev.spec.qos]))
        w.write(ev.spec.name, serialize_for_bag(ev.msg), ev.log_time_ns)
    w.close()


class RawCollector:
    def __init__(self, node, spec) -> None:
        self.items: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        # A deep history: this test process may be slow for a moment on a loaded machine.
        node.create_subscription(spec.msg_type, spec.name, self._cb,
                                 recording_qos(spec.qos, 5000), raw=True)

    def _cb(self, data: bytes) -> None:
        with self._lock:
            self.items.append((time.monotonic(), data))

    def snapshot(self) -> list[tuple[float, bytes]]:
        with self._lock:
            return list(self.items)


def test_replay_republishes_the_same_messages_with_scaled_timing(ros_session, node_process,
                                                                 tmp_path):
    bag = tmp_path / "bag"
    make_bag(bag, ScriptedJump(max_s=0.4, ready_s=0.1),
             {topics.MOTOR_STATE.name, topics.JUMP_PHASE.name, topics.CURRENT_COMMAND.name})
    raw = read_raw(bag)
    recorded = [m for m in raw.messages if m.topic == topics.MOTOR_STATE.name]
    phases = [m for m in raw.messages if m.topic == topics.JUMP_PHASE.name]
    span_recorded = (recorded[-1].log_time_ns - recorded[0].log_time_ns) * 1e-9
    node = ros_session.create_node("replay_probe")
    spans = {}
    for rate in (2.0, 0.5):
        states = RawCollector(node, topics.MOTOR_STATE)
        phase_probe = RawCollector(node, topics.JUMP_PHASE)
        proc = node_process([str(REPLAY), str(bag), "--rate", str(rate), "--topics",
                             topics.MOTOR_STATE.name, topics.JUMP_PHASE.name,
                             "--wait-for-subscribers", "1", "--delay", "0.3"],
                            name=f"replay_{rate}")
        assert proc.wait(timeout=60) == 0, proc.output()
        deadline = time.monotonic() + 5
        while len(states.snapshot()) < len(recorded) and time.monotonic() < deadline:
            time.sleep(0.05)
        got = states.snapshot()
        assert [d for _, d in got] == [m.data for m in recorded]  # same bytes, same order
        assert [d for _, d in phase_probe.snapshot()] == [m.data for m in phases]
        spans[rate] = got[-1][0] - got[0][0]
        assert spans[rate] == pytest.approx(span_recorded / rate, rel=0.25), proc.output()
        assert "published" in proc.output()
        # current_command was filtered out: never published.
        assert node.count_publishers(topics.CURRENT_COMMAND.name) == 0
    assert spans[0.5] / spans[2.0] == pytest.approx(4.0, rel=0.3)


def test_replay_into_the_monitor_reproduces_the_report(ros_session, node_process, tmp_path):
    bag = tmp_path / "inputs"
    make_bag(bag, ScriptedJump(), {t.name for t in (topics.MOTOR_STATE, topics.JUMP_PHASE,
                                                    topics.CURRENT_COMMAND)})
    override = tmp_path / "override.yaml"
    override.write_text("monitor:\n  ros__parameters:\n    record: false\n")
    monitor = node_process([str(REPLAY.parent / "monitor"), "--ros-args", "--params-file",
                            str(REPO / "config" / "platform_1dof.yaml"), "--params-file",
                            str(REPO / "config" / "monitor.yaml"), "--params-file",
                            str(override)], name="monitor")
    probe = TopicProbe(ros_session.create_node("report_probe"), topics.JUMP_REPORT)
    assert monitor.wait_for_output("monitoring", 30)
    replay = node_process([str(REPLAY), str(bag), "--rate", "2", "--wait-for-subscribers", "1",
                           "--delay", "0.3"], name="replay")
    assert replay.wait(timeout=60) == 0, replay.output()
    assert probe.wait_count(1, 15), monitor.output()
    live: JumpReport = probe.values()[-1]
    assert live.complete, live.missing
    js = tmp_path / "offline.json"
    assert analyze_main([str(bag), "--no-plot", "--json", str(js)]) == 0
    import json

    offline = json.loads(js.read_text())["report"]
    for name, value in live.numeric_items():
        assert value == pytest.approx(offline[name], rel=1e-9), name
    assert monitor.stop() == 0


def test_replay_bad_input(tmp_path, capsys):
    assert replay_main([str(tmp_path / "nope")]) == EXIT_BAD_INPUT
    assert "no such file" in capsys.readouterr().err
    bag = tmp_path / "b"
    make_bag(bag, ScriptedJump(max_s=0.05), {topics.MOTOR_STATE.name})
    assert replay_main([str(bag), "--topics", "/evrr/not_there"]) == EXIT_BAD_INPUT
    assert "not in the bag" in capsys.readouterr().err
    assert replay_main([str(bag), "--rate", "0"]) == EXIT_BAD_INPUT
    assert "--rate" in capsys.readouterr().err
