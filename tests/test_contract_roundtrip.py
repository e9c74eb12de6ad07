"""The topic contract's dataclasses round-trip through their ROS messages, and the CDR bytes
rclpy puts on the wire decode in the independent rosbags library (ROS2_JAZZY typestore) to the
same values.

rclpy.serialization.serialize_message is not byte-identical to a clean CDR encoder: it returns
a buffer sized by rmw_fastrtps' (over-)estimate, so a few trailing bytes may follow the message,
and alignment padding inside the message is uninitialised memory. The comparison is therefore:
values equal; rosbags' own encoding equals rclpy's bytes at every byte that is not alignment
padding (computed by an independent CDR layout walk below); the trailing surplus is short.
"""

from __future__ import annotations

import array
import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from evrr_msgs_py.lockstep import LockstepPermit
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from evrr_msgs_py import (
    ComVelocity,
    ContractError,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    JointPower,
    JumpCommand,
    JumpCommandKind,
    JumpPhase,
    JumpReport,
    KneeState,
    MotorState,
    PhaseTransition,
    SimTruth,
    topics,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

# builtin_interfaces/Time.sec is int32: the largest stamp a message can carry.
MAX_STAMP_NS = (2**31 - 1) * 1_000_000_000 + 999_999_999
stamps = st.integers(min_value=0, max_value=MAX_STAMP_NS)
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
# ROS strings are NUL-terminated C strings on the wire: a NUL would truncate (see gaps).
text = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=40)
uint16 = st.integers(min_value=0, max_value=0xFFFF)

CONTRACT_VALUES: dict[type, st.SearchStrategy] = {
    MotorState: st.builds(MotorState, stamps, any_float, any_float, any_float),
    CurrentCommand: st.builds(CurrentCommand, stamps, any_float),
    DriveStatus: st.builds(
        DriveStatus, st.sampled_from(DriveState), uint16, uint16, text, text, st.booleans(),
        st.integers(min_value=0, max_value=2**64),
    ),
    DriveRequest: st.builds(DriveRequest, st.sampled_from(DriveRequestKind)),
    JumpCommand: st.builds(JumpCommand, st.sampled_from(JumpCommandKind)),
    PhaseTransition: st.builds(
        PhaseTransition, st.sampled_from(JumpPhase), st.sampled_from(JumpPhase), text,
        st.integers(min_value=0, max_value=2**64), any_float,
    ),
    KneeState: st.builds(KneeState, stamps, any_float, any_float, any_float),
    ComVelocity: st.builds(ComVelocity, stamps, any_float),
    JointPower: st.builds(JointPower, any_float),
    JumpReport: st.builds(
        JumpReport, any_float, any_float, any_float, any_float, any_float, any_float, any_float,
        any_float, st.dictionaries(text, any_float, max_size=6), st.booleans(), text,
        st.sampled_from(["", "realtime", "lockstep"]),
    ),
    SimTruth: st.builds(
        SimTruth, stamps, any_float, any_float, any_float, any_float, any_float, any_float,
        st.booleans(),
    ),
    LockstepPermit: st.builds(LockstepPermit, text.filter(bool), stamps),
}


def test_every_contract_topic_has_a_strategy() -> None:
    """A topic added to the contract without a round-trip strategy fails here."""
    contracts = {t.contract for t in topics.ALL_TOPICS if t.contract is not None}
    assert contracts == set(CONTRACT_VALUES)


# --------------------------------------------------------------------------- value comparison
def same(a: Any, b: Any) -> bool:
    """Structural equality where NaN equals NaN (floats compared exactly otherwise)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def contract_plain(value: Any) -> dict[str, Any]:
    return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}


def ros_plain(msg: Any) -> Any:
    """An rclpy message as plain Python values (byte fields as int)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: ros_plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, list | tuple | array.array | np.ndarray):
        return [ros_plain(x) for x in msg]
    if isinstance(msg, bytes) and len(msg) == 1:
        return msg[0]
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def rosbags_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):  # message fields only (constants are class fields too)
        names = [name for name, _ in TYPESTORE.fielddefs[obj.__msgtype__][1]]
        return {name: rosbags_plain(getattr(obj, name)) for name in names}
    if isinstance(obj, np.ndarray):
        return [rosbags_plain(x) for x in obj.tolist()]
    if isinstance(obj, list | tuple):
        return [rosbags_plain(x) for x in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# --------------------------------------------------------------------------- rosbags side
NUMPY_DTYPE = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}
PRIMITIVE_SIZE = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2,
                  "uint16": 2, "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8,
                  "float64": 8}


def rosbags_message(typename: str, plain: dict[str, Any]) -> Any:
    """Build the rosbags message of `typename` from plain values (rclpy-independent)."""
    _, fields = TYPESTORE.fielddefs[typename]
    return TYPESTORE.types[typename](
        **{name: _rosbags_value(kind, detail, plain[name]) for name, (kind, detail) in fields}
    )


def _rosbags_value(kind: Nodetype, detail: Any, value: Any) -> Any:
    if kind == Nodetype.BASE:
        return value
    if kind == Nodetype.NAME:
        return rosbags_message(detail, value)
    (elem_kind, elem_detail), _bound = detail
    if elem_kind == Nodetype.BASE and elem_detail[0] != "string":
        return np.array(value, dtype=NUMPY_DTYPE[elem_detail[0]])
    return [_rosbags_value(elem_kind, elem_detail, v) for v in value]


class CdrLayout:
    """Which bytes of a little-endian CDR (XCDR1) message carry data; the rest is padding."""

    def __init__(self) -> None:
        self.pos = 0  # relative to the byte after the 4-byte encapsulation header
        self.data: set[int] = set()

    def take(self, size: int, alignment: int) -> None:
        self.pos = -(-self.pos // alignment) * alignment
        self.data.update(range(self.pos + 4, self.pos + 4 + size))
        self.pos += size

    def message(self, typename: str, plain: dict[str, Any]) -> None:
        for name, (kind, detail) in TYPESTORE.fielddefs[typename][1]:
            self.field(kind, detail, plain[name])

    def field(self, kind: Nodetype, detail: Any, value: Any) -> None:
        if kind == Nodetype.BASE:
            if detail[0] == "string":
                self.take(4, 4)
                self.take(len(value.encode()) + 1, 1)
            else:
                size = PRIMITIVE_SIZE[detail[0]]
                self.take(size, size)
        elif kind == Nodetype.NAME:
            self.message(detail, value)
        else:
            (elem_kind, elem_detail), _bound = detail
            if kind == Nodetype.SEQUENCE:
                self.take(4, 4)
            for v in value:
                self.field(elem_kind, elem_detail, v)


def check_cdr_against_rosbags(msg: Any, typename: str) -> None:
    compare_cdr(serialize_message(msg), msg, typename)


def compare_cdr(raw: bytes, msg: Any, typename: str) -> None:
    """raw (rclpy's bytes of msg) must equal rosbags' encoding of msg's values at every data
    byte, and decode in rosbags to msg's values."""
    plain = ros_plain(msg)
    clean = TYPESTORE.serialize_cdr(rosbags_message(typename, plain), typename)
    assert raw[:4] == clean[:4] == b"\x00\x01\x00\x00", "little-endian plain CDR expected"
    layout = CdrLayout()
    layout.message(typename, plain)
    assert layout.pos + 4 == len(clean), "layout walk disagrees with rosbags' size"
    # rclpy's buffer: the message, then at most a few surplus bytes (rmw size estimate).
    assert len(clean) <= len(raw) <= len(clean) + 32, (len(clean), len(raw))
    differing = [i for i in range(len(clean)) if raw[i] != clean[i]]
    assert all(i not in layout.data for i in differing), (
        f"{typename}: data bytes differ at {[i for i in differing if i in layout.data]}"
    )
    decoded = TYPESTORE.deserialize_cdr(raw[: len(clean)], typename)
    assert same(rosbags_plain(decoded), plain), f"{typename}: rosbags decodes other values"


# --------------------------------------------------------------------------- the properties
def _topic_of(contract: type) -> topics.TopicSpec:
    return next(t for t in topics.ALL_TOPICS if t.contract is contract)


@pytest.mark.parametrize("contract", list(CONTRACT_VALUES), ids=lambda c: c.__name__)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_contract_round_trips_through_ros_message_and_cdr(contract: type, data) -> None:
    spec = _topic_of(contract)
    value = data.draw(CONTRACT_VALUES[contract])
    msg = value.to_msg()
    assert isinstance(msg, spec.msg_type)
    assert same(contract_plain(contract.from_msg(msg)), contract_plain(value))
    # Through the wire format rclpy really sends.
    wire = deserialize_message(serialize_message(msg), spec.msg_type)
    assert same(contract_plain(contract.from_msg(wire)), contract_plain(value))
    check_cdr_against_rosbags(msg, spec.type_name)


key_values = st.builds(KeyValue, key=text, value=text)
statuses = st.builds(
    DiagnosticStatus, level=st.sampled_from([b"\x00", b"\x01", b"\x02", b"\x03"]), name=text,
    message=text, hardware_id=text, values=st.lists(key_values, max_size=5),
)


@settings(max_examples=60, deadline=None)
@given(stamp=stamps, status=st.lists(statuses, max_size=4), frame=text)
def test_diagnostics_array_cdr_matches_rosbags(stamp: int, status, frame: str) -> None:
    """/diagnostics has no contract dataclass; its standard message still must decode."""
    msg = DiagnosticArray(status=status)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    msg.header.frame_id = frame
    check_cdr_against_rosbags(msg, topics.DIAGNOSTICS.type_name)


@settings(max_examples=40, deadline=None)
@given(names=st.lists(text, max_size=4), data=st.data())
def test_joint_state_cdr_matches_rosbags_for_any_lengths(names, data) -> None:
    """Sequences of unequal lengths (the padding rclpy gets wrong is around empty ones)."""
    floats = st.lists(any_float, max_size=4)
    msg = JointState(name=names, position=data.draw(floats), velocity=data.draw(floats),
                     effort=data.draw(floats))
    check_cdr_against_rosbags(msg, "sensor_msgs/msg/JointState")


def test_byte_comparison_fails_on_a_changed_data_byte_only() -> None:
    """The comparison can fail: a flipped data byte is caught, a flipped padding byte is not."""
    msg = CurrentCommand(7, -2.5).to_msg()  # frame 'knee_motor\0' is followed by padding
    typename = topics.CURRENT_COMMAND.type_name
    raw = serialize_message(msg)
    layout = CdrLayout()
    layout.message(typename, ros_plain(msg))
    padding = min(set(range(4, layout.pos + 4)) - layout.data)
    data = max(layout.data)  # the last byte of the Iq command
    flipped_padding = bytearray(raw)
    flipped_padding[padding] ^= 0xFF
    compare_cdr(bytes(flipped_padding), msg, typename)
    flipped_data = bytearray(raw)
    flipped_data[data] ^= 0x01
    with pytest.raises(AssertionError, match="data bytes differ"):
        compare_cdr(bytes(flipped_data), msg, typename)


# --------------------------------------------------------------------------- bad messages
def test_motor_state_needs_exactly_one_value_per_field() -> None:
    msg = MotorState(1, 0.0, 0.0, 0.0).to_msg()
    msg.position = [0.0, 1.0]
    with pytest.raises(ContractError, match=r"MotorState\.position.*exactly one value, got 2"):
        MotorState.from_msg(msg)
    msg = CurrentCommand(1, 0.0).to_msg()
    msg.effort = []
    with pytest.raises(ContractError, match=r"CurrentCommand\.effort"):
        CurrentCommand.from_msg(msg)


def test_unknown_requests_are_rejected_naming_the_allowed_values() -> None:
    with pytest.raises(ContractError, match="enable, disable, quick_stop, fault_reset"):
        DriveRequest.from_msg(String(data="explode"))
    with pytest.raises(ContractError, match="position, start, abort, reset"):
        JumpCommand.from_msg(String(data="fly"))
    # Operators type in any case and with spaces: that is accepted.
    assert DriveRequest.from_msg(String(data=" Enable ")).kind == DriveRequestKind.ENABLE


def test_diagnostic_contracts_reject_foreign_or_malformed_status() -> None:
    with pytest.raises(ContractError, match=r"DriveStatus\.name"):
        DriveStatus.from_msg(DiagnosticStatus(name="someone/else", message="FAULT"))
    good = DriveStatus(DriveState.FAULT, 0x0008).to_msg()
    good.message = "ON_FIRE"
    with pytest.raises(ContractError, match="malformed"):
        DriveStatus.from_msg(good)
    with pytest.raises(ContractError, match="jump phase message malformed"):
        PhaseTransition.from_msg(DiagnosticStatus(message="burst"))
    twist = ComVelocity(1, 0.5).to_msg()
    twist.header.frame_id = "base_link"
    with pytest.raises(ContractError, match="frame must be 'world'"):
        ComVelocity.from_msg(twist)
    truth = SimTruth(1, 0, 0, 0, 0, 0, 0, True).to_msg()
    truth.name = truth.name[:-1]
    with pytest.raises(ContractError, match="SimTruth names"):
        SimTruth.from_msg(truth)


def test_drive_status_level_follows_state() -> None:
    """The diagnostic level a ROS tool shows must match the CiA 402 state."""
    assert DriveStatus(DriveState.OPERATION_ENABLED, 0x27).to_msg().level == DiagnosticStatus.OK
    assert DriveStatus(DriveState.SWITCH_ON_DISABLED, 0x40).to_msg().level == DiagnosticStatus.WARN
    assert DriveStatus(DriveState.FAULT, 0x08).to_msg().level == DiagnosticStatus.ERROR
    enabled_but_stopped = DriveStatus(DriveState.OPERATION_ENABLED, 0x27, safe_stop=True)
    assert enabled_but_stopped.to_msg().level == DiagnosticStatus.ERROR
