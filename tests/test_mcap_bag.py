"""rosbag2 MCAP bags: our writer read back by the independent readers (rosbags, mcap), the
rosbag2 layout details, the raw-subscription recorder, and what SIGKILL / SIGTERM leave."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from evrr_control.analysis.bag_reader import read_bag
from evrr_control.recording.mcap_bag import (
    BagFormatError,
    BagTopic,
    BagWriterError,
    McapBagWriter,
    message_definition,
    qos_to_dict,
    repair_bag,
    scan_mcap,
)
from evrr_control.recording.recorder import BagRecorder, CdrTemplate, serialize_for_bag
from evrr_msgs_py.drive import (
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
)
from evrr_msgs_py.jump import JumpCommand, JumpCommandKind, JumpPhase, JumpReport, PhaseTransition
from evrr_msgs_py.knee import ComVelocity, JointPower, KneeState
from evrr_msgs_py.sim import SimTruth
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from evrr_msgs_py import topics

REPO = Path(__file__).resolve().parents[1]
T0 = 1_750_000_000_000_000_000


def contract_messages():
    """One or more messages for every contract topic (the real rclpy classes)."""
    from diagnostic_msgs.msg import DiagnosticArray

    diag = DiagnosticArray(status=[DriveStatus(DriveState.FAULT, 0x0008, 0x2310, "over-current",
                                               "sim", True, T0).to_msg()])
    diag.header.stamp.sec = 7
    report = JumpReport(250.0, 15.0, 1500.0, 3000.0, -0.6, 0.25, 2.8, 0.63,
                        {"burst": 0.25, "flight": 0.5}, True, "")
    return [
        (topics.MOTOR_STATE, [MotorState(T0 + i * 1_000_000, 0.1 * i, 3.0 - i, 92.0 * i / 10)
                              .to_msg() for i in range(10)]),
        (topics.CURRENT_COMMAND, [CurrentCommand(T0 + i, -5.5 * i).to_msg() for i in range(4)]),
        (topics.DRIVE_STATUS, [DriveStatus(DriveState.OPERATION_ENABLED, 0x0237, 0, "", "sim",
                                           False, T0).to_msg()]),
        (topics.DRIVE_REQUEST, [DriveRequest(DriveRequestKind.ENABLE).to_msg()]),
        (topics.JUMP_COMMAND, [JumpCommand(JumpCommandKind.START).to_msg()]),
        (topics.JUMP_PHASE, [PhaseTransition(JumpPhase.BURST, JumpPhase.READY, "start", T0,
                                             -2.27).to_msg()]),
        (topics.KNEE_STATE, [KneeState(T0, -1.0, 2.5, 180.0).to_msg()]),
        (topics.JOINT_POWER, [JointPower(1234.5).to_msg()]),
        (topics.COM_VELOCITY, [ComVelocity(T0, 2.75).to_msg()]),
        (topics.JUMP_REPORT, [report.to_msg()]),
        (topics.SIM_TRUTH, [SimTruth(T0, -0.6, 20.0, 0.9, 2.8, 1.1, 0.0, False).to_msg()]),
        (topics.DIAGNOSTICS, [diag]),
    ]


def assert_same(ros, rb, where="msg"):
    """Field-by-field equality of an rclpy message and a rosbags message."""
    if hasattr(ros, "get_fields_and_field_types"):
        for name in ros.get_fields_and_field_types():
            assert_same(getattr(ros, name), getattr(rb, name), f"{where}.{name}")
    elif isinstance(ros, bytes):  # rclpy byte fields (DiagnosticStatus.level)
        assert ord(ros) == int(rb), where
    elif isinstance(ros, (list, tuple)) or hasattr(ros, "tolist"):
        ros_list = list(ros)
        rb_list = list(rb)
        assert len(ros_list) == len(rb_list), where
        for i, (a, b) in enumerate(zip(ros_list, rb_list, strict=True)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(ros, float):
        assert (math.isnan(ros) and math.isnan(rb)) or ros == rb, where
    else:
        assert ros == rb, where


def write_bag(bag_dir: Path, messages, **kwargs) -> dict[str, int]:
    writer = McapBagWriter(bag_dir, **kwargs).open()
    counts = {}
    t = T0
    for spec, msgs in messages:
        writer.add_topic(BagTopic.from_msg_type(spec.name, spec.msg_type, [spec.qos]))
        for m in msgs:
            t += 1000
            writer.write(spec.name, serialize_for_bag(m), t)
        counts[spec.name] = len(msgs)
    summary = writer.close()
    assert summary.counts() == counts
    return counts


def test_rosbags_reads_every_contract_message_back(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    messages = contract_messages()
    bag = tmp_path / "bag"
    counts = write_bag(bag, messages)
    store = get_typestore(Stores.ROS2_JAZZY)
    got: dict[str, list] = {}
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        for conn in reader.connections:
            spec = topics.BY_NAME[conn.topic]
            assert conn.msgtype == spec.type_name
            q = conn.ext.offered_qos_profiles[0]
            assert q.depth == spec.qos.depth
            assert q.reliability.name == spec.qos.reliability.name
            assert q.durability.name == spec.qos.durability.name
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
    for spec, msgs in messages:
        assert len(got[spec.name]) == len(msgs)
        for ros, rb in zip(msgs, got[spec.name], strict=True):
            assert_same(ros, rb, spec.name)
    # The contract classes decode the rosbags objects too (what the analysis relies on).
    states = [MotorState.from_msg(m) for m in got[topics.MOTOR_STATE.name]]
    assert [s.motor_angle for s in states] == pytest.approx([0.1 * i for i in range(10)])
    assert JumpReport.from_msg(got[topics.JUMP_REPORT.name][0]).estimated_height_m == 0.63


def test_rosbag2_layout_in_the_mcap_file_and_metadata_yaml(tmp_path):
    bag = tmp_path / "run7"
    counts = write_bag(bag, contract_messages(), custom_data={"evrr.note": "x"})
    mcap_path = bag / "run7_0.mcap"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run7_0.mcap"]
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == sum(counts.values())
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            text = schema.data.decode()
            if schema.name == "sensor_msgs/msg/JointState":
                assert text.startswith("std_msgs/Header header\nstring[] name\n")
                assert "=" * 80 + "\nMSG: std_msgs/Header\n" in text
                assert "=" * 80 + "\nMSG: builtin_interfaces/Time\nint32 sec\n" in text
            if schema.name == "diagnostic_msgs/msg/DiagnosticStatus":
                assert "byte ERROR=2" in text
        for ch in summary.channels.values():
            spec = topics.BY_NAME[ch.topic]
            assert ch.message_encoding == "cdr"
            assert summary.schemas[ch.schema_id].name == spec.type_name
            profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert profiles == [qos_to_dict(spec.qos)]
            assert profiles[0]["history"] == "keep_last"
            assert profiles[0]["reliability"] in ("reliable", "best_effort")
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        info = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
        assert info["message_count"] == sum(counts.values())
        assert records["evrr"] == {"evrr.note": "x"}
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap"
    assert doc["ros_distro"] == "jazzy"
    assert doc["relative_file_paths"] == ["run7_0.mcap"]
    assert doc["message_count"] == sum(counts.values())
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in doc["topics_with_message_count"]} == counts
    assert doc["files"][0]["message_count"] == sum(counts.values())
    assert doc["duration"]["nanoseconds"] == (sum(counts.values()) - 1) * 1000
    assert doc["custom_data"] == {"evrr.note": "x"}
    motor = next(t["topic_metadata"] for t in doc["topics_with_message_count"]
                 if t["topic_metadata"]["name"] == topics.MOTOR_STATE.name)
    assert motor["serialization_format"] == "cdr"
    assert motor["offered_qos_profiles"][0]["depth"] == topics.MOTOR_STATE.qos.depth


@pytest.mark.parametrize("pkg,typ", [("sensor_msgs", "JointState"),
                                     ("diagnostic_msgs", "DiagnosticArray")])
def test_type_hash_matches_the_installed_type_description(pkg, typ):
    desc = Path(sys.prefix) / "share" / pkg / "msg" / f"{typ}.json"
    if not desc.is_file():
        pytest.skip(f"{desc} not installed")
    expected = json.loads(desc.read_text())["type_hashes"][0]["hash_string"]
    assert message_definition(f"{pkg}/msg/{typ}").type_hash == expected


def test_locally_serialized_messages_are_exact_cdr():
    # rclpy's serialize_message leaves a garbage tail; serialize_for_bag gives what a
    # subscriber receives, and rclpy decodes it back to the same message.
    from rclpy.serialization import deserialize_message, serialize_message

    msg = CurrentCommand(T0, 2.0).to_msg()
    raw = serialize_message(msg)
    exact = serialize_for_bag(msg)
    assert len(exact) <= len(raw) and len(exact) % 4 == 0
    assert exact[:4] == raw[:4]
    back = deserialize_message(exact, type(msg))
    assert list(back.effort) == [2.0] and back.header.stamp == msg.header.stamp


def test_writer_rejects_bad_use(tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    with pytest.raises(BagWriterError, match="not empty"):
        McapBagWriter(tmp_path / "used").open()
    with pytest.raises(BagWriterError, match="chunk_size"):
        McapBagWriter(tmp_path / "b", chunk_size=10)
    w = McapBagWriter(tmp_path / "ok").open()
    with pytest.raises(BagWriterError, match="not added"):
        w.write("/nope", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagWriterError, match="typestore"):
        w.add_topic(BagTopic("/x", "nope_msgs/msg/Nothing"))
    w.add_topic(BagTopic("/a", "std_msgs/msg/String"))
    w.add_topic(BagTopic("/a", "std_msgs/msg/String"))  # idempotent
    with pytest.raises(BagWriterError, match="already recorded"):
        w.add_topic(BagTopic("/a", "std_msgs/msg/Float64"))
    assert w.close().message_count == 0
    assert w.close().message_count == 0  # closing twice is harmless


def test_full_queue_drops_and_counts(tmp_path):
    w = McapBagWriter(tmp_path / "q", queue_size=1).open()
    w.add_topic(BagTopic.from_msg_type("/s", topics.JOINT_POWER.msg_type))
    data = serialize_for_bag(JointPower(1.0).to_msg())
    accepted = sum(w.write("/s", data, T0 + i) for i in range(5000))
    summary = w.close()
    assert summary.dropped == 5000 - accepted
    assert summary.message_count == accepted
    assert summary.dropped > 0  # one slot cannot keep up with a tight loop


def test_scan_rejects_files_that_are_not_mcap(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello world, not a bag")
    with pytest.raises(BagFormatError, match="empty"):
        scan_mcap(tmp_path / "empty.mcap")
    with pytest.raises(BagFormatError, match="not an MCAP file"):
        scan_mcap(tmp_path / "text.mcap")
    with pytest.raises(BagFormatError, match=r"no \.mcap"):
        repair_bag(tmp_path / "missing")


def test_recorder_writes_the_wire_bytes_of_raw_subscriptions(ros_session, tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    node = ros_session.create_node("recorder_test")
    bag = tmp_path / "rec"
    recorder = BagRecorder(node, McapBagWriter(bag),
                           [topics.MOTOR_STATE, topics.JUMP_PHASE, topics.KNEE_STATE])
    pub_node = ros_session.create_node("publisher_test")
    pub = pub_node.create_publisher(topics.MOTOR_STATE.msg_type, topics.MOTOR_STATE.name,
                                    topics.MOTOR_STATE.qos)
    phase = pub_node.create_publisher(topics.JUMP_PHASE.msg_type, topics.JUMP_PHASE.name,
                                      topics.JUMP_PHASE.qos)
    phase.publish(PhaseTransition(JumpPhase.READY, JumpPhase.POSITIONING, "settled", T0).to_msg())
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    n = 500
    # Exact CDR bytes published raw (zeroed padding, as the stack's nodes publish): the bag
    # must hold these very bytes.
    sent = [serialize_for_bag(MotorState(T0 + i * 1_000_000, 0.01 * i, 1.0, float(i)).to_msg())
            for i in range(n)]
    for i, data in enumerate(sent):
        pub.publish(data)
        if i % 50 == 0:
            time.sleep(0.005)
    deadline = time.monotonic() + 10
    while recorder.tallies()[topics.MOTOR_STATE.name].received < n and time.monotonic() < deadline:
        time.sleep(0.02)
    summary = recorder.close()
    assert summary.counts()[topics.MOTOR_STATE.name] == n
    assert summary.counts()[topics.JUMP_PHASE.name] == 1  # latched, delivered late
    assert topics.KNEE_STATE.name not in summary.counts()  # nobody published it
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conn = next(c for c in reader.connections if c.topic == topics.MOTOR_STATE.name)
        raws = [bytes(raw) for _, _, raw in reader.messages([conn])]
        efforts = [store.deserialize_cdr(raw, conn.msgtype).effort[0] for raw in raws]
        qos = conn.ext.offered_qos_profiles[0]
    assert efforts == [float(i) for i in range(n)]
    assert raws == sent  # the wire bytes, untouched
    # The offered QoS is the publisher's as the ROS graph reports it (as rosbag2 records it):
    # reliability and durability as offered, liveliness resolved by DDS (the contract leaves
    # it 'system_default'); history and depth are not part of the discovery data.
    assert qos.reliability.name == "RELIABLE" and qos.durability.name == "VOLATILE"
    assert qos.liveliness.name == "AUTOMATIC"


WRITER_SCRIPT = textwrap.dedent("""
    import signal, sys, threading, time
    from evrr_control.recording.mcap_bag import BagTopic, McapBagWriter
    from evrr_control.recording.recorder import serialize_for_bag
    from evrr_msgs_py import topics
    from evrr_msgs_py.drive import MotorState

    bag, first = sys.argv[1], int(sys.argv[2])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    w = McapBagWriter(bag, chunk_size=16384, flush_period_s=0.1).open()
    spec = topics.MOTOR_STATE
    w.add_topic(BagTopic.from_msg_type(spec.name, spec.msg_type, [spec.qos]))
    T0 = 1_750_000_000_000_000_000
    def put(i):
        w.write(spec.name, serialize_for_bag(MotorState(T0 + i * 1000000, float(i), 0.0, 0.0)
                                             .to_msg()), T0 + i * 1000000)
    for i in range(first):
        put(i)
    while w.written < first:
        time.sleep(0.01)
    time.sleep(0.4)  # longer than the flush period: all of it is in finished chunks
    print("flushed", first, flush=True)
    i = first
    while not stop.is_set():
        put(i)
        i += 1
        if i % 200 == 0:
            time.sleep(0.002)
    s = w.close()
    print("closed", s.message_count, flush=True)
""")


def start_writer(tmp_path: Path, first: int) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "writer.py"
    script.write_text(WRITER_SCRIPT)
    bag = tmp_path / "crash"
    proc = subprocess.Popen([sys.executable, str(script), str(bag), str(first)],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    line = proc.stdout.readline()
    assert line.startswith("flushed"), line
    mcap_path = bag / "crash_0.mcap"
    size = mcap_path.stat().st_size
    deadline = time.monotonic() + 10
    while mcap_path.stat().st_size <= size and time.monotonic() < deadline:
        time.sleep(0.02)  # the second phase is writing chunks too
    return proc, bag


def test_sigkill_leaves_a_bag_readable_up_to_its_last_chunk(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    first = 3000
    proc, bag = start_writer(tmp_path, first)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    assert not (bag / "metadata.yaml").exists()

    scan = scan_mcap(bag / "crash_0.mcap")
    assert scan.truncated and not scan.complete
    values = [int(m.sequence) for m in scan.messages]
    assert len(values) >= first  # everything written before the pause survived
    assert values == list(range(len(values)))  # a prefix: no hole, no duplicate

    # Our reader takes the crashed directory as it is.
    read = read_bag(bag)
    states = [MotorState.from_msg(m) for _, m in read.get(topics.MOTOR_STATE.name)]
    assert [s.motor_angle for s in states] == [float(i) for i in range(len(values))]
    assert any("metadata.yaml missing" in p for p in read.problems)
    assert any("truncated" in p for p in read.problems)

    # rosbags needs metadata.yaml and the summary: repair_bag rewrites them.
    with pytest.raises(FileNotFoundError):
        Reader(bag)
    summary = repair_bag(bag).summary
    assert summary.message_count == len(values)
    assert (bag / "crash_0.mcap.truncated").exists()
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        angles = [store.deserialize_cdr(raw, c.msgtype).position[0]
                  for c, _, raw in reader.messages()]
    assert angles == [float(i) for i in range(len(values))]


def test_sigterm_closes_the_bag_cleanly(tmp_path):
    from rosbags.rosbag2 import Reader

    proc, bag = start_writer(tmp_path, 500)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0
    closed = int(out.split("closed")[1].split()[0])
    assert closed > 500
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["message_count"] == closed
    assert scan_mcap(bag / "crash_0.mcap").complete
    with Reader(bag) as reader:
        assert reader.message_count == closed
        assert sum(1 for _ in reader.messages()) == closed


@settings(max_examples=100, deadline=None)
@given(stamp=st.integers(min_value=0, max_value=(2**31 - 1) * 10**9 + 999_999_999),
       values=st.lists(st.floats(allow_nan=False, width=64), min_size=3, max_size=3))
def test_cdr_template_equals_a_full_serialization(stamp, values):
    knee = CdrTemplate(lambda s, v: KneeState(s, *v).to_msg(), 3)
    assert knee(stamp, values) == serialize_for_bag(KneeState(stamp, *values).to_msg())
    power = CdrTemplate(lambda s, v: JointPower(v[0]).to_msg(), 1, stamped=False)
    assert power(0, values[:1]) == serialize_for_bag(JointPower(values[0]).to_msg())


def test_cdr_template_refuses_a_variable_layout():
    from std_msgs.msg import String

    with pytest.raises(ValueError):
        CdrTemplate(lambda s, v: String(data=f"{v[0]}"), 1, stamped=False)
