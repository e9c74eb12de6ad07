"""A CiA 301 PDO mapping entry (0x16xx/0x1Axx sub 1..8: object index, sub-index, length in
bits), the same on CANopen and on EtherCAT's CoE; free of either bus's library."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class MappedObject:
    """One mapping entry: object index, sub-index, length in bits."""

    index: int
    subindex: int
    bits: int

    @property
    def entry(self) -> int:
        return (self.index << 16) | (self.subindex << 8) | self.bits

    @classmethod
    def from_entry(cls, value: int) -> MappedObject:
        return cls(index=(value >> 16) & 0xFFFF, subindex=(value >> 8) & 0xFF, bits=value & 0xFF)

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X}/{self.bits}"
