"""PDO layouts as data: which objects a PDO carries, and the struct that packs them.

Both ends use this: the master builds its fast pack/unpack from the mapping it read back from
the drive, the emulated slave from the mapping the master wrote into its object dictionary.
Only whole, byte-aligned objects are supported (what Elmo drives and this stack use).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

from canopen import objectdictionary
from canopen.objectdictionary import ObjectDictionary, ODVariable

from ..pdo_mapping import MappedObject

PDO_NOT_VALID = 1 << 31
RTR_NOT_ALLOWED = 1 << 30
COB_ID_MASK = 0x7FF
MAX_PDO_BITS = 64
MAX_MAPPED_OBJECTS = 8
TRANSMISSION_SYNC_EVERY = 1  # synchronous, every SYNC (CiA 301 transmission type 1)

RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
RPDO_COB_BASE = (0x200, 0x300, 0x400, 0x500)  # predefined connection set, + node id
TPDO_COB_BASE = (0x180, 0x280, 0x380, 0x480)
PDO_COUNT = 4

_STRUCT_CODE = {
    objectdictionary.BOOLEAN: "?",
    objectdictionary.UNSIGNED8: "B",
    objectdictionary.INTEGER8: "b",
    objectdictionary.UNSIGNED16: "H",
    objectdictionary.INTEGER16: "h",
    objectdictionary.UNSIGNED32: "I",
    objectdictionary.INTEGER32: "i",
    objectdictionary.UNSIGNED64: "Q",
    objectdictionary.INTEGER64: "q",
}


class PdoLayoutError(ValueError):
    """A mapping that cannot be packed (unknown object, not mappable, wrong size, > 64 bits)."""

    def __init__(self, message: str, abort_code: int) -> None:
        super().__init__(message)
        self.abort_code = abort_code  # the SDO abort code a drive answers with


def od_variable(od: ObjectDictionary, index: int, subindex: int) -> ODVariable | None:
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if subindex == 0 else None
    return obj.get(subindex)


@dataclass(frozen=True)
class PdoLayout:
    """The objects of one PDO in order, and the little-endian struct packing them."""

    objects: tuple[MappedObject, ...]
    codec: struct.Struct

    @classmethod
    def build(cls, objects: Sequence[MappedObject], od: ObjectDictionary, *,
              receive: bool) -> PdoLayout:
        """Check a mapping against an object dictionary (CiA 301 rules, with the SDO abort
        code a drive would answer) and build its codec. receive: True for an RPDO (objects
        written by the PDO), False for a TPDO (objects read)."""
        if len(objects) > MAX_MAPPED_OBJECTS:
            raise PdoLayoutError(f"{len(objects)} objects mapped, at most {MAX_MAPPED_OBJECTS}",
                                 0x06090031)
        codes = []
        total_bits = 0
        for obj in objects:
            var = od_variable(od, obj.index, obj.subindex)
            if var is None:
                raise PdoLayoutError(f"object {obj} does not exist", 0x06020000)
            if not var.pdo_mappable or var.data_type not in _STRUCT_CODE:
                raise PdoLayoutError(f"object {obj} ({var.name}) cannot be mapped", 0x06040041)
            if (receive and not var.writable) or (not receive and not var.readable):
                raise PdoLayoutError(
                    f"object {obj} ({var.name}) is not {'writable' if receive else 'readable'}",
                    0x06040041)
            if obj.bits != len(var):
                raise PdoLayoutError(
                    f"object {obj} ({var.name}) is {len(var)} bits, mapped as {obj.bits}",
                    0x06040041)
            total_bits += obj.bits
            codes.append(_STRUCT_CODE[var.data_type])
        if total_bits > MAX_PDO_BITS:
            raise PdoLayoutError(f"mapping is {total_bits} bits, at most {MAX_PDO_BITS}",
                                 0x06040042)
        return cls(objects=tuple(objects), codec=struct.Struct("<" + "".join(codes)))

    @property
    def size(self) -> int:
        return self.codec.size

    def pack(self, values: Sequence[int]) -> bytes:
        return self.codec.pack(*values)

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        return self.codec.unpack_from(data)

    def position(self, index: int, subindex: int = 0) -> int:
        """Where an object sits in the unpacked tuple (ValueError if not mapped)."""
        for i, obj in enumerate(self.objects):
            if obj.index == index and obj.subindex == subindex:
                return i
        raise ValueError(f"object 0x{index:04X}:{subindex:02X} is not mapped")

    def __str__(self) -> str:
        return "[" + ", ".join(str(o) for o in self.objects) + "]"
