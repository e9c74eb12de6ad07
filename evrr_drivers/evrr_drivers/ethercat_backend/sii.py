"""The SII (slave information interface) EEPROM image of the emulated Elmo: what SOEM's
ec_config_init reads word by word through ESC registers 0x0502-0x050F: identity (words
0x08-0x0F), the standard mailbox (0x18-0x1C), then the categories (from word 0x40): strings,
general (CoE details), FMMU usage and sync managers."""

from __future__ import annotations

import struct
from dataclasses import dataclass

WORD_IDENTITY = 0x0008
WORD_MAILBOX = 0x0018
WORD_CATEGORIES = 0x0040

CAT_STRINGS = 10
CAT_GENERAL = 30
CAT_FMMU = 40
CAT_SM = 41
CAT_END = 0xFFFF

MBX_PROTO_COE = 0x0004
# CoE details (general category): SDO, PDO assign, PDO configuration. Complete access (0x20)
# is not offered, so SOEM reads the mapping one sub-index at a time (ecx_readPDOmap).
COE_DETAILS = 0x01 | 0x04 | 0x08

FMMU_OUTPUTS, FMMU_INPUTS, FMMU_MBX_STATE, FMMU_UNUSED = 1, 2, 3, 0


@dataclass(frozen=True)
class SyncManagerSpec:
    start: int
    length: int
    control: int  # SM control register (0x0804): mode and direction
    enable: int = 1


@dataclass(frozen=True)
class SlaveLayout:
    """Identity and the physical memory layout the SII describes."""

    vendor_id: int = 0x0000009A  # Elmo Motion Control
    product_code: int = 0x00030924  # Gold (Twitter) drive family, as Elmo's ESI names it
    revision: int = 0x00010420
    serial: int = 0
    name: str = "Elmo Gold (emulated)"
    mbx_out: SyncManagerSpec = SyncManagerSpec(0x1000, 128, 0x26)  # master -> slave (SM0)
    mbx_in: SyncManagerSpec = SyncManagerSpec(0x1080, 128, 0x22)  # slave -> master (SM1)
    outputs: SyncManagerSpec = SyncManagerSpec(0x1100, 0, 0x64)  # RxPDO (SM2)
    inputs: SyncManagerSpec = SyncManagerSpec(0x1180, 0, 0x20)  # TxPDO (SM3)


def _crc8(data: bytes) -> int:
    """The SII header checksum (word 7): CRC-8, polynomial x^8+x^2+x+1, initial 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def _category(kind: int, data: bytes) -> bytes:
    if len(data) % 2:
        data += b"\x00"
    return struct.pack("<HH", kind, len(data) // 2) + data


def build_sii(layout: SlaveLayout) -> bytes:
    """The EEPROM image (bytes, little-endian words)."""
    head = bytearray(WORD_CATEGORIES * 2)
    struct.pack_into("<HHHH", head, 0, 0x0C80, 0x6E00, 0x0000, 0x0000)  # PDI ctrl/config
    struct.pack_into("<H", head, 14, _crc8(bytes(head[:14])))
    struct.pack_into("<IIII", head, WORD_IDENTITY * 2, layout.vendor_id, layout.product_code,
                     layout.revision, layout.serial)
    struct.pack_into("<HHHHH", head, WORD_MAILBOX * 2, layout.mbx_out.start,
                     layout.mbx_out.length, layout.mbx_in.start, layout.mbx_in.length,
                     MBX_PROTO_COE)
    struct.pack_into("<HH", head, 0x3E * 2, 0x000F, 0x0001)  # EEPROM size (KiB - 1), version
    name = layout.name.encode("ascii")
    strings = bytes([1, len(name)]) + name
    general = bytearray(32)
    general[3] = 1  # name: string 1
    general[5] = COE_DETAILS
    fmmu = bytes([FMMU_OUTPUTS, FMMU_INPUTS, FMMU_MBX_STATE, FMMU_UNUSED])
    sms = b"".join(struct.pack("<HHBBBB", sm.start, sm.length, sm.control, 0, sm.enable, 0)
                   for sm in (layout.mbx_out, layout.mbx_in, layout.outputs, layout.inputs))
    body = (_category(CAT_STRINGS, strings) + _category(CAT_GENERAL, bytes(general))
            + _category(CAT_FMMU, fmmu) + _category(CAT_SM, sms) + struct.pack("<H", CAT_END))
    return bytes(head) + body + b"\xff" * 16


__all__ = ["SlaveLayout", "SyncManagerSpec", "build_sii"]
