"""replay: a recorded bag republished into subscribers with its timing scaled by --rate."""

from __future__ import annotations

import re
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
        # The schedule is the recorded span over the rate, exactly; the replay never publishes
        # a message before its due time, so its wall time is at least that on any load (how
        # close it keeps to the schedule is timing: its own 'behind schedule' figure).
        found = re.search(r"published (\d+) of (\d+) messages in ([0-9.]+) s on a schedule of "
                          r"([0-9.]+) s", proc.output())
        assert found, proc.output()
        published, total, wall, schedule = (float(x) for x in found.groups())
        last = max(m.log_time_ns for m in raw.messages
                   if m.topic in (topics.MOTOR_STATE.name, topics.JUMP_PHASE.name))
        first = min(m.log_time_ns for m in raw.messages
                    if m.topic in (topics.MOTOR_STATE.name, topics.JUMP_PHASE.name))
        assert published == total == len(recorded) + len(phases)
        assert schedule == pytest.approx((last - first) * 1e-9 / rate, abs=2e-6)
        assert wall >= schedule - 1e-6, proc.output()
        spans[rate] = schedule
        # current_command was filtered out: never published.
        assert node.count_publishers(topics.CURRENT_COMMAND.name) == 0
    assert spans[0.5] / spans[2.0] == pytest.approx(4.0, rel=1e-4)
    assert span_recorded > 0.0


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


@pytest.mark.parametrize("option", ["--topics", "--exclude"])
def test_replay_refuses_an_unknown_topic_in_topics_and_exclude_alike(option, tmp_path, capsys,
                                                                     monkeypatch):
    """A misspelt --exclude is refused like a misspelt --topics (exit 2, the option and the
    bag's topics named), before any ROS node exists."""
    import evrr_msgs_py.runtime as runtime

    started: list[object] = []
    monkeypatch.setattr(runtime, "run_node", lambda *a, **k: started.append(a) or 0)
    bag = tmp_path / "b"
    make_bag(bag, ScriptedJump(max_s=0.05), {topics.MOTOR_STATE.name, topics.JUMP_PHASE.name})
    code = replay_main([str(bag), option, "/evrr/motor_stat", "--delay", "0", "--linger", "0"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    assert (f"error: {option}: topic(s) /evrr/motor_stat not in the bag; it holds: "
            f"{topics.JUMP_PHASE.name}, {topics.MOTOR_STATE.name}") in err, err
    assert not started  # nothing was replayed


def test_replay_leaves_command_topics_out_unless_asked(tmp_path, capsys):
    bag = tmp_path / "b"
    make_bag(bag, ScriptedJump(max_s=0.05), {topics.MOTOR_STATE.name,
                                             topics.CURRENT_COMMAND.name})
    # Named in --topics without --commands: refused before any ROS set-up.
    assert replay_main([str(bag), "--topics", topics.CURRENT_COMMAND.name]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "command topics move a drive; add --commands" in err, err


def test_replay_without_commands_publishes_no_command_topic(ros_session, node_process,
                                                            tmp_path):
    bag = tmp_path / "bag"
    make_bag(bag, ScriptedJump(max_s=0.3), {topics.MOTOR_STATE.name,
                                            topics.CURRENT_COMMAND.name})
    node = ros_session.create_node("command_watch")
    states = RawCollector(node, topics.MOTOR_STATE)
    commands = RawCollector(node, topics.CURRENT_COMMAND)
    replay = node_process([str(REPLAY), str(bag), "--wait-for-subscribers", "1", "--delay",
                           "0.3"], name="replay")
    assert replay.wait(timeout=60) == 0, replay.output()
    assert "note: command topics not replayed: /evrr/current_command" in replay.output()
    assert states.snapshot(), replay.output()  # the rest was replayed
    assert not commands.snapshot()


def test_replay_refuses_commands_onto_a_live_driver(node_process, tmp_path):
    bag = tmp_path / "bag"
    make_bag(bag, ScriptedJump(max_s=0.3), {topics.MOTOR_STATE.name,
                                            topics.CURRENT_COMMAND.name})
    driver = node_process([str(REPLAY.parent / "driver_node"), "--ros-args", "--params-file",
                           str(REPO / "config" / "platform_1dof.yaml"), "--params-file",
                           str(REPO / "config" / "driver.yaml")], name="driver")
    assert driver.wait_for_output("loop running", 30), driver.output()
    replay = node_process([str(REPLAY), str(bag), "--commands", "--topics",
                           topics.CURRENT_COMMAND.name, "--wait-for-subscribers", "1",
                           "--delay", "0.5"], name="replay")
    assert replay.wait(timeout=60) == EXIT_BAD_INPUT, replay.output()
    assert "a driver is live on this ROS domain" in replay.output()
    assert "published 0 of" in replay.output()
    assert "another publisher" not in driver.output()  # nothing reached it
    assert driver.stop() == 0
