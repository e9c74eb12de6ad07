"""Topic level: two real rclpy processes on their own ROS domain exchange every contract type
at 1 kHz with no loss; latched topics reach a late subscriber; domains isolate tests.

Programs: tests/support/contract_pub.py and contract_sub.py (numbered samples of
tests/support/contract_traffic.py, compared one by one on the receiving side).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from evrr_msgs_py.jump import JumpPhase, PhaseTransition

from evrr_msgs_py import topics
from tests.support.contract_traffic import sample_value
from tests.support.ros_processes import DOMAINS, TopicProbe, wait_until

RATE_HZ = 1000
DURATION_S = 5
COUNT = RATE_HZ * DURATION_S


def _run_pair(node_process, tmp_path: Path, topic_arg: str, qos: str, executor: str,
              timeout: float = 90.0) -> tuple[dict, dict]:
    out = tmp_path / "received.json"
    sub = node_process(
        [sys.executable, "-m", "tests.support.contract_sub", "--topics", topic_arg,
         "--count", str(COUNT), "--qos", qos, "--executor", executor, "--out", str(out),
         "--timeout", str(timeout)], name="contract_sub",
    )
    assert sub.wait_for_output("READY", 30), sub.output()
    pub = node_process(
        [sys.executable, "-m", "tests.support.contract_pub", "--topics", topic_arg,
         "--rate", str(RATE_HZ), "--count", str(COUNT), "--qos", qos, "--linger", "0"],
        name="contract_pub",
    )
    sub_code = sub.wait(timeout + 30)
    pub_code = pub.wait(30)
    assert pub_code == 0, pub.output()
    done = json.loads(pub.output().split("DONE ", 1)[1].splitlines()[0])
    assert sub_code in (0, 1), sub.output()
    return json.loads(out.read_text()), done


def _assert_every_sample_arrived_in_order(received: dict, names: list[str], done: dict) -> None:
    assert done["sent"] == COUNT and done["acked"]
    # The publisher paces itself at 1 kHz: 5000 samples cannot take less than ~5 s (how much
    # longer they take is the machine's load: a figure for the benchmarks, not asserted here).
    assert done["elapsed_s"] >= DURATION_S * 0.98, done
    assert sorted(received) == sorted(names)
    for name in names:
        r = received[name]
        assert r["first_mismatch"] is None, (name, r)
        assert r["received"] == r["matching"] == COUNT, (name, r)
        # Spread over the run like the sending was: delivered while it ran, not at the end.
        assert r["span_s"] >= DURATION_S * 0.9, (name, r)


def test_every_contract_type_crosses_at_1khz_without_loss(node_process, tmp_path) -> None:
    """All 12 contract topics at once, each 1 kHz for 5 s, on reliable keep-all QoS
    (the contract's own depths are sized for their topic's rate, not for this stress)."""
    received, done = _run_pair(node_process, tmp_path, "all", "lossless", "events")
    _assert_every_sample_arrived_in_order(received, [t.name for t in topics.ALL_TOPICS], done)


# Whether the 1 kHz state topics lose samples on their contract QoS (reliable, keep last 1000:
# 1 s of slack) depends on how far a starved receiver falls behind, i.e. on the machine's load
# (a soak run at load ~7 lost some): a rate figure, measured by bench_transport (loss per
# executor on the contract QoS), not asserted here. What holds on any load is above: with a
# history that keeps all, every sample arrives, in order.


LATCHED_SAMPLES = 25


def test_latched_topics_reach_a_late_subscriber(node_process, ros_session) -> None:
    """drive_status / jump_phase (transient local, depth 10) and jump_report (depth 1) give a
    subscriber that joins after the fact the newest samples; a volatile topic gives nothing."""
    latched = [topics.DRIVE_STATUS, topics.JUMP_PHASE, topics.JUMP_REPORT]
    volatile = topics.DRIVE_REQUEST
    names = ",".join(t.name for t in [*latched, volatile])
    pub = node_process(
        [sys.executable, "-m", "tests.support.contract_pub", "--topics", names, "--qos",
         "contract", "--count", str(LATCHED_SAMPLES), "--subscribers", "0", "--linger", "60"],
        name="latched_pub",
    )
    assert pub.wait_for_output("DONE", 30), pub.output()
    node = ros_session.create_node("late_subscriber")
    probes = {t.name: TopicProbe(node, t) for t in [*latched, volatile]}
    for spec in latched:
        depth = spec.qos.depth
        expected = [sample_value(spec, n) for n in range(LATCHED_SAMPLES - depth, LATCHED_SAMPLES)]
        probe = probes[spec.name]
        assert probe.wait_count(depth, 15), (spec.name, probe.values())
        # Nothing more arrives than the history depth, and it is the newest, in order.
        assert not probe.wait_count(depth + 1, 0.5)
        assert probe.values() == expected, spec.name
    # Negative control: the volatile topic's samples were published before we joined.
    assert probes[volatile.name].received == []
    assert pub.running
    assert pub.stop() == 0, pub.output()


def test_a_process_on_another_domain_is_not_seen(node_process, tmp_path) -> None:
    """Each test's own ROS_DOMAIN_ID really isolates it: a publisher on another domain never
    matches our subscriber (so parallel tests cannot cross-talk)."""
    other_domain = DOMAINS.allocate()
    out = tmp_path / "received.json"
    sub = node_process(
        [sys.executable, "-m", "tests.support.contract_sub", "--topics",
         topics.MOTOR_STATE.name, "--count", "10", "--out", str(out), "--timeout", "30"],
        name="sub_here",
    )
    assert sub.wait_for_output("READY", 30)
    pub = node_process(
        [sys.executable, "-m", "tests.support.contract_pub", "--topics", topics.MOTOR_STATE.name,
         "--count", "10", "--match-timeout", "3", "--linger", "0"],
        name="pub_elsewhere", domain_id=other_domain,
    )
    assert pub.wait(30) == 1
    assert "no subscriber matched" in pub.output()
    assert sub.running
    assert sub.stop() == 1  # ended by SIGINT, incomplete
    assert wait_until(out.exists, 5)
    assert json.loads(out.read_text())[topics.MOTOR_STATE.name]["received"] == 0


def test_raw_received_bytes_decode_in_rosbags_exactly(ros_session) -> None:
    """What a recorder takes from a raw subscription is exact CDR that rosbags reads as is
    (unlike rclpy.serialization.serialize_message, whose buffer can carry surplus bytes, see
    test_contract_roundtrip), for every contract topic."""
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import Stores, get_typestore

    from tests.support.contract_traffic import decode, sample_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    node = ros_session.create_node("raw_recorder")
    raw: dict[str, list[bytes]] = {t.name: [] for t in topics.ALL_TOPICS}
    for spec in topics.ALL_TOPICS:
        node.create_subscription(spec.msg_type, spec.name, raw[spec.name].append,
                                 spec.qos, raw=True)
    sender = ros_session.create_node("raw_sender")
    pubs = [(spec, sender.create_publisher(spec.msg_type, spec.name, spec.qos))
            for spec in topics.ALL_TOPICS]
    assert wait_until(lambda: all(p.get_subscription_count() for _, p in pubs), 10)
    for spec, pub in pubs:
        pub.publish(sample_msg(spec, 7))
    assert wait_until(lambda: all(raw.values()), 10), {k: len(v) for k, v in raw.items()}
    for spec in topics.ALL_TOPICS:
        decoded = store.deserialize_cdr(raw[spec.name][0], spec.type_name)  # strict size check
        reserialized = store.serialize_cdr(decoded, spec.type_name)
        assert len(reserialized) == len(raw[spec.name][0]), spec.name
        msg = deserialize_message(raw[spec.name][0], spec.msg_type)
        assert decode(spec, msg) == decode(spec, sample_msg(spec, 7)), spec.name


def test_domain_allocator_stays_in_range_and_skips_what_others_lease(tmp_path,
                                                                    monkeypatch) -> None:
    from evrr_msgs_py.domain_lease import LOCK_DIR_VAR, try_lease

    monkeypatch.setenv(LOCK_DIR_VAR, str(tmp_path))  # apart from this run's own leases

    from tests.support.ros_processes import DomainAllocator

    alloc = DomainAllocator(190, 3)
    other = try_lease(191)  # as another test run or an evrr_jump job would hold it
    assert other is not None
    try:
        # Round robin over the range, 191 skipped; an id repeats only after a full round.
        assert [alloc.allocate() for _ in range(4)] == [190, 192, 190, 192]
        assert DomainAllocator(191, 1)._next == 0
        with pytest.raises(RuntimeError, match="all 1 test ROS domain ids from 191"):
            DomainAllocator(191, 1).allocate()
    finally:
        other.release()
    with pytest.raises(ValueError, match=r"0\.\.232"):
        DomainAllocator(230, 4)
    assert DomainAllocator.from_env({"EVRR_TEST_DOMAIN_BASE": "60"}).count == 199 - 60 + 1


def test_a_probe_reports_a_message_that_breaks_the_contract(ros_session) -> None:
    """A malformed message fails the waiting test with its cause, and the session's spin
    thread keeps serving the other probes (an escaping callback exception would end it)."""
    node = ros_session.create_node("probe_contract_check")
    motor = TopicProbe(node, topics.MOTOR_STATE)
    phase = TopicProbe(node, topics.JUMP_PHASE)
    pub = node.create_publisher(topics.MOTOR_STATE.msg_type, topics.MOTOR_STATE.name,
                                topics.MOTOR_STATE.qos)
    assert wait_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    bad = topics.MOTOR_STATE.msg_type()
    bad.position = [1.0, 2.0]  # the contract's MotorState holds exactly one joint
    pub.publish(bad)
    with pytest.raises(AssertionError, match=r"MotorState\.position must hold exactly one value"):
        motor.wait_count(1, timeout=10.0)
    assert not motor.received
    # The spin thread survived: another probe still receives.
    latched = node.create_publisher(topics.JUMP_PHASE.msg_type, topics.JUMP_PHASE.name,
                                    topics.JUMP_PHASE.qos)
    latched.publish(PhaseTransition(JumpPhase.IDLE, JumpPhase.IDLE, "probe check", 1).to_msg())
    assert phase.wait_count(1, timeout=10.0)
