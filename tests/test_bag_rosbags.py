"""Our bags against rosbags' own: the metadata our writer produces equals what rosbags' Writer
writes for the same topics, QoS and messages, and every QoS profile we dump is parsed back by
rosbags (its Reader, parse_qos) into the same profile, in a clean bag, a crashed one and a
repaired one. The QoS oracle here (expected_qos) is independent of the adapter under test."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from evrr_control.analysis.bag_reader import read_bag, read_raw
from evrr_control.recording.mcap_bag import (
    BagTopic,
    McapBagWriter,
    offered_qos_of,
    qos_profiles_yaml,
    qos_to_dict,
    repair_bag,
    rosbags_qos,
)
from evrr_control.recording.recorder import serialize_for_bag
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase, PhaseTransition
from evrr_msgs_py.knee import JointPower
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rclpy.duration import Duration, Infinite
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as RbTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, get_typestore

from evrr_msgs_py import topics

T0 = 1_750_000_000_000_000_000
STORE = get_typestore(Stores.ROS2_JAZZY)


def expected_qos(p: QoSProfile) -> Qos:
    """What rosbags must make of an rclpy profile: the same policies by name, the durations
    split into sec/nsec (negative ones as 0, our rule)."""
    def t(d: Duration) -> RbTime:
        return RbTime(*divmod(max(d.nanoseconds, 0), 1_000_000_000))

    return Qos(QosHistory[p.history.name], p.depth, QosReliability[p.reliability.name],
               QosDurability[p.durability.name], t(p.deadline), t(p.lifespan),
               QosLiveliness[p.liveliness.name], t(p.liveliness_lease_duration),
               p.avoid_ros_namespace_conventions)


# A topic per contract QoS, one offered twice, one with no QoS (as the rosbags writer allows).
EXTRA = "/evrr_test/no_qos"
DUAL = "/evrr_test/two_offers"


def topic_plan() -> list[tuple[str, str, list[QoSProfile]]]:
    plan = [(s.name, s.type_name, [s.qos]) for s in topics.ALL_TOPICS]
    plan.append((DUAL, "std_msgs/msg/String",
                 [qos_profile_sensor_data, QoSProfile(depth=3, deadline=Infinite)]))
    plan.append((EXTRA, "std_msgs/msg/String", []))
    return plan


def string_cdr(text: str) -> bytes:
    return bytes(STORE.serialize_cdr(STORE.types["std_msgs/msg/String"](data=text),
                                     "std_msgs/msg/String"))


def plan_messages() -> list[tuple[str, int, bytes]]:
    """(topic, log time, CDR) in time order, over several topics; some topics get none."""
    out: list[tuple[str, int, bytes]] = []
    t = T0
    for i in range(20):
        t += 1_000_000
        out.append((topics.MOTOR_STATE.name, t, serialize_for_bag(
            MotorState(t, 0.1 * i, 1.0, float(i)).to_msg())))
        if i % 5 == 0:
            out.append((topics.JOINT_POWER.name, t + 7, serialize_for_bag(
                JointPower(10.0 * i).to_msg())))
            out.append((DUAL, t + 9, string_cdr(f"d{i}")))
    out.append((topics.JUMP_PHASE.name, t + 100, serialize_for_bag(PhaseTransition(
        JumpPhase.BURST, JumpPhase.READY, "start", t, -2.0).to_msg())))
    out.append((EXTRA, t + 200, string_cdr("last")))
    return out


CUSTOM = {"evrr.note": "same", "evrr.clock": "wall"}


def write_ours(bag: Path) -> None:
    w = McapBagWriter(bag, custom_data=CUSTOM).open()
    for name, type_name, qos in topic_plan():
        w.add_topic(BagTopic(name, type_name, tuple(qos_to_dict(q) for q in qos)))
    for topic, t, data in plan_messages():
        w.write(topic, data, t)
    w.close()


def write_rosbags(bag: Path) -> None:
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    for k, v in CUSTOM.items():
        w.set_custom_data(k, v)
    w.open()
    conns = {name: w.add_connection(name, type_name, typestore=STORE,
                                    offered_qos_profiles=[expected_qos(q) for q in qos])
             for name, type_name, qos in topic_plan()}
    for topic, t, data in plan_messages():
        w.write(conns[topic], t, data)
    w.close()


def mcap_layout(path: Path) -> tuple[dict, dict, dict]:
    """(schemas by name, channel 'offered_qos_profiles' text by topic, metadata records)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: (s.encoding, s.data) for s in summary.schemas.values()}
        qos = {c.topic: c.metadata["offered_qos_profiles"] for c in summary.channels.values()}
        records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return schemas, qos, records


# What we write differently from rosbags' Writer, on purpose (as rosbag2 itself writes it).
OUR_DIFFERENCES = {"ros_distro": ("jazzy", "rosbags"),
                   "relative_file_paths": (["bag_0.mcap"], ["bag.mcap"])}


def assert_information_equal(ours: dict[str, Any], theirs: dict[str, Any]) -> None:
    assert set(ours) == set(theirs)
    for key, (mine, rosbags) in OUR_DIFFERENCES.items():
        assert (ours[key], theirs[key]) == (mine, rosbags), key
    for key in set(theirs) - set(OUR_DIFFERENCES) - {"files", "topics_with_message_count"}:
        assert ours[key] == theirs[key], key
    assert len(ours["files"]) == len(theirs["files"]) == 1
    assert ours["files"][0] == {**theirs["files"][0], "path": "bag_0.mcap"}
    assert len(ours["topics_with_message_count"]) == len(theirs["topics_with_message_count"])
    for mine, rosbags in zip(ours["topics_with_message_count"],
                             theirs["topics_with_message_count"], strict=True):
        name = rosbags["topic_metadata"]["name"]
        assert mine["message_count"] == rosbags["message_count"], name
        assert set(mine["topic_metadata"]) == set(rosbags["topic_metadata"]), name
        for field, value in rosbags["topic_metadata"].items():
            assert mine["topic_metadata"][field] == value, (name, field)


def test_metadata_equals_what_rosbags_writer_writes(tmp_path):
    ours, theirs = tmp_path / "ours" / "bag", tmp_path / "rosbags" / "bag"
    write_ours(ours)
    write_rosbags(theirs)

    # metadata.yaml, field by field
    mine = yaml.safe_load((ours / "metadata.yaml").read_text())
    rosbags = yaml.safe_load((theirs / "metadata.yaml").read_text())
    assert set(mine) == set(rosbags) == {"rosbag2_bagfile_information"}
    assert_information_equal(mine["rosbag2_bagfile_information"],
                             rosbags["rosbag2_bagfile_information"])
    # ... and the same information in the file's 'rosbag2' record
    my_schemas, my_qos, my_records = mcap_layout(ours / "bag_0.mcap")
    rb_schemas, rb_qos, rb_records = mcap_layout(theirs / "bag.mcap")
    assert_information_equal(yaml.safe_load(my_records["rosbag2"]["serialized_metadata"]),
                             yaml.safe_load(rb_records["rosbag2"]["serialized_metadata"]))
    # The channels' QoS text reads the same (rosbags' YAML orders keys, ours keeps v9 order),
    # '[]' for a topic offered nothing, and the schemas are the same definitions.
    assert set(my_qos) == set(rb_qos)
    for topic, text in rb_qos.items():
        assert yaml.safe_load(my_qos[topic]) == yaml.safe_load(text), topic
        assert parse_qos(my_qos[topic]) == parse_qos(text), topic
    assert my_qos[EXTRA] == rb_qos[EXTRA] == "[]"
    assert my_schemas == {name: ("ros2msg", data) for name, (_, data) in rb_schemas.items()}

    # rosbags' Reader sees the same bag in both.
    with Reader(ours) as a, Reader(theirs) as b:
        for x, y in zip(a.connections, b.connections, strict=True):
            assert (x.topic, x.msgtype, x.digest, x.msgcount, x.ext, x.msgdef) == \
                   (y.topic, y.msgtype, y.digest, y.msgcount, y.ext, y.msgdef)
        assert (a.message_count, a.start_time, a.end_time, a.duration) == \
               (b.message_count, b.start_time, b.end_time, b.duration)
        assert a.storage.metadata.custom == b.storage.metadata.custom == CUSTOM
        assert [(c.topic, t, bytes(d)) for c, t, d in a.messages()] == \
               [(c.topic, t, bytes(d)) for c, t, d in b.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles for c in a.connections}
    assert qos[DUAL] == [expected_qos(qos_profile_sensor_data),
                         expected_qos(QoSProfile(depth=3, deadline=Infinite))]
    assert qos[EXTRA] == []


durations = st.one_of(st.integers(min_value=-10**12, max_value=2**63 - 1),
                      st.sampled_from([0, 1, 999_999_999, 10**9, 2**63 - 1]))


@st.composite
def qos_profiles(draw) -> QoSProfile:
    return QoSProfile(
        history=draw(st.sampled_from(list(HistoryPolicy))),
        depth=draw(st.integers(min_value=0, max_value=2**32 - 1)),
        reliability=draw(st.sampled_from(list(ReliabilityPolicy))),
        durability=draw(st.sampled_from(list(DurabilityPolicy))),
        deadline=Duration(nanoseconds=draw(durations)),
        lifespan=Duration(nanoseconds=draw(durations)),
        liveliness=draw(st.sampled_from(list(LivelinessPolicy))),
        liveliness_lease_duration=Duration(nanoseconds=draw(durations)),
        avoid_ros_namespace_conventions=draw(st.booleans()),
    )


# rclpy warns of KEEP_LAST with depth 0; the graph reports such offers, so they are drawn too.
@pytest.mark.filterwarnings("ignore:A zero depth with KEEP_LAST")
@settings(max_examples=300, deadline=None)
@given(profile=qos_profiles())
def test_qos_dump_parses_back_through_rosbags(profile):
    expected = expected_qos(profile)
    assert rosbags_qos(profile) == expected
    dumped = qos_to_dict(profile)
    assert dumped == dump_qos_v9([expected])[0]  # what rosbags' Writer puts in metadata.yaml
    text = qos_profiles_yaml([dumped])  # what we put in the channel
    assert parse_qos(text) == [expected]  # rosbags' Reader: the channel ...
    assert parse_qos([dumped]) == [expected]  # ... and metadata.yaml
    assert offered_qos_of(text) == offered_qos_of([dumped]) == [dumped]


@pytest.mark.filterwarnings("ignore:A zero depth with KEEP_LAST")
@settings(max_examples=25, deadline=None)
@given(profiles=st.lists(qos_profiles(), max_size=3))
def test_qos_round_trips_through_our_bags(profiles):
    """Clean bag (rosbags Reader, our reader), crashed bag (scan) and repaired bag alike."""
    expected = [expected_qos(p) for p in profiles]
    dumped = [qos_to_dict(p) for p in profiles]
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        w = McapBagWriter(bag).open()
        w.add_topic(BagTopic.from_msg_type("/q", topics.JOINT_POWER.msg_type, profiles))
        w.write("/q", serialize_for_bag(JointPower(1.0).to_msg()), T0)
        w.close()
        with Reader(bag) as reader:
            assert reader.connections[0].ext.offered_qos_profiles == expected
        assert read_raw(bag).topics["/q"].offered_qos == dumped
        (bag / "metadata.yaml").unlink()  # as after a crash between the footer and it
        assert read_raw(bag).topics["/q"].offered_qos == dumped  # the channel's copy
        assert repair_bag(bag).action == "metadata"  # rewritten from the channel's copy
        with Reader(bag) as reader:
            assert reader.connections[0].ext.offered_qos_profiles == expected


def test_a_v8_bag_reads_and_repairs_in_the_v9_form(tmp_path):
    """rosbag2 version 8 stores the policies as numbers: we read (and repair) them as v9."""
    profile = topics.MOTOR_STATE.qos
    bag = tmp_path / "old"
    w = Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conn = w.add_connection("/m", "std_msgs/msg/String", typestore=STORE,
                            offered_qos_profiles=[expected_qos(profile)])
    w.write(conn, T0, string_cdr("x"))
    w.close()
    _, qos, _ = mcap_layout(bag / "old.mcap")
    assert yaml.safe_load(qos["/m"])[0]["history"] == 1  # v8: a number
    assert read_raw(bag).topics["/m"].offered_qos == [qos_to_dict(profile)]
    (bag / "metadata.yaml").unlink()
    assert read_raw(bag).topics["/m"].offered_qos == [qos_to_dict(profile)]
    repair_bag(bag)
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["version"] == 9
    assert doc["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"] == \
        [qos_to_dict(profile)]
    with Reader(bag) as reader:
        assert reader.connections[0].ext.offered_qos_profiles == [expected_qos(profile)]


@pytest.mark.parametrize("text", ["not: [closed", "- {history: keep_last}", "7", "just text"])
def test_qos_rosbags_cannot_parse_is_dropped(text):
    assert offered_qos_of(text) == []


def test_a_type_the_typestore_lacks_is_read_from_the_bag_schema(tmp_path):
    """The schema text (root definition + 'MSG: pkg/Type' sections) registers the type."""
    from rosbags.typesys import get_types_from_msg

    own = get_typestore(Stores.ROS2_JAZZY)
    own.register(get_types_from_msg("float64 x\nint32[] ys\n", "evrr_test/msg/Inner"))
    own.register(get_types_from_msg("std_msgs/Header header\nevrr_test/Inner inner\n"
                                    "string label\n", "evrr_test/msg/Thing"))
    msgdef, _ = own.generate_msgdef("evrr_test/msg/Thing", ros_version=2)
    assert "\nMSG: evrr_test/Inner\n" in msgdef and "\nMSG: std_msgs/Header\n" in msgdef
    types = own.types
    things = [types["evrr_test/msg/Thing"](
        types["std_msgs/msg/Header"](types["builtin_interfaces/msg/Time"](i, 5), "f"),
        types["evrr_test/msg/Inner"](0.5 * i, np.array([i, -i], dtype=np.int32)),
        f"n{i}") for i in range(3)]
    bag = tmp_path / "foreign"
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conn = w.add_connection("/thing", "evrr_test/msg/Thing", msgdef=msgdef,
                            rihs01=own.hash_rihs01("evrr_test/msg/Thing"))
    for i, m in enumerate(things):
        w.write(conn, T0 + i, bytes(own.serialize_cdr(m, "evrr_test/msg/Thing")))
    w.close()
    for _ in ("rosbags reader", "scan"):
        got = read_bag(bag)
        assert not [p for p in got.problems if "thing" in p.lower()], got.problems
        msgs = [m for _, m in got.get("/thing")]
        assert [(m.label, m.inner.x, list(m.inner.ys), m.header.stamp.sec) for m in msgs] == \
               [(f"n{i}", 0.5 * i, [i, -i], i) for i in range(3)]
        (bag / "metadata.yaml").unlink(missing_ok=True)  # the second pass scans the .mcap
