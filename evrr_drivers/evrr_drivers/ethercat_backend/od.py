"""A small CoE object dictionary: typed entries, SDO abort codes, and a write hook through
which the device refuses values (the emulated Elmo's firmware checks)."""

from __future__ import annotations

import enum
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

# SDO abort codes (ETG.1000.6 table 41 / CiA 301)
ABORT_TOGGLE = 0x05030000
ABORT_COMMAND = 0x05040001
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_LENGTH = 0x06070010
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_CANNOT_STORE = 0x08000020
ABORT_DEVICE_STATE = 0x08000022

ABORT_TEXT = {
    ABORT_TOGGLE: "toggle bit not changed",
    ABORT_COMMAND: "client/server command specifier not valid",
    ABORT_UNSUPPORTED_ACCESS: "unsupported access to an object",
    ABORT_READ_ONLY: "attempt to write a read only object",
    ABORT_NO_OBJECT: "object does not exist",
    ABORT_NOT_MAPPABLE: "object cannot be mapped to the PDO",
    ABORT_PDO_LENGTH: "mapped objects exceed the PDO length",
    ABORT_LENGTH: "data type does not match, length of service parameter does not match",
    ABORT_NO_SUBINDEX: "sub-index does not exist",
    ABORT_VALUE_RANGE: "value range of parameter exceeded",
    ABORT_VALUE_TOO_HIGH: "value of parameter written too high",
    ABORT_CANNOT_STORE: "data cannot be transferred or stored to the application",
    ABORT_DEVICE_STATE: "data cannot be transferred because of the present device state",
}


class SdoAbortError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(f"SDO abort 0x{code:08X} ({ABORT_TEXT.get(code, 'unknown')})")
        self.code = code


class DType(enum.Enum):
    U8 = "<B"
    I8 = "<b"
    U16 = "<H"
    I16 = "<h"
    U32 = "<I"
    I32 = "<i"
    STRING = ""

    @property
    def size(self) -> int:
        return struct.calcsize(self.value) if self.value else 0


@dataclass(slots=True)
class Entry:
    name: str
    dtype: DType
    value: int | bytes
    writable: bool = False
    mappable: bool = False

    @property
    def bits(self) -> int:
        return 8 * self.dtype.size

    def encode(self) -> bytes:
        if self.dtype is DType.STRING:
            return bytes(self.value)  # type: ignore[arg-type]
        return struct.pack(self.dtype.value, int(self.value))  # type: ignore[arg-type]

    def decode(self, data: bytes) -> int | bytes:
        if self.dtype is DType.STRING:
            return bytes(data)
        if len(data) != self.dtype.size:
            raise SdoAbortError(ABORT_LENGTH)
        return struct.unpack(self.dtype.value, data)[0]


# on_write(index, subindex, new value) may raise SdoAbortError; it runs before the value is stored.
WriteHook = Callable[[int, int, "int | bytes"], None]


class ObjectDictionary:
    def __init__(self, entries: Iterable[tuple[int, int, Entry]] = ()) -> None:
        self._entries: dict[tuple[int, int], Entry] = {}
        self.on_write: WriteHook | None = None
        for index, sub, entry in entries:
            self.add(index, sub, entry)

    def add(self, index: int, subindex: int, entry: Entry) -> None:
        self._entries[(index, subindex)] = entry

    def remove(self, index: int, subindex: int | None = None) -> None:
        for key in [k for k in self._entries if k[0] == index and subindex in (None, k[1])]:
            del self._entries[key]

    def entry(self, index: int, subindex: int) -> Entry:
        found = self._entries.get((index, subindex))
        if found is None:
            if any(k[0] == index for k in self._entries):
                raise SdoAbortError(ABORT_NO_SUBINDEX)
            raise SdoAbortError(ABORT_NO_OBJECT)
        return found

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._entries

    def get(self, index: int, subindex: int = 0) -> int | bytes:
        return self.entry(index, subindex).value

    def set(self, index: int, subindex: int, value: int | bytes) -> None:
        """Device-side store (no access check, no hook)."""
        self.entry(index, subindex).value = value

    def upload(self, index: int, subindex: int) -> bytes:
        return self.entry(index, subindex).encode()

    def download(self, index: int, subindex: int, data: bytes) -> None:
        """A master's SDO write: access, size, the device's hook, then the store."""
        entry = self.entry(index, subindex)
        if not entry.writable:
            raise SdoAbortError(ABORT_READ_ONLY)
        if entry.dtype is not DType.STRING and len(data) != entry.dtype.size:
            raise SdoAbortError(ABORT_LENGTH)  # strict: a master writing the wrong width is a bug
        value = entry.decode(data)
        if self.on_write is not None:
            self.on_write(index, subindex, value)
        entry.value = value
