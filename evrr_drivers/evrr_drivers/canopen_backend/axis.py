"""One Elmo drive (CANopen node) of the canopen backend: its SDO set-up and PDO mapping before the
loop, and its half of each period's exchange (RPDO packed, two TPDOs matched to the SYNC and
decoded). The bus, the SYNC and the reading of frames are the master's (backend.CanopenAxes),
which runs any number of these on one network.

Set-up (blocking, before the loop): NMT pre-operational, device type and CST support, motor
rated current 0x6075 -> units, encoder resolution, max current 0x6073 = the axis's current
limit (written and read back, when given), mode 10 = cyclic synchronous torque, interpolation
period, controlword 0 = disabled, PDOs written with the canopen library and read back (RPDO1
controlword + target torque; TPDO1 statusword + current actual + error code; TPDO2 position +
velocity; all transmission type 1 = every SYNC). start(): NMT operational, the present state read.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import canopen
from canopen.emcy import EmcyError
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable
from evrr_msgs_py.drive import DriveState

from ..cia402 import DISABLE_VOLTAGE, ModesOfOperation, decode_statusword
from ..drive import DriveFeedback, DriveSequencing
from ..units import DriveConfigError, DriveError, ElmoUnits, PositionUnwrapper
from . import objects as obj
from .config import CanopenConfig
from .pdo_layout import (
    COB_ID_MASK,
    PDO_COUNT,
    PDO_NOT_VALID,
    RPDO_COB_BASE,
    RPDO_COMM,
    RPDO_MAP,
    TPDO_COB_BASE,
    TPDO_COMM,
    TPDO_MAP,
    TRANSMISSION_SYNC_EVERY,
    MappedObject,
    PdoLayout,
    PdoLayoutError,
)

RESYNC_CYCLES = 5  # periods of 'one late frame, no fresh one' before a frame counts as lost
_FAULTS = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


@dataclass(slots=True)
class PdoStats:
    """Counts of one node's cyclic exchange (frames, not time: timing is the loop's business)."""

    cycles: int = 0  # exchange() calls = SYNCs sent
    complete: int = 0  # cycles whose TPDOs all came before the deadline
    missing_cycles: int = 0  # cycles with at least one TPDO missing at the deadline
    frames_received: int = 0  # TPDO frames of the mapped PDOs, however late
    late_frames: int = 0  # TPDOs that came after their cycle's deadline (discarded)
    unexpected_frames: int = 0  # TPDOs with no SYNC outstanding (a write-off was wrong)
    written_off: int = 0  # owed TPDOs given up as lost (resynchronisation, see _TpdoSlot)
    consecutive_missing: int = 0
    max_consecutive_missing: int = 0
    outstanding: int = 0  # TPDOs still owed (after a drain: frames lost)


class TpdoSlot:
    """Reception state of one TPDO: frames owed (one per SYNC) and the newest fresh data.

    A frame that arrives while more than one is owed answers an earlier SYNC (late) and is
    dropped. A frame that never comes (lost) would shift that count for ever: every later
    frame would look late, exactly one per period. A late drive catching up sends several per
    period, a stalled one none; so RESYNC_CYCLES periods in a row with exactly one late frame
    and no fresh one mean a lost frame, which is then written off. A drive that instead lags
    by more than a period for that long gets one frame taken for the next SYNC's (data one
    period old) and the next counted unexpected: bounded, and visible in PdoStats.
    """

    __slots__ = ("axis", "cob_id", "data", "fresh", "late_this_cycle", "layout",
                 "misaligned_cycles", "outstanding", "received")

    def __init__(self, cob_id: int, layout: PdoLayout, axis: CanopenAxis) -> None:
        self.cob_id = cob_id
        self.layout = layout
        self.axis = axis
        self.outstanding = 0
        self.late_this_cycle = 0
        self.misaligned_cycles = 0
        self.data = bytes(layout.size)
        self.fresh = False
        self.received = 0


class CanopenAxis:
    """One node on the master's network. config: the node's CanopenConfig (its node_id and
    max_current_a; the bus settings are the master's). fault_detail(): the device's own words
    for a fault (the emulated drive's), added to the fault text."""

    def __init__(self, config: CanopenConfig, fault_detail: Callable[[], str] | None = None
                 ) -> None:
        self.config = config
        self.node_id = config.node_id
        self._fault_detail = fault_detail
        self.units: ElmoUnits | None = None
        self.stats = PdoStats()
        self.identity: dict[str, int] = {}
        self.layouts: dict[str, PdoLayout] = {}
        self.seq = DriveSequencing()
        self.unwrap = PositionUnwrapper()
        self.node: canopen.RemoteNode | None = None
        self.slots: list[TpdoSlot] = []
        self.rpdo_msg: can.Message | None = None
        self.last_emcy: EmcyError | None = None
        self.last_complete = False  # the last exchange got both TPDOs before the deadline
        self._feedback_values = (0, 0, 0, 0, 0)  # statusword, current, error, position, velocity

    def attach(self, network: canopen.Network) -> None:
        """The node on the master's (connected) network, with its SDO client and EMCY."""
        cfg = self.config
        self.node = canopen.RemoteNode(cfg.node_id, str(obj.elmo_eds_path()))
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        self.node.sdo.MAX_RETRIES = 1
        self.node.emcy.add_callback(self._on_emcy)

    def _on_emcy(self, error: EmcyError) -> None:
        self.last_emcy = error

    # -- SDO helpers ---------------------------------------------------------------------------
    def _what(self, index: int, subindex: int) -> str:
        assert self.node is not None
        od = self.node.object_dictionary
        name = ""
        if index in od:
            entry = od[index]
            name = entry.name
            if not isinstance(entry, canopen.objectdictionary.ODVariable) and subindex in entry:
                name = f"{name} / {entry[subindex].name}"
        return f"0x{index:04X}:{subindex:02X} ({name})" if name else f"0x{index:04X}:{subindex:02X}"

    def _no_answer(self, action: str, index: int, subindex: int) -> DriveError:
        cfg = self.config
        return DriveError(
            f"canopen node {cfg.node_id} on {cfg.interface}:{cfg.channel} did not answer the SDO "
            f"{action} of {self._what(index, subindex)} within canopen.sdo_timeout_s = "
            f"{cfg.sdo_timeout_s:g} s (drive off, wrong node id or bit rate, bus not terminated?)")

    def _sdo_var(self, index: int, subindex: int) -> SdoVariable:
        assert self.node is not None
        entry = self.node.sdo[index]
        return entry if isinstance(entry, SdoVariable) else entry[subindex]

    def read_sdo(self, index: int, subindex: int = 0) -> int:
        """Read one object (blocking; set-up and diagnostics only, never in the loop)."""
        try:
            return self._sdo_var(index, subindex).raw
        except SdoCommunicationError as exc:
            raise self._no_answer("upload", index, subindex) from exc

    def write_sdo(self, index: int, subindex: int, value: int) -> None:
        """Write one object (blocking; set-up only). A refusal -> DriveConfigError naming it."""
        try:
            self._sdo_var(index, subindex).raw = value
        except SdoCommunicationError as exc:
            raise self._no_answer("download", index, subindex) from exc
        except SdoAbortedError as exc:
            raise DriveConfigError(self._what(index, subindex), value,
                                   f"a value node {self.config.node_id} accepts (it answered "
                                   f"{exc})") from exc

    def _read_optional(self, index: int, subindex: int = 0) -> int | None:
        try:
            return self.read_sdo(index, subindex)
        except SdoAbortedError:
            return None

    # -- set-up ----------------------------------------------------------------------------
    def configure(self, network: canopen.Network) -> None:
        """Everything before the NMT start (SDO, blocking)."""
        node = self.node
        assert node is not None
        node.nmt.state = "PRE-OPERATIONAL"  # PDOs off while we configure
        self._check_device()
        self.write_sdo(obj.CONTROLWORD, 0, DISABLE_VOLTAGE)  # whatever it did before: disabled
        self.units = self._read_units()
        self._write_max_current()
        self.write_sdo(obj.MODES_OF_OPERATION, 0, int(ModesOfOperation.CYCLIC_SYNC_TORQUE))
        self._wait_for_mode()
        self._write_period()
        self.write_sdo(obj.PRODUCER_HEARTBEAT_TIME, 0, self.config.heartbeat_ms)
        self._configure_pdos(network)

    def start(self) -> None:
        """NMT operational; the state the loop starts from, read by SDO."""
        node = self.node
        assert node is not None
        node.nmt.state = "OPERATIONAL"
        # SDO reads after the NMT start: the drive handles frames in order, so once these are
        # answered it is operational, and the loop starts from its present state.
        sw = self.read_sdo(obj.STATUSWORD)
        self.seq = DriveSequencing()
        self.seq.observe(sw, decode_statusword(sw))
        self._feedback_values = (sw, self.read_sdo(obj.CURRENT_ACTUAL),
                                 self.read_sdo(obj.ERROR_CODE), self.read_sdo(obj.POSITION_ACTUAL),
                                 self.read_sdo(obj.VELOCITY_ACTUAL))
        self.unwrap = PositionUnwrapper()
        self.stats = PdoStats()

    def _check_device(self) -> None:
        try:
            device_type = self.read_sdo(obj.DEVICE_TYPE)
        except SdoAbortedError as exc:
            raise DriveError(f"canopen node {self.config.node_id}: cannot read 0x1000 device "
                             f"type ({exc})") from exc
        if device_type & 0xFFFF != obj.CIA402_PROFILE:
            raise DriveConfigError(
                f"canopen.node_id (node {self.config.node_id}) 0x1000 device type",
                f"0x{device_type:08X}", "a CiA 402 drive (device profile 402 = 0x0192)")
        self.identity = {"device_type": device_type}
        for sub, name in ((1, "vendor_id"), (2, "product_code"), (3, "revision")):
            value = self._read_optional(obj.IDENTITY, sub)
            if value is not None:
                self.identity[name] = value
        modes = self._read_optional(obj.SUPPORTED_DRIVE_MODES)
        if modes is not None and not modes & obj.SUPPORTS_CST_BIT:
            raise DriveConfigError("0x6502 supported drive modes", f"0x{modes:08X}",
                                   "a drive supporting cyclic synchronous torque (bit 9)")

    def _read_units(self) -> ElmoUnits:
        rated_ma = self.read_sdo(obj.MOTOR_RATED_CURRENT)
        bits = 18
        increments = self._read_optional(obj.POSITION_ENCODER_RESOLUTION, 1)
        revolutions = self._read_optional(obj.POSITION_ENCODER_RESOLUTION, 2)
        if increments is not None:
            per_rev = increments // revolutions if revolutions else 0
            if revolutions in (None, 0) or increments % revolutions or per_rev <= 0 \
                    or per_rev & (per_rev - 1):
                raise DriveConfigError(
                    "0x608F position encoder resolution", f"{increments}/{revolutions}",
                    "a power of two of counts per motor revolution (2**8 .. 2**30)")
            bits = per_rev.bit_length() - 1
        units = ElmoUnits.from_rated_current_ma(rated_ma, bits)
        peak = self.config.peak_current_a
        if peak is not None:
            units.check_representable("peak_current", peak)
        return units

    def _write_max_current(self) -> None:
        """0x6073: the drive clamps its own current to the master's limit, so a master fault
        or a corrupted frame cannot ask for more; and a drive left at a lower limit (Elmo's
        default 3000 per-mille of a 30 A rated current is 90 A) would cut the 92 A burst."""
        limit = self.config.max_current_a
        units = self.units
        if not limit or units is None:
            return
        units.check_representable("iq_limit_a (0x6073 max current)", limit)
        permille = units.amps_to_permille(limit)
        try:
            self.write_sdo(obj.MAX_CURRENT, 0, permille)
        except DriveConfigError as exc:
            raise DriveConfigError(
                "iq_limit_a", limit,
                f"a current node {self.config.node_id} can deliver: it refused 0x6073 max "
                f"current = {permille} per-mille of its {units.rated_current_a:g} A rated "
                f"current ({exc.__cause__})") from exc
        held = self.read_sdo(obj.MAX_CURRENT)
        if held != permille:
            raise DriveConfigError("iq_limit_a (0x6073 max current)", limit,
                                   f"a limit node {self.config.node_id} keeps (wrote {permille} "
                                   f"per-mille, it holds {held})")

    def _wait_for_mode(self) -> None:
        deadline = time.monotonic() + self.config.mode_timeout_s
        while True:
            shown = self.read_sdo(obj.MODES_OF_OPERATION_DISPLAY)
            if shown == ModesOfOperation.CYCLIC_SYNC_TORQUE:
                return
            if time.monotonic() > deadline:
                raise DriveError(
                    f"canopen node {self.config.node_id}: 0x6061 shows mode {shown}, not 10 "
                    f"(cyclic synchronous torque) within canopen.mode_timeout_s = "
                    f"{self.config.mode_timeout_s:g} s")
            time.sleep(0.005)

    def _write_period(self) -> None:
        period_us = round(self.config.period_s * 1e6)
        self.write_sdo(obj.COMMUNICATION_CYCLE_PERIOD, 0, period_us)
        # 0x60C2: period = value * 10**index s, value an UNSIGNED8.
        for exponent in range(0, -7, -1):  # the largest time index that fits: 1 ms = 1 * 10**-3
            value = self.config.period_s / 10.0**exponent
            if abs(value - round(value)) < 1e-6 * max(1.0, value) and 1 <= round(value) <= 255:
                self.write_sdo(obj.INTERPOLATION_TIME_PERIOD, 1, round(value))
                self.write_sdo(obj.INTERPOLATION_TIME_PERIOD, 2, exponent)
                return
        raise DriveConfigError("control_period", self.config.period_s,
                               "a period expressible as n * 10**k s, n in 1..255 (0x60C2)")

    def _configure_pdos(self, network: canopen.Network) -> None:
        node = self.node
        assert node is not None
        nid = self.config.node_id
        wanted = {
            ("rpdo", 1): obj.RPDO1_OBJECTS,
            ("tpdo", 1): obj.TPDO1_OBJECTS,
            ("tpdo", 2): obj.TPDO2_OBJECTS,
        }
        for kind, maps, cob_base in (("rpdo", node.rpdo, RPDO_COB_BASE),
                                     ("tpdo", node.tpdo, TPDO_COB_BASE)):
            for number in range(1, PDO_COUNT + 1):
                objects = wanted.get((kind, number))
                self._save_pdo(kind, number, maps[number], objects, cob_base[number - 1] + nid)
        # Read everything back: what the drive holds is what the loop packs.
        self.layouts = {}
        for (kind, number), objects in wanted.items():
            self.layouts[f"{kind}{number}"] = self._verify_pdo(kind, number, objects,
                                                               (RPDO_COB_BASE if kind == "rpdo"
                                                                else TPDO_COB_BASE)[number - 1]
                                                               + nid)
        # The library's own PDO listeners are not needed in the loop: ours are lighter.
        for cob_id, subs in list(network.subscribers.items()):
            for cb in list(subs):
                if isinstance(getattr(cb, "__self__", None), canopen.pdo.PdoMap):
                    network.unsubscribe(cob_id, cb)
        rpdo = self.layouts["rpdo1"]
        self._rpdo_codec = rpdo.codec
        self._rpdo_order = (rpdo.position(obj.CONTROLWORD), rpdo.position(obj.TARGET_TORQUE))
        self.rpdo_msg = can.Message(arbitration_id=RPDO_COB_BASE[0] + nid,
                                    data=bytes(rpdo.size), is_extended_id=False)
        t1, t2 = self.layouts["tpdo1"], self.layouts["tpdo2"]
        self.slots = [TpdoSlot(TPDO_COB_BASE[0] + nid, t1, self),
                      TpdoSlot(TPDO_COB_BASE[1] + nid, t2, self)]
        self._t1_pos = (t1.position(obj.STATUSWORD), t1.position(obj.CURRENT_ACTUAL),
                        t1.position(obj.ERROR_CODE))
        self._t2_pos = (t2.position(obj.POSITION_ACTUAL), t2.position(obj.VELOCITY_ACTUAL))

    def _pdo_name(self, kind: str, number: int) -> str:
        base = RPDO_MAP if kind == "rpdo" else TPDO_MAP
        return f"{kind.upper()}{number} mapping (0x{base + number - 1:04X})"

    def _save_pdo(self, kind: str, number: int, pdo_map: canopen.pdo.PdoMap,
                  objects: tuple[MappedObject, ...] | None, cob_id: int) -> None:
        """Write one PDO with the library (invalidate, transmission type, mapping, validate);
        unused PDOs are left invalid so the drive sends/consumes nothing else."""
        name = self._pdo_name(kind, number)
        try:
            pdo_map.read()
            if objects is None:
                if not pdo_map.enabled:
                    return
                pdo_map.enabled = False
            else:
                pdo_map.clear()
                for entry in objects:
                    pdo_map.add_variable(entry.index, entry.subindex, entry.bits)
                pdo_map.cob_id = cob_id
                pdo_map.trans_type = TRANSMISSION_SYNC_EVERY
                pdo_map.event_timer = None
                pdo_map.inhibit_time = None
                pdo_map.enabled = True
            pdo_map.save()
        except SdoCommunicationError as exc:
            raise DriveError(f"canopen node {self.config.node_id} stopped answering SDOs while "
                             f"{name} was written") from exc
        except SdoAbortedError as exc:
            mapping = "[" + ", ".join(str(o) for o in objects) + "]" if objects else "disabled"
            raise DriveConfigError(
                f"canopen PDO {name}", mapping,
                f"a mapping node {self.config.node_id} accepts (it answered {exc})") from exc

    def _verify_pdo(self, kind: str, number: int, objects: tuple[MappedObject, ...],
                    cob_id: int) -> PdoLayout:
        comm = (RPDO_COMM if kind == "rpdo" else TPDO_COMM) + number - 1
        mapping = (RPDO_MAP if kind == "rpdo" else TPDO_MAP) + number - 1
        name = self._pdo_name(kind, number)
        count = self.read_sdo(mapping, 0)
        read_back = tuple(MappedObject.from_entry(self.read_sdo(mapping, s))
                          for s in range(1, count + 1))
        cob = self.read_sdo(comm, 1)
        ttype = self.read_sdo(comm, 2)
        problems = []
        if read_back != objects:
            problems.append("mapping reads back [" + ", ".join(str(o) for o in read_back) + "]")
        if cob & PDO_NOT_VALID or cob & COB_ID_MASK != cob_id:
            problems.append(f"COB-ID reads back 0x{cob:08X}")
        if ttype != TRANSMISSION_SYNC_EVERY:
            problems.append(f"transmission type reads back {ttype}")
        if problems:
            raise DriveConfigError(
                f"canopen PDO {name}", "[" + ", ".join(str(o) for o in objects) + "]",
                f"a mapping node {self.config.node_id} keeps (COB-ID 0x{cob_id:03X}, "
                f"transmission type 1); {'; '.join(problems)}")
        try:
            return PdoLayout.build(read_back, self.node.object_dictionary,
                                   receive=kind == "rpdo")
        except PdoLayoutError as exc:
            raise DriveConfigError(f"canopen PDO {name}", str(objects), str(exc)) from exc

    # -- the period -----------------------------------------------------------------------------
    def begin(self, controlword: int, target: int) -> can.Message:
        """This period's RPDO (returned, for the master to send before the SYNC); one more
        frame owed on each TPDO."""
        values = [0, 0]
        values[self._rpdo_order[0]] = controlword
        values[self._rpdo_order[1]] = target
        msg = self.rpdo_msg
        msg.data = bytearray(self._rpdo_codec.pack(*values))
        for slot in self.slots:
            slot.outstanding += 1
            slot.fresh = False
            slot.late_this_cycle = 0
        self.stats.cycles += 1
        return msg

    def finish(self) -> DriveFeedback:
        """After the reply deadline: write-offs, counts, this period's feedback decoded (the
        last values where a TPDO is missing)."""
        units = self.units
        stats = self.stats
        slot1, slot2 = self.slots
        fresh1, fresh2 = slot1.fresh, slot2.fresh
        for slot in self.slots:
            if slot.fresh or slot.late_this_cycle != 1:
                slot.misaligned_cycles = 0
                continue
            slot.misaligned_cycles += 1
            if slot.misaligned_cycles >= RESYNC_CYCLES and slot.outstanding >= 1:
                slot.outstanding -= 1  # the frame of an earlier SYNC is not coming
                slot.misaligned_cycles = 0
                stats.written_off += 1
        sw, cur, err, pos, vel = self._feedback_values
        if fresh1:
            t1 = slot1.layout.unpack(slot1.data)
            sw, cur, err = t1[self._t1_pos[0]], t1[self._t1_pos[1]], t1[self._t1_pos[2]]
        if fresh2:
            t2 = slot2.layout.unpack(slot2.data)
            pos, vel = t2[self._t2_pos[0]], t2[self._t2_pos[1]]
        self._feedback_values = (sw, cur, err, pos, vel)
        self.last_complete = fresh1 and fresh2
        if self.last_complete:
            stats.complete += 1
            stats.consecutive_missing = 0
        else:
            stats.missing_cycles += 1
            stats.consecutive_missing += 1
            if stats.consecutive_missing > stats.max_consecutive_missing:
                stats.max_consecutive_missing = stats.consecutive_missing
        state = decode_statusword(sw)
        fault = ""
        if stats.consecutive_missing >= self.config.max_missed_cycles:
            state = DriveState.DISCONNECTED
            fault = (f"no TPDO from canopen node {self.config.node_id} for "
                     f"{stats.consecutive_missing} periods")
        elif state in _FAULTS:
            fault = self._fault_text(err)
        return DriveFeedback(
            statusword=sw, state=state, error_code=err, position_counts=pos,
            velocity_counts_s=vel, current_permille=cur,
            motor_angle=units.counts_to_rad(self.unwrap.update(pos)),
            motor_speed=units.counts_s_to_rad_s(vel), iq_actual=units.permille_to_amps(cur),
            fault_text=fault,
        )

    def _fault_text(self, error_code: int) -> str:
        desc = EmcyError(error_code, 0, b"", 0.0).get_desc()
        text = f"drive fault 0x{error_code:04X}" + (f" ({desc})" if desc else "")
        detail = self._fault_detail() if self._fault_detail is not None else ""
        if detail:
            text += f": {detail}"
        return text

    def owed(self) -> int:
        return sum(max(s.outstanding, 0) for s in self.slots)


__all__ = ["RESYNC_CYCLES", "CanopenAxis", "PdoStats", "TpdoSlot"]
