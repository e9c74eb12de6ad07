"""Read a rosbag2 bag (ours or any rosbag2 MCAP/sqlite3 bag) with the independent `rosbags`
library, and tolerate what a crash leaves behind.

Accepted paths: a bag directory with metadata.yaml (rosbags.rosbag2.Reader); a bag directory
without metadata.yaml or whose .mcap has no footer (the recorder was killed): the .mcap is
scanned record by record up to its last complete chunk; a bare .mcap file. Messages are
deserialized with the rosbags ROS 2 Jazzy typestore (types the bag defines that the store
lacks are registered from the bag's own ros2msg schema text). Anything that is not a bag
raises BagReadError with a message naming the path and the problem; a readable bag that is
incomplete lists that in Bag.problems.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..recording.mcap_bag import (
    METADATA_FILE,
    BagFormatError,
    custom_data_of,
    find_mcap_files,
    offered_qos_of,
    scan_mcap,
)


class BagReadError(ValueError):
    """The path is not a readable bag (missing, not a bag, unreadable storage)."""


@dataclass
class RawMessage:
    topic: str
    log_time_ns: int
    data: bytes


@dataclass
class TopicInfo:
    name: str
    type_name: str
    count: int
    offered_qos: list[dict[str, Any]] = field(default_factory=list)  # rosbag2 v9 form
    msgdef: str = ""


@dataclass
class RawBag:
    """A bag's topics and its serialized messages in log-time order."""

    path: Path
    source: str  # how it was read
    topics: dict[str, TopicInfo]
    messages: list[RawMessage]
    complete: bool  # closed cleanly (footer/summary present)
    problems: list[str] = field(default_factory=list)
    custom_data: dict[str, str] = field(default_factory=dict)

    def count(self, topic: str) -> int:
        info = self.topics.get(topic)
        return info.count if info else 0


@dataclass
class Bag:
    """A RawBag with the messages deserialized (rosbags message objects)."""

    raw: RawBag
    messages: dict[str, list[tuple[int, Any]]]  # topic -> [(log_time_ns, msg)]

    @property
    def path(self) -> Path:
        return self.raw.path

    @property
    def problems(self) -> list[str]:
        return self.raw.problems

    def get(self, topic: str) -> list[tuple[int, Any]]:
        return self.messages.get(topic, [])


# --------------------------------------------------------------------------- raw access
def _read_with_rosbags(path: Path, topics: set[str] | None) -> RawBag:
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.metadata import dump_qos_v9

    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError, KeyError, TypeError, ValueError) as exc:
        raise BagReadError(f"{path}: {exc}") from exc
    try:
        infos: dict[str, TopicInfo] = {}
        for c in reader.connections:
            info = infos.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, 0))
            info.count += c.msgcount
            ext = getattr(c, "ext", None)
            info.offered_qos = [dict(q) for q in dump_qos_v9(
                list(getattr(ext, "offered_qos_profiles", [])))]
            info.msgdef = getattr(getattr(c, "msgdef", None), "data", "") or info.msgdef
        wanted = [c for c in reader.connections if topics is None or c.topic in topics]
        messages = [RawMessage(c.topic, t, bytes(d)) for c, t, d in reader.messages(wanted)]
        storage_meta = getattr(getattr(reader, "storage", None), "metadata", None)
        custom = dict(getattr(storage_meta, "custom", None) or {})
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        raise BagReadError(f"{path}: cannot read messages: {exc}") from exc
    finally:
        reader.close()
    messages.sort(key=lambda m: m.log_time_ns)
    return RawBag(path, "rosbag2 (rosbags reader)", infos, messages, True, [], custom)


def _read_by_scan(files: list[Path], topics: set[str] | None, reason: str) -> RawBag:
    problems = [reason] if reason else []
    infos: dict[str, TopicInfo] = {}
    messages: list[RawMessage] = []
    custom: dict[str, str] = {}
    complete = True
    for f in files:
        try:
            scan = scan_mcap(f)
        except BagFormatError as exc:
            raise BagReadError(str(exc)) from exc
        if scan.header is not None and scan.header.profile != "ros2":
            problems.append(f"{f.name}: MCAP profile {scan.header.profile!r}, not 'ros2'")
        if scan.truncated:
            complete = False
            problems.append(f"{f.name} truncated: {scan.problem}; read {len(scan.messages)} "
                            "messages up to the last complete chunk")
        custom.update(custom_data_of(scan))
        for ch in scan.channels.values():
            schema = scan.schemas.get(ch.schema_id)
            infos.setdefault(ch.topic, TopicInfo(
                ch.topic, schema.name if schema else "", 0,
                [dict(q) for q in offered_qos_of(ch.metadata.get("offered_qos_profiles", ""))],
                schema.data.decode(errors="replace") if schema else ""))
            if ch.message_encoding != "cdr":
                problems.append(f"topic {ch.topic}: encoding {ch.message_encoding!r} skipped")
        by_id = {cid: ch.topic for cid, ch in scan.channels.items()
                 if ch.message_encoding == "cdr"}
        for m in scan.messages:
            topic = by_id.get(m.channel_id)
            if topic is None:
                continue
            infos[topic].count += 1
            if topics is None or topic in topics:
                messages.append(RawMessage(topic, m.log_time, bytes(m.data)))
    messages.sort(key=lambda m: m.log_time_ns)
    source = "MCAP scan" + (" (truncated)" if not complete else "")
    return RawBag(files[0] if len(files) == 1 else files[0].parent, source, infos, messages,
                  complete, problems, custom)


def read_raw(path: str | Path, topics: Iterable[str] | None = None) -> RawBag:
    """The bag's topics and serialized messages, however it was left on disk."""
    path = Path(path)
    wanted = set(topics) if topics is not None else None
    if not path.exists():
        raise BagReadError(f"{path}: no such file or directory")
    if path.is_dir():
        mcaps = find_mcap_files(path)
        if (path / METADATA_FILE).is_file():
            try:
                bag = _read_with_rosbags(path, wanted)
                bag.path = path
                return bag
            except BagReadError as exc:
                if not mcaps:
                    raise
                return _read_by_scan(mcaps, wanted, f"rosbags reader failed ({exc}); "
                                     "read the .mcap directly")
        if not mcaps:
            raise BagReadError(f"{path}: not a rosbag2 bag (no {METADATA_FILE} and no .mcap file)")
        bag = _read_by_scan(mcaps, wanted, f"{METADATA_FILE} missing (the recording did not "
                            "close cleanly): read the .mcap directly")
        bag.path = path
        return bag
    with open(path, "rb") as f:
        magic = f.read(8)
    if path.suffix == ".mcap" or magic == b"\x89MCAP0\r\n":
        return _read_by_scan([path], wanted, "")
    raise BagReadError(f"{path}: not a bag (neither a rosbag2 directory nor an MCAP file)")


# --------------------------------------------------------------------------- deserialization
def _typestore_for(raw: RawBag):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for info in raw.topics.values():
        if info.type_name in store.fielddefs or not info.msgdef:
            continue
        try:
            # rosbags parses the whole schema text: the root definition and every
            # '=' * 80 / 'MSG: pkg/Type' section after it.
            store.register(get_types_from_msg(info.msgdef, info.type_name))
        except Exception as exc:  # a definition rosbags cannot parse: its topic is skipped
            raw.problems.append(f"topic {info.name}: type {info.type_name} not readable ({exc})")
    return store


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Bag:
    """Read and deserialize a bag (only `topics`, if given)."""
    raw = read_raw(path, topics)
    store = _typestore_for(raw)
    out: dict[str, list[tuple[int, Any]]] = {}
    failed: dict[str, int] = {}
    for m in raw.messages:
        info = raw.topics.get(m.topic)
        if info is None or info.type_name not in store.fielddefs:
            failed[m.topic] = failed.get(m.topic, 0) + 1
            continue
        try:
            msg = store.deserialize_cdr(m.data, info.type_name)
        except Exception:  # a corrupt message: count it, keep the rest
            failed[m.topic] = failed.get(m.topic, 0) + 1
            continue
        out.setdefault(m.topic, []).append((m.log_time_ns, msg))
    for topic, n in failed.items():
        raw.problems.append(f"topic {topic}: {n} message(s) could not be deserialized")
    return Bag(raw, out)
