"""evrr_topics (the installed console script) prints every contract topic with its standard
type, QoS, publisher and meaning; --json gives the same machine-readably."""

from __future__ import annotations

import importlib
import json
import subprocess
from pathlib import Path

import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rosbags.typesys import Stores, get_typestore

from evrr_msgs_py import topics
from tests.support.ros_processes import VENV_BIN, ros_env

EXE = VENV_BIN / "evrr_topics"


def run(*args: str, domain: int) -> subprocess.CompletedProcess:
    if not EXE.exists():
        pytest.fail(f"{EXE} missing: run ros2_ws/evrr setup")
    return subprocess.run([str(EXE), *args], capture_output=True, text=True, timeout=60,
                          env=ros_env(domain), cwd=Path("/"))


def expected_qos_words(spec: topics.TopicSpec) -> list[str]:
    reliability = {ReliabilityPolicy.RELIABLE: "reliable",
                   ReliabilityPolicy.BEST_EFFORT: "best_effort"}[spec.qos.reliability]
    durability = {DurabilityPolicy.VOLATILE: "volatile",
                  DurabilityPolicy.TRANSIENT_LOCAL: "transient_local"}[spec.qos.durability]
    return [reliability, durability, str(spec.qos.depth)]


def test_every_topic_is_printed_with_type_qos_and_meaning(ros_domain: int) -> None:
    result = run(domain=ros_domain)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    for spec in topics.ALL_TOPICS:
        row = [i for i, line in enumerate(lines) if line.split() and line.split()[0] == spec.name]
        assert len(row) == 1, f"{spec.name} printed {len(row)} times"
        line = lines[row[0]]
        assert spec.type_name in line and spec.publisher in line
        for word in expected_qos_words(spec):
            assert word in line, (spec.name, word, line)
        assert spec.description in lines[row[0] + 1]
    names = [line.split()[0] for line in lines if line.startswith("/")]
    assert names == [t.name for t in topics.ALL_TOPICS]


def test_json_output_lists_the_same_topics(ros_domain: int) -> None:
    result = run("--json", domain=ros_domain)
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert [r["topic"] for r in rows] == [t.name for t in topics.ALL_TOPICS]
    for row, spec in zip(rows, topics.ALL_TOPICS, strict=True):
        assert row["type"] == spec.type_name
        assert row["meaning"] == spec.description
        assert all(word in row["qos"] for word in expected_qos_words(spec))


def test_bad_argument_exits_nonzero_naming_it(ros_domain: int) -> None:
    result = run("--bogus", domain=ros_domain)
    assert result.returncode == 2
    assert "--bogus" in result.stderr


def test_type_names_are_real_standard_types() -> None:
    """Every printed type resolves to the message class used and is known to rosbags, so
    ROS tools and bag readers show every topic."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for spec in topics.ALL_TOPICS:
        pkg, kind, name = spec.type_name.split("/")
        assert kind == "msg"
        assert getattr(importlib.import_module(f"{pkg}.msg"), name) is spec.msg_type
        assert spec.type_name in store.types, spec.type_name


def test_topic_names_are_unique_and_valid() -> None:
    from rclpy.validate_full_topic_name import validate_full_topic_name

    names = [t.name for t in topics.ALL_TOPICS]
    assert len(set(names)) == len(names)
    for name in names:
        validate_full_topic_name(name)  # raises on an invalid ROS name
    with pytest.raises(KeyError, match="not a contract topic"):
        topics.spec("/evrr/nope")
