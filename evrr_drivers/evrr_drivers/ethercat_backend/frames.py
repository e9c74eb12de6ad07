"""EtherCAT wire format (ETG.1000.4): the frame header, datagram commands and the ESC
register addresses the SOEM master reads and writes. Both the emulated slave and the tests
use these names, so a number appears once."""

from __future__ import annotations

import enum
import struct
from collections.abc import Iterator
from dataclasses import dataclass

ETHERTYPE_ECAT = 0x88A4
ETH_HEADER = 14
ECAT_HEADER = 2  # length (11 bits) | type (4 bits, 1 = datagrams)
DATAGRAM_HEADER = 10  # cmd, idx, address (4), length/flags (2), irq (2)
WKC_SIZE = 2
MORE_FOLLOWS = 0x8000
CIRCULATING = 0x4000
LENGTH_MASK = 0x07FF

_HDR = struct.Struct("<BBHHHH")  # cmd, idx, adp, ado, len_flags, irq


class Cmd(enum.IntEnum):
    NOP = 0
    APRD = 1
    APWR = 2
    APRW = 3
    FPRD = 4
    FPWR = 5
    FPRW = 6
    BRD = 7
    BWR = 8
    BRW = 9
    LRD = 10
    LWR = 11
    LRW = 12
    ARMW = 13
    FRMW = 14


READS = frozenset({Cmd.APRD, Cmd.FPRD, Cmd.BRD, Cmd.LRD, Cmd.ARMW, Cmd.FRMW})
WRITES = frozenset({Cmd.APWR, Cmd.FPWR, Cmd.BWR, Cmd.LWR})
READ_WRITES = frozenset({Cmd.APRW, Cmd.FPRW, Cmd.BRW, Cmd.LRW})


class Reg(enum.IntEnum):
    """ESC registers (ETG.1000.4 / ET1100 datasheet) as SOEM names them."""

    TYPE = 0x0000
    PORTDES = 0x0007
    ESCSUP = 0x0008
    STADR = 0x0010
    ALIAS = 0x0012
    DLCTL = 0x0100
    DLSTAT = 0x0110
    ALCTL = 0x0120
    ALSTAT = 0x0130
    ALSTATCODE = 0x0134
    PDICTL = 0x0140
    EEPCFG = 0x0500
    EEPCTL = 0x0502  # control on write, status on read
    EEPADR = 0x0504
    EEPDAT = 0x0508
    FMMU0 = 0x0600
    SM0 = 0x0800


FMMU_SIZE = 16
SM_SIZE = 8
N_FMMU = 8
N_SM = 8


class AlState(enum.IntEnum):
    INIT = 0x01
    PREOP = 0x02
    BOOT = 0x03
    SAFEOP = 0x04
    OP = 0x08


AL_ERROR = 0x10  # AL status: error indication; AL control: error acknowledge

# ETG.1000.6 table 11: the AL status codes this stack produces or reports by name.
AL_STATUS_CODES: dict[int, str] = {
    0x0000: "no error",
    0x0001: "unspecified error",
    0x0011: "invalid requested state change",
    0x0012: "unknown requested state",
    0x0013: "bootstrap not supported",
    0x0016: "invalid mailbox configuration (PREOP)",
    0x0017: "invalid sync manager configuration",
    0x001A: "synchronization error",
    0x001B: "sync manager watchdog",
    0x001D: "invalid output configuration",
    0x001E: "invalid input configuration",
    0x0024: "invalid input mapping",
    0x0025: "invalid output mapping",
    0x002C: "fatal sync error",
    0x0030: "invalid DC SYNC configuration",
}


def al_status_text(code: int) -> str:
    """'0x001B (sync manager watchdog)': the code and its ETG name."""
    return f"0x{code:04X} ({AL_STATUS_CODES.get(code, 'vendor specific or unknown')})"


def al_state_name(status: int) -> str:
    """'SAFEOP+ERROR' for an AL status value."""
    try:
        name = AlState(status & 0x0F).name
    except ValueError:
        name = f"0x{status & 0x0F:X}"
    return name + ("+ERROR" if status & AL_ERROR else "")


@dataclass(slots=True)
class Datagram:
    """One datagram of a frame, as a view into the frame buffer (edited in place)."""

    offset: int  # of the datagram header in the EtherCAT payload
    cmd: int
    idx: int
    adp: int
    ado: int
    length: int
    more: bool

    @property
    def data_offset(self) -> int:
        return self.offset + DATAGRAM_HEADER

    @property
    def wkc_offset(self) -> int:
        return self.data_offset + self.length

    @property
    def logical(self) -> int:
        return self.adp | (self.ado << 16)


def datagrams(payload: bytearray) -> Iterator[Datagram]:
    """The datagrams of an EtherCAT payload (after the 2-byte EtherCAT header). Stops at a
    malformed one (a truncated frame is not answered past it)."""
    off = 0
    n = len(payload)
    while off + DATAGRAM_HEADER + WKC_SIZE <= n:
        cmd, idx, adp, ado, len_flags, _irq = _HDR.unpack_from(payload, off)
        length = len_flags & LENGTH_MASK
        if off + DATAGRAM_HEADER + length + WKC_SIZE > n:
            return
        more = bool(len_flags & MORE_FOLLOWS)
        yield Datagram(off, cmd, idx, adp, ado, length, more)
        if not more:
            return
        off += DATAGRAM_HEADER + length + WKC_SIZE


def set_adp(payload: bytearray, dg: Datagram, adp: int) -> None:
    struct.pack_into("<H", payload, dg.offset + 2, adp & 0xFFFF)


def get_wkc(payload: bytearray, dg: Datagram) -> int:
    return struct.unpack_from("<H", payload, dg.wkc_offset)[0]


def set_wkc(payload: bytearray, dg: Datagram, wkc: int) -> None:
    struct.pack_into("<H", payload, dg.wkc_offset, wkc & 0xFFFF)


def build_frame(items: list[tuple[int, int, int, int, bytes]], idx: int = 0) -> bytes:
    """An EtherCAT payload (header + datagrams) from (cmd, adp, ado, wkc, data) tuples: what
    the tests send to the emulator without a master."""
    body = bytearray()
    for i, (cmd, adp, ado, wkc, data) in enumerate(items):
        flags = len(data) | (MORE_FOLLOWS if i < len(items) - 1 else 0)
        body += _HDR.pack(cmd, idx, adp, ado, flags, 0) + data + struct.pack("<H", wkc)
    return struct.pack("<H", len(body) | 0x1000) + bytes(body)
