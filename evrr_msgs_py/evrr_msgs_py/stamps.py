"""builtin_interfaces/Time <-> integer nanoseconds (exact, no float rounding)."""

from __future__ import annotations

import struct

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def time_from_ns(stamp_ns: int) -> Time:
    if stamp_ns < 0:
        raise ValueError(f"stamp_ns must be >= 0, got {stamp_ns}")
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_time(stamp: Time) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def header_stamp_ns(cdr: bytes) -> int:
    """header.stamp of a message serialized as little-endian CDR whose first field is a
    std_msgs/Header (JointState, TwistStamped, ...): right after the 4-byte encapsulation.
    For raw subscriptions that need only the stamp (no message built)."""
    sec, nanosec = struct.unpack_from("<iI", cdr, 4)
    return sec * NS_PER_S + nanosec
