"""PackedCdr: exact CDR bytes of a fixed-layout message with ONE struct.pack per sample.

The driver publishes three fixed-layout messages every 1 kHz cycle (motor state, sim truth,
current command). evrr_control.recording.recorder.CdrTemplate makes their bytes by copying a
template and patching each field (bytearray, one pack_into per field, bytes); here the whole
message is one precompiled struct whose fixed bytes are 's' fields, so a sample is a few list
stores and one pack (measured on a loaded 2-core machine: 3.1 -> 2.3 us for the motor state,
3.8 -> 1.3 us for the 7-value sim truth). Same contract and same bytes as CdrTemplate:
build(stamp_ns, values) returns the rclpy message, its strings and sequence lengths must not
depend on the values (checked at construction against an independent serialization, padding
zeroed as a subscriber receives it).

Not thread-safe (the argument list is reused): one instance per thread, as the loop has.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

from evrr_control.recording.recorder import serialize_for_bag

_SEC, _NSEC = 1_234_567_890, 987_654_321  # sentinels, as CdrTemplate's


def _unique_offset(data: bytes, needle: bytes) -> int:
    first = data.find(needle)
    if first < 0 or data.find(needle, first + 1) >= 0:
        raise ValueError("PackedCdr: sentinel not found exactly once")
    return first


class PackedCdr:
    """Callable (stamp_ns, values) -> CDR bytes of build(stamp_ns, values)."""

    def __init__(self, build: Callable[[int, Sequence[float]], Any], n_values: int,
                 stamped: bool = True) -> None:
        sentinels = [1234.5678125 + 1001.0 * i for i in range(n_values)]
        data = serialize_for_bag(build(_SEC * 1_000_000_000 + _NSEC if stamped else 0,
                                       sentinels))
        if data[1] != 1:
            raise ValueError("PackedCdr needs little-endian CDR")
        fields: list[tuple[int, str, int]] = []  # (offset, struct code, slot name)
        if stamped:
            fields.append((_unique_offset(data, struct.pack("<i", _SEC)), "i", -2))
            fields.append((_unique_offset(data, struct.pack("<I", _NSEC)), "I", -1))
        fields += [(_unique_offset(data, struct.pack("<d", v)), "d", i)
                   for i, v in enumerate(sentinels)]
        fields.sort()
        fmt, args, pos = ["<"], [], 0
        value_slots = [0] * n_values
        self._sec_slot = self._nsec_slot = -1
        for off, code, name in fields:
            if off < pos:
                raise ValueError("PackedCdr: overlapping fields")
            if off > pos:  # fixed bytes up to the field
                fmt.append(f"{off - pos}s")
                args.append(data[pos:off])
            fmt.append(code)
            if name == -2:
                self._sec_slot = len(args)
            elif name == -1:
                self._nsec_slot = len(args)
            else:
                value_slots[name] = len(args)
            args.append(0)
            pos = off + struct.calcsize("<" + code)
        if pos < len(data):
            fmt.append(f"{len(data) - pos}s")
            args.append(data[pos:])
        self._pack = struct.Struct("".join(fmt)).pack
        self._args = args
        self._value_slots = tuple(value_slots)
        self._stamped = stamped
        probe_stamp = 1_700_000_123_456_789_012 if stamped else 0
        probe = [-0.1 * (i + 1) for i in range(n_values)]
        if self(probe_stamp, probe) != serialize_for_bag(build(probe_stamp, probe)):
            raise ValueError("message layout is not fixed: PackedCdr cannot be used")

    def __call__(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        args = self._args
        if self._stamped:
            args[self._sec_slot], args[self._nsec_slot] = divmod(stamp_ns, 1_000_000_000)
        for slot, v in zip(self._value_slots, values, strict=True):
            args[slot] = v
        return self._pack(*args)


__all__ = ["PackedCdr"]
