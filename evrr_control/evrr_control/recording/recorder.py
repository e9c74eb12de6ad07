"""Record contract topics into a rosbag2 MCAP bag: raw subscriptions, no re-serialisation.

Every topic is subscribed with raw=True (the callback gets the CDR bytes as they came off the
wire) on its contract QoS, the history depth raised to `depth_floor` so a writer thread that
briefly lags does not cost samples. A topic's channel is created on its first message, with
the QoS its publishers actually offer (ROS graph) as 'offered_qos_profiles', falling back to
the contract QoS; topics nobody published are therefore absent from the bag, as in rosbag2.
The callbacks only hand bytes to the writer's queue; the disk is the writer thread's business.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

from evrr_msgs_py.topics import ALL_TOPICS, TopicSpec
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message

from .mcap_bag import BagSummary, BagTopic, McapBagWriter, exact_cdr, qos_to_dict, type_name_of

DEFAULT_DEPTH_FLOOR = 1000


def serialize_for_bag(msg) -> bytes:
    """CDR of a locally built rclpy message, as a subscriber would receive it (see exact_cdr:
    rclpy's serialize_message alone leaves an uninitialised tail)."""
    return exact_cdr(serialize_message(msg), type_name_of(type(msg)))


class FixedLayoutSerializer:
    """serialize_message cut to the exact CDR size, for a message type whose instances all
    have one size (fixed strings and array lengths, e.g. the monitor's 1 kHz outputs):
    a few microseconds instead of serialize_for_bag's re-encoding."""

    def __init__(self, template) -> None:
        self.size = len(serialize_for_bag(template))

    def __call__(self, msg) -> bytes:
        return serialize_message(msg)[: self.size]


def recording_qos(contract: QoSProfile, depth_floor: int = DEFAULT_DEPTH_FLOOR) -> QoSProfile:
    """The contract QoS (reliability, durability: compatible with every contract publisher)
    with a deeper history for the recorder's subscription."""
    return QoSProfile(
        history=contract.history,
        depth=max(int(contract.depth), depth_floor),
        reliability=contract.reliability,
        durability=contract.durability,
    )


@dataclass
class TopicTally:
    received: int = 0
    queued: int = 0
    first_ns: int = 0
    last_ns: int = 0


class _RawTopic:
    """The raw callback of one topic; rclpy picks the call form from the signature."""

    def __init__(self, recorder: BagRecorder, spec: TopicSpec) -> None:
        self.recorder = recorder
        self.spec = spec
        self.tally = TopicTally()
        self.announced = False

    def __call__(self, data: bytes) -> None:
        self.recorder._on_raw(self, data, None)


class _RawTopicWithInfo(_RawTopic):
    """Takes the rmw message info too: receive and source timestamps from the middleware.
    (rclpy 7.1's EventsExecutor fails on such callbacks, hence the plain variant.)"""

    def __call__(self, data: bytes, info: dict) -> None:  # type: ignore[override]
        self.recorder._on_raw(self, data, info)


class BagRecorder:
    """Subscribes `topics` raw on `node` and feeds `writer` (opened by the caller or here).

    message_info=True takes log/publish times from the middleware's receive/source
    timestamps (needs an executor that supports it: single or multi); otherwise the log time
    is the callback's system time and publish time equals it.
    """

    def __init__(self, node: Node, writer: McapBagWriter,
                 topics: Iterable[TopicSpec] = ALL_TOPICS,
                 depth_floor: int = DEFAULT_DEPTH_FLOOR, message_info: bool = False) -> None:
        self.node = node
        self.writer = writer
        if not writer.is_open:
            writer.open()
        self._topics: dict[str, _RawTopic] = {}
        self._subscriptions = []
        for spec in topics:
            handler = (_RawTopicWithInfo if message_info else _RawTopic)(self, spec)
            self._topics[spec.name] = handler
            self._subscriptions.append(node.create_subscription(
                spec.msg_type, spec.name, handler, recording_qos(spec.qos, depth_floor),
                raw=True))
        self._closed: BagSummary | None = None

    @property
    def bag_dir(self):
        return self.writer.bag_dir

    def tallies(self) -> dict[str, TopicTally]:
        return {name: h.tally for name, h in self._topics.items()}

    @property
    def received(self) -> int:
        return sum(h.tally.received for h in self._topics.values())

    def _offered_qos(self, spec: TopicSpec) -> list:
        try:
            infos = self.node.get_publishers_info_by_topic(spec.name)
        except Exception:  # graph query failed: the contract is the offered QoS by design
            infos = []
        profiles = [qos_to_dict(i.qos_profile) for i in infos if i.qos_profile is not None]
        return profiles or [qos_to_dict(spec.qos)]

    def _on_raw(self, handler: _RawTopic, data: bytes, info: dict | None) -> None:
        if self._closed is not None:
            return
        spec = handler.spec
        now = time.time_ns()
        recv = int(info.get("received_timestamp", 0)) if info else 0
        sent = int(info.get("source_timestamp", 0)) if info else 0
        log_ns = recv or now
        if not handler.announced:
            self.writer.add_topic(BagTopic(spec.name, type_name_of(spec.msg_type),
                                           tuple(self._offered_qos(spec))))
            handler.announced = True
        tally = handler.tally
        tally.received += 1
        if not tally.first_ns:
            tally.first_ns = log_ns
        tally.last_ns = log_ns
        if self.writer.write(spec.name, data, log_ns, sent or log_ns):
            tally.queued += 1

    def record(self, spec: TopicSpec, data: bytes, log_time_ns: int | None = None) -> bool:
        """Write a message that did not come through a subscription (e.g. at shutdown)."""
        if self._closed is not None:
            return False
        if not self.writer.has_topic(spec.name):
            self.writer.add_topic(BagTopic(spec.name, type_name_of(spec.msg_type),
                                           (qos_to_dict(spec.qos),)))
            handler = self._topics.get(spec.name)
            if handler is not None:
                handler.announced = True
        return self.writer.write(spec.name, data, log_time_ns or time.time_ns())

    def close(self) -> BagSummary:
        if self._closed is None:
            for sub in self._subscriptions:
                self.node.destroy_subscription(sub)
            self._subscriptions.clear()
            self._closed = self.writer.close()
        return self._closed
