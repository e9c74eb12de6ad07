"""CanopenDrive: the Drive interface over a real (or emulated) Elmo on CANopen.

Before the loop (open(), may block): bus, NMT pre-operational, SDO set-up (device type, CST
support, motor rated current 0x6075 -> units, encoder resolution, max current 0x6073 = the
master's current limit (written and read back, when given), mode 10 = cyclic synchronous
torque, interpolation period, controlword 0 = disabled), PDO mapping written with the canopen
library and read back (RPDO1 controlword + target torque; TPDO1 statusword + current actual +
error code; TPDO2 position + velocity; all transmission type 1 = every SYNC), NMT start.

In the loop (exchange(), never blocks past the period): pack RPDO1 (controlword from the
PowerSequencer, target in per-mille), send it and a SYNC, read this SYNC's TPDOs until the
reply deadline (a fraction of the period), decode. The library's p402 helpers (blocking) are
never used. Frames that miss their deadline are counted (PdoStats) and discarded when they come.

While open, the loop thread itself reads the bus (python-can's notifier thread is stopped):
one thread hand-over less per frame, so the reply is seen sooner and with less jitter. Other
frames (EMCY, heartbeat, SDO answers) are passed on to the canopen library from there, so SDO
calls from another thread work while the loop runs; the notifier is back for close().

This module knows nothing of what is behind the bus. The emulated Elmo (canopen.emulate) is
assembled by the backend factory (evrr_drivers.backends), which hands CanopenDrive only
callables: open_bus (the master's end of a private bus), on_release, fault_detail, sim_truth.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable
from evrr_msgs_py.drive import DriveRequestKind, DriveState
from evrr_msgs_py.sim import SimTruth

from ..cia402 import DISABLE_VOLTAGE, ModesOfOperation, decode_statusword
from ..drive import DriveFeedback, DriveSequencing, SequencedDrive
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

log = logging.getLogger(__name__)

SYNC_COB_ID = 0x80
_CLOSE_CYCLES = 20  # periods close() may take to bring the drive to SWITCH_ON_DISABLED
_MAX_FRAMES_BETWEEN_CYCLES = 64  # bounds the settling read at the start of a period
RESYNC_CYCLES = 5  # periods of 'one late frame, no fresh one' before a frame counts as lost
_NOT_POWERED = (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON,
                DriveState.FAULT, DriveState.DISCONNECTED)


@dataclass(slots=True)
class PdoStats:
    """Counts of the cyclic exchange (frames, not time: timing is the loop's business)."""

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


class _TpdoSlot:
    """Reception state of one TPDO: frames owed (one per SYNC) and the newest fresh data.

    A frame that arrives while more than one is owed answers an earlier SYNC (late) and is
    dropped. A frame that never comes (lost) would shift that count for ever: every later
    frame would look late, exactly one per period. A late drive catching up sends several per
    period, a stalled one none; so RESYNC_CYCLES periods in a row with exactly one late frame
    and no fresh one mean a lost frame, which is then written off. A drive that instead lags
    by more than a period for that long gets one frame taken for the next SYNC's (data one
    period old) and the next counted unexpected: bounded, and visible in PdoStats.
    """

    __slots__ = ("cob_id", "data", "fresh", "late_this_cycle", "layout", "misaligned_cycles",
                 "outstanding", "received")

    def __init__(self, cob_id: int, layout: PdoLayout) -> None:
        self.cob_id = cob_id
        self.layout = layout
        self.outstanding = 0
        self.late_this_cycle = 0
        self.misaligned_cycles = 0
        self.data = bytes(layout.size)
        self.fresh = False
        self.received = 0


def _never() -> bool:
    return False


def _channel_value(interface: str, channel: str) -> str | int:
    # python-can adapters such as kvaser/ixxat number their channels.
    return int(channel) if interface != "virtual" and channel.isdigit() else channel


class CanopenDrive(SequencedDrive):
    """The canopen backend. config: a CanopenConfig, or the mapping it is read from:
    'canopen.*' parameters (see config.CANOPEN_PARAM_SPECS; flat dotted keys or a nested
    'canopen' section), 'control_period' [s], 'max_current_a', 'lockstep_reply_timeout_s',
    'peak_current'. Validated at construction (DriveConfigError naming the key).

    Where the bus comes from: bus, an already-open python-can bus the caller keeps (tests);
    else open_bus(), called by every open() (the drive shuts that bus down when it lets go);
    else can.Bus(canopen.interface, canopen.channel, canopen.bitrate). on_release() is called
    after the drive let go of its bus (close(), a failed open()). fault_detail() is the
    device's own words for a fault, added to the fault text; sim_truth(stamp_ns) the ground
    truth of a simulated device. The factory passes these for the emulated drive."""

    backend_name = "canopen"

    def __init__(self, config: CanopenConfig | Mapping[str, Any] | None = None, *,
                 bus: can.BusABC | None = None,
                 open_bus: Callable[[], can.BusABC] | None = None,
                 on_release: Callable[[], None] | None = None,
                 fault_detail: Callable[[], str] | None = None,
                 sim_truth: Callable[[int | None], SimTruth | None] | None = None) -> None:
        if isinstance(config, CanopenConfig):
            self.config = config
        else:
            self.config = CanopenConfig.from_mapping(config or {})[0]
        if self.config.emulate and bus is None and open_bus is None:
            # Hosting the emulated drive is the factory's job; alone this would open a CAN
            # adapter while the configuration says there is none.
            raise DriveConfigError(
                "canopen.emulate", True,
                "false for a CanopenDrive made directly (the emulated drive is assembled by "
                "evrr_drivers.backends.make_drive('canopen', ...), which passes its bus)")
        self._given_bus = bus
        self._open_bus_hook = open_bus
        self._on_release = on_release
        self._fault_detail = fault_detail
        self._sim_truth = sim_truth
        self._units: ElmoUnits | None = None
        self.stats = PdoStats()
        self.identity: dict[str, int] = {}
        self.layouts: dict[str, PdoLayout] = {}
        self._seq = DriveSequencing()
        self._unwrap = PositionUnwrapper()
        self._bus: can.BusABC | None = None
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._slots: list[_TpdoSlot] = []
        self._slot_by_cob: dict[int, _TpdoSlot] = {}
        self._pumping = False  # True while exchange() reads the bus (no notifier thread)
        self._rpdo_msg: can.Message | None = None
        self._sync_msg = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)
        self._operational = False
        self._opened = False
        self._closed = False
        self._last_emcy: EmcyError | None = None
        self._feedback_values = (0, 0, 0, 0, 0)  # statusword, current, error, position, velocity
        self.last_complete = False  # the last exchange got all its TPDOs before the deadline

    # ----------------------------------------------------------------------------- properties
    @property
    def units(self) -> ElmoUnits:  # type: ignore[override]
        if self._units is None:
            raise DriveError("canopen drive units are read from the drive (0x6075) in open()")
        return self._units

    @property
    def last_emcy(self) -> EmcyError | None:
        """The newest emergency message of the drive (code, error register)."""
        return self._last_emcy

    @property
    def control_period(self) -> float:
        return self.config.period_s

    @property
    def node_id(self) -> int:
        return self.config.node_id

    # ----------------------------------------------------------------------------- open
    def open(self) -> None:
        if self._closed:
            raise DriveError("canopen drive was closed; make a new one")
        if self._opened:
            return
        try:
            self._open_bus()
            self._configure()
        except BaseException:
            self._teardown(best_effort_disable=True)
            raise
        self._opened = True

    def _open_bus(self) -> None:
        cfg = self.config
        interface, channel = cfg.interface, cfg.channel
        if self._given_bus is not None:
            self._bus = self._given_bus
        elif self._open_bus_hook is not None:
            self._bus = self._open_bus_hook()
        else:
            try:
                self._bus = can.Bus(interface=interface,
                                    channel=_channel_value(interface, channel),
                                    bitrate=cfg.bitrate)
            except Exception as exc:  # adapters fail with OSError, CanError, NameError, ...
                raise DriveConfigError(
                    "canopen.interface/canopen.channel", f"{interface}:{channel}",
                    f"a CAN interface that exists and opens on this machine "
                    f"({type(exc).__name__}: {exc})") from exc
        self._network = canopen.Network(self._bus)
        self._node = canopen.RemoteNode(cfg.node_id, str(obj.elmo_eds_path()))
        self._network.add_node(self._node)
        self._node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        self._node.sdo.MAX_RETRIES = 1
        self._node.emcy.add_callback(self._on_emcy)
        self._network.NOTIFIER_CYCLE = 0.05  # bounds how long close() waits for the rx thread
        self._network.connect()

    # -- SDO helpers ---------------------------------------------------------------------------
    def _what(self, index: int, subindex: int) -> str:
        assert self._node is not None
        od = self._node.object_dictionary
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
        assert self._node is not None
        entry = self._node.sdo[index]
        return entry if isinstance(entry, SdoVariable) else entry[subindex]

    def read_sdo(self, index: int, subindex: int = 0) -> int:
        """Read one object (blocking; set-up and diagnostics only, never in the loop). While
        the drive is open the answer is read by exchange(): call it from another thread while
        the loop runs (it then takes up to a period longer)."""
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
    def _configure(self) -> None:
        cfg = self.config
        node = self._node
        assert node is not None
        node.nmt.state = "PRE-OPERATIONAL"  # PDOs off while we configure
        self._check_device()
        self.write_sdo(obj.CONTROLWORD, 0, DISABLE_VOLTAGE)  # whatever it did before: disabled
        self._units = self._read_units()
        self._write_max_current()
        self.write_sdo(obj.MODES_OF_OPERATION, 0, int(ModesOfOperation.CYCLIC_SYNC_TORQUE))
        self._wait_for_mode()
        self._write_period()
        self.write_sdo(obj.PRODUCER_HEARTBEAT_TIME, 0, cfg.heartbeat_ms)
        self._configure_pdos()
        node.nmt.state = "OPERATIONAL"
        # SDO reads after the NMT start: the drive handles frames in order, so once these are
        # answered it is operational, and the loop starts from its present state.
        sw = self.read_sdo(obj.STATUSWORD)
        self._seq = DriveSequencing()
        self._seq.observe(sw, decode_statusword(sw))
        self._feedback_values = (sw, self.read_sdo(obj.CURRENT_ACTUAL),
                                 self.read_sdo(obj.ERROR_CODE), self.read_sdo(obj.POSITION_ACTUAL),
                                 self.read_sdo(obj.VELOCITY_ACTUAL))
        self._unwrap = PositionUnwrapper()
        self.stats = PdoStats()
        self._stop_notifier()  # from here on the loop thread reads the bus
        self._operational = True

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
        units = self._units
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

    def _configure_pdos(self) -> None:
        node = self._node
        assert node is not None and self._network is not None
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
        for cob_id, subs in list(self._network.subscribers.items()):
            for cb in list(subs):
                if getattr(cb, "__self__", None) is not None and \
                        isinstance(cb.__self__, canopen.pdo.PdoMap):
                    self._network.unsubscribe(cob_id, cb)
        rpdo = self.layouts["rpdo1"]
        self._rpdo_codec = rpdo.codec
        self._rpdo_order = (rpdo.position(obj.CONTROLWORD), rpdo.position(obj.TARGET_TORQUE))
        self._rpdo_msg = can.Message(arbitration_id=RPDO_COB_BASE[0] + nid,
                                     data=bytes(rpdo.size), is_extended_id=False)
        t1, t2 = self.layouts["tpdo1"], self.layouts["tpdo2"]
        self._slots = [_TpdoSlot(TPDO_COB_BASE[0] + nid, t1), _TpdoSlot(TPDO_COB_BASE[1] + nid, t2)]
        self._t1_pos = (t1.position(obj.STATUSWORD), t1.position(obj.CURRENT_ACTUAL),
                        t1.position(obj.ERROR_CODE))
        self._t2_pos = (t2.position(obj.POSITION_ACTUAL), t2.position(obj.VELOCITY_ACTUAL))
        self._slot_by_cob = {slot.cob_id: slot for slot in self._slots}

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
            return PdoLayout.build(read_back, self._node.object_dictionary,
                                   receive=kind == "rpdo")
        except PdoLayoutError as exc:
            raise DriveConfigError(f"canopen PDO {name}", str(objects), str(exc)) from exc

    # ----------------------------------------------------------------------------- callbacks
    def _on_tpdo(self, slot: _TpdoSlot, data: bytearray, between_cycles: bool) -> None:
        """One frame owed per SYNC; while more than one is owed the frame belongs to an
        earlier SYNC whose deadline has passed (late: dropped). between_cycles: read before
        this cycle's SYNC went out, so late whatever the count says."""
        slot.received += 1
        stats = self.stats
        stats.frames_received += 1
        if slot.outstanding <= 0:
            stats.unexpected_frames += 1
            return
        slot.outstanding -= 1
        if between_cycles:
            stats.late_frames += 1
            return
        if slot.outstanding > 0:
            stats.late_frames += 1
            slot.late_this_cycle += 1
            return
        slot.data = bytes(data)
        slot.fresh = True

    def _read_bus(self, deadline: float, done, *, between_cycles: bool = False,
                  limit: int = 1 << 30) -> None:
        """Read and dispatch frames until done(), the deadline (perf_counter time) or limit
        frames; a deadline in the past reads only what is already queued."""
        bus = self._bus
        network = self._network
        assert bus is not None and network is not None
        by_cob = self._slot_by_cob
        for _ in range(limit):
            if done():
                return
            remaining = deadline - time.perf_counter()
            try:
                msg = bus.recv(remaining if remaining > 0.0 else 0.0)
            except can.CanError as exc:
                log.warning("canopen: receiving failed: %s", exc)
                return
            if msg is None:
                return
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            slot = by_cob.get(msg.arbitration_id)
            if slot is not None:
                self._on_tpdo(slot, msg.data, between_cycles)
            else:
                network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _stop_notifier(self) -> None:
        network = self._network
        if network is not None and network.notifier is not None:
            network.notifier.stop(1.0)
            network.notifier = None
        self._pumping = True

    def _start_notifier(self) -> None:
        network = self._network
        if network is not None and network.bus is not None and network.notifier is None:
            network.notifier = can.Notifier(network.bus, network.listeners,
                                            network.NOTIFIER_CYCLE)
        self._pumping = False

    def _on_emcy(self, error: EmcyError) -> None:
        self._last_emcy = error

    # ----------------------------------------------------------------------------- the loop
    def request(self, kind: DriveRequestKind) -> None:
        self._seq.request(kind)

    def safe_stop(self, reason: str) -> None:
        self._seq.safe_stop(reason)

    def exchange(self, iq_target: float) -> DriveFeedback:
        t_start = time.perf_counter()
        self._check_operational()
        seq = self._seq
        controlword = seq.next_controlword()
        target = self._units.amps_to_permille(seq.gate_target(iq_target))  # type: ignore[union-attr]
        feedback = self._cycle(controlword, target, t_start)
        seq.observe(feedback.statusword, feedback.state)
        return feedback

    def exchange_controlword(self, controlword: int, target_permille: int) -> DriveFeedback:
        """One period with a raw controlword and target (per-mille), bypassing the sequencer
        and the target gating: for commissioning tools and protocol tests only."""
        t_start = time.perf_counter()
        self._check_operational()
        target = max(-32768, min(32767, int(target_permille)))
        feedback = self._cycle(int(controlword) & 0xFFFF, target, t_start)
        self._seq.observe(feedback.statusword, feedback.state)
        return feedback

    def _check_operational(self) -> None:
        if not self._operational:
            raise DriveError("canopen drive not open (call open() first)" if not self._closed
                             else "canopen drive closed")

    def _cycle(self, controlword: int, target: int, t_start: float) -> DriveFeedback:
        """RPDO + SYNC out, this SYNC's TPDOs in (until the reply deadline), decoded."""
        units = self._units
        assert units is not None and self._bus is not None and self._rpdo_msg is not None
        values = [0, 0]
        values[self._rpdo_order[0]] = controlword
        values[self._rpdo_order[1]] = target
        msg = self._rpdo_msg
        msg.data = bytearray(self._rpdo_codec.pack(*values))
        slots = self._slots
        stats = self.stats
        # Frames that came since the last deadline answer earlier SYNCs: settle them first.
        self._read_bus(0.0, _never, between_cycles=True, limit=_MAX_FRAMES_BETWEEN_CYCLES)
        for slot in slots:
            slot.outstanding += 1
            slot.fresh = False
            slot.late_this_cycle = 0
        try:
            with self._network.send_lock:  # type: ignore[union-attr]
                self._bus.send(msg)
                self._bus.send(self._sync_msg)
        except can.CanError as exc:
            log.warning("canopen: sending RPDO/SYNC failed: %s", exc)
        stats.cycles += 1
        slot1, slot2 = slots
        self._read_bus(t_start + self.config.reply_timeout_s,
                       lambda: slot1.fresh and slot2.fresh)
        fresh1, fresh2 = slot1.fresh, slot2.fresh
        data1, data2 = slot1.data, slot2.data
        for slot in slots:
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
            t1 = slot1.layout.unpack(data1)
            sw, cur, err = t1[self._t1_pos[0]], t1[self._t1_pos[1]], t1[self._t1_pos[2]]
        if fresh2:
            t2 = slot2.layout.unpack(data2)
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
        elif state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            fault = self._fault_text(err)
        return DriveFeedback(
            statusword=sw, state=state, error_code=err, position_counts=pos,
            velocity_counts_s=vel, current_permille=cur,
            motor_angle=units.counts_to_rad(self._unwrap.update(pos)),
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

    def drain(self, timeout: float = 0.05) -> int:
        """Read (blocking, from the loop's thread, not inside a period) until no TPDO is owed
        or the timeout; returns how many are still owed, i.e. never came."""
        if self._pumping:
            slots = self._slots
            self._read_bus(time.perf_counter() + timeout,
                           lambda: all(s.outstanding <= 0 for s in slots))
        owed = sum(max(s.outstanding, 0) for s in self._slots)
        self.stats.outstanding = owed
        return owed

    # ----------------------------------------------------------------------------- close
    def close(self) -> None:
        if self._closed:
            return
        if self._operational:
            try:
                self._seq.request(DriveRequestKind.DISABLE)
                period = self.config.period_s
                for _ in range(_CLOSE_CYCLES):
                    if self._seq.state in _NOT_POWERED:
                        break
                    t0 = time.perf_counter()
                    self.exchange(0.0)
                    rest = period - (time.perf_counter() - t0)
                    if rest > 0:
                        time.sleep(rest)
                self.drain(timeout=2 * self.config.period_s)
            except Exception as exc:  # closing must go on: the bus is released below
                log.warning("canopen: disabling through PDOs failed: %s", exc)
        self._teardown(best_effort_disable=True)
        self._closed = True

    def _teardown(self, *, best_effort_disable: bool) -> None:
        self._operational = False
        node, network = self._node, self._network
        self._start_notifier()  # SDO answers need a reader again
        if node is not None and network is not None and network.bus is not None:
            if best_effort_disable:
                try:
                    node.sdo.RESPONSE_TIMEOUT = min(self.config.sdo_timeout_s, 0.1)
                    node.sdo[obj.CONTROLWORD].raw = DISABLE_VOLTAGE
                except Exception as exc:  # a silent drive: nothing more to do here
                    log.info("canopen: SDO disable at close failed: %s", exc)
            try:
                node.nmt.state = "PRE-OPERATIONAL"
            except Exception as exc:
                log.info("canopen: NMT pre-operational at close failed: %s", exc)
        if network is not None:
            if self._given_bus is None:
                network.disconnect()
            elif network.notifier is not None:
                network.notifier.stop()
        self._network = None
        self._node = None
        self._bus = None
        if self._on_release is not None:
            self._on_release()

    def sim_truth(self, stamp_ns: int | None = None) -> SimTruth | None:
        """Ground truth of a simulated device behind the bus (the sim_truth source given, the
        emulated drive's plant); None on hardware."""
        return self._sim_truth(stamp_ns) if self._sim_truth is not None else None

    def __repr__(self) -> str:
        cfg = self.config
        state = "closed" if self._closed else "open" if self._opened else "not open"
        where = "emulated" if cfg.emulate else f"{cfg.interface}:{cfg.channel}"
        return f"CanopenDrive({state}, node {cfg.node_id} on {where}, period={cfg.period_s})"


__all__ = ["CanopenDrive", "PdoStats"]
