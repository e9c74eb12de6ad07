"""CoE SDO server (ETG.1000.6 5.6.2) over the mailbox: upload and download, expedited, normal
and segmented, and abort codes, on an ObjectDictionary. Mailbox bytes in, mailbox bytes out:
it knows nothing of sync managers (the ESC hands it the SM0 buffer, puts the answer in SM1)."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from .od import (
    ABORT_COMMAND,
    ABORT_TOGGLE,
    ABORT_UNSUPPORTED_ACCESS,
    ObjectDictionary,
    SdoAbortError,
)

MBX_HEADER = struct.Struct("<HHBB")  # length, address, channel/priority, type | counter << 4
MBX_TYPE_ERR, MBX_TYPE_COE = 0x00, 0x03
COE_SDO_REQUEST, COE_SDO_RESPONSE = 2, 3
MBX_ERR_UNSUPPORTED_PROTOCOL = 0x0002
SDO_HEADER = 10  # CoE header 2 + command 1 + index 2 + sub 1 + data/size 4


@dataclass(slots=True)
class _Transfer:
    index: int
    subindex: int
    data: bytearray
    toggle: int = 0
    size: int = 0


class SdoServer:
    """One slave's SDO server. mailbox_in_size: the SM1 length (bounds each answer)."""

    def __init__(self, od: ObjectDictionary, mailbox_in_size: int) -> None:
        self.od = od
        self.mbx_in = mailbox_in_size
        self._counter = 0
        self._upload: _Transfer | None = None
        self._download: _Transfer | None = None
        self.aborts = 0  # SDO aborts answered (tests, diagnostics)

    # -- mailbox ------------------------------------------------------------------------------
    def handle(self, mailbox: bytes) -> bytes | None:
        """The answer (a whole mailbox message) to one request, or None if none is due."""
        if len(mailbox) < MBX_HEADER.size:
            return None
        length, _addr, _prio, type_cnt = MBX_HEADER.unpack_from(mailbox)
        body = bytes(mailbox[MBX_HEADER.size:MBX_HEADER.size + length])
        if type_cnt & 0x0F != MBX_TYPE_COE:
            return self._message(MBX_TYPE_ERR, struct.pack("<HH", 0x0001,
                                                           MBX_ERR_UNSUPPORTED_PROTOCOL))
        if len(body) < 3 or (struct.unpack_from("<H", body)[0] >> 12) != COE_SDO_REQUEST:
            return None  # emergency/PDO services: nothing this slave answers
        return self._message(MBX_TYPE_COE, self._sdo(body))

    def _message(self, kind: int, body: bytes) -> bytes:
        self._counter = self._counter % 7 + 1  # 1..7, 0 is reserved
        return MBX_HEADER.pack(len(body), 0, 0, kind | (self._counter << 4)) + body

    # -- SDO ------------------------------------------------------------------------------------
    def _sdo(self, body: bytes) -> bytes:
        cmd = body[2]
        ccs = cmd & 0xE0
        index, sub = (struct.unpack_from("<HB", body, 3) if len(body) >= 6 else (0, 0))
        ongoing = self._upload if ccs == 0x60 else self._download if ccs == 0x00 else None
        if ongoing is not None:  # a segment carries data, not the object's address
            index, sub = ongoing.index, ongoing.subindex
        try:
            if ccs == 0x40:
                return self._upload_init(cmd, index, sub)
            if ccs == 0x60:
                return self._upload_segment(cmd)
            if ccs == 0x20:
                return self._download_init(cmd, index, sub, body)
            if ccs == 0x00:
                return self._download_segment(cmd, body)
            if ccs == 0x80:  # the master aborts a transfer
                self._upload = self._download = None
                return b""
            raise SdoAbortError(ABORT_COMMAND)
        except SdoAbortError as exc:
            self._upload = self._download = None
            self.aborts += 1
            return self._abort(index, sub, exc.code)

    @staticmethod
    def _abort(index: int, sub: int, code: int) -> bytes:
        # An abort is an SDO *request* service (ETG.1000.6; SOES does the same): SOEM 1.4
        # takes an abort sent as a response to an expedited download for a success.
        return struct.pack("<HBHBI", COE_SDO_REQUEST << 12, 0x80, index, sub, code)

    @staticmethod
    def _response(cmd: int, index: int, sub: int, data: bytes) -> bytes:
        return struct.pack("<HBHB", COE_SDO_RESPONSE << 12, cmd, index, sub) + data

    def _upload_init(self, cmd: int, index: int, sub: int) -> bytes:
        if cmd & 0x10:
            raise SdoAbortError(ABORT_UNSUPPORTED_ACCESS)  # complete access is not offered (SII)
        value = self.od.upload(index, sub)
        if len(value) <= 4:  # expedited, size indicated
            return self._response(0x43 | ((4 - len(value)) << 2), index, sub,
                                  value.ljust(4, b"\x00"))
        room = self.mbx_in - MBX_HEADER.size - SDO_HEADER
        first = value[:room]
        if len(value) > room:
            self._upload = _Transfer(index, sub, bytearray(value[room:]))
        return self._response(0x41, index, sub, struct.pack("<I", len(value)) + first)

    def _upload_segment(self, cmd: int) -> bytes:
        t = self._upload
        if t is None:
            raise SdoAbortError(ABORT_COMMAND)
        toggle = cmd & 0x10
        if toggle != t.toggle:
            raise SdoAbortError(ABORT_TOGGLE)
        room = self.mbx_in - MBX_HEADER.size - 3
        chunk, rest = bytes(t.data[:room]), t.data[room:]
        t.data = rest
        t.toggle ^= 0x10
        out = toggle
        if not rest:
            out |= 0x01
            self._upload = None
            if len(chunk) < 7:
                out |= (7 - len(chunk)) << 1
                chunk = chunk.ljust(7, b"\x00")
        return struct.pack("<HB", COE_SDO_RESPONSE << 12, out) + chunk

    def _download_init(self, cmd: int, index: int, sub: int, body: bytes) -> bytes:
        if cmd & 0x10:
            raise SdoAbortError(ABORT_UNSUPPORTED_ACCESS)
        if cmd & 0x02:  # expedited
            size = 4 - ((cmd >> 2) & 0x03) if cmd & 0x01 else 4
            self.od.download(index, sub, body[6:6 + size])
        else:
            size = struct.unpack_from("<I", body, 6)[0]
            data = body[10:]
            if len(data) >= size:
                self.od.download(index, sub, data[:size])
            else:
                self.od.entry(index, sub)  # an unknown object is refused before the segments
                self._download = _Transfer(index, sub, bytearray(data), 0, size)
        return self._response(0x60, index, sub, bytes(4))

    def _download_segment(self, cmd: int, body: bytes) -> bytes:
        t = self._download
        if t is None:
            raise SdoAbortError(ABORT_COMMAND)
        toggle = cmd & 0x10
        if toggle != t.toggle:
            raise SdoAbortError(ABORT_TOGGLE)
        data = body[3:]
        if cmd & 0x01 and len(data) == 7:
            data = data[:7 - ((cmd >> 1) & 0x07)]
        t.data += data
        t.toggle ^= 0x10
        if cmd & 0x01:
            self._download = None
            self.od.download(t.index, t.subindex, bytes(t.data[:t.size]))
        return struct.pack("<HB", COE_SDO_RESPONSE << 12, 0x20 | toggle) + bytes(7)
