"""An emulated Elmo CANopen slave: a canopen LocalNode with elmo.eds on a python-can bus, and
the simulated Elmo drive (evrr_drivers.sim.simulated_elmo.SimulatedElmoDrive, the same device
and plant the sim backend uses) behind it.

Protocol behaviour (CiA 301 as the master relies on it):
- NMT: boots (boot-up frame) into PRE-OPERATIONAL; PDOs are processed only in OPERATIONAL.
- SDO: served by the library's SdoServer on the object dictionary; writes to PDO
  communication/mapping objects are checked like a drive checks them (mapping only while the
  PDO is invalid, sub 0 = 0 while entries change, objects must exist, be mappable and fit 64
  bits) and refused with the standard abort code otherwise.
- SYNC (COB-ID from 0x1005): takes the newest synchronous RPDO data (controlword, target
  torque), steps the device exactly one period, stores the results in the object dictionary
  and transmits every valid synchronous TPDO (transmission types 1..240: every n-th SYNC).
  The target is passed only in cyclic synchronous torque mode (0x6061 = 10), else zero.
- EMCY on a new fault (error code 0x603F, error register 0x1001).
Every callback runs in the slave's own python-can notifier thread. Several slaves (one node id
each, the N drives of one bus) can share one network (EmulatedBus): one bus end and one
notifier thread for all of them, which take each SYNC in the order they were started.
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can
import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError

from ..cia402 import ModesOfOperation
from ..units import ElmoUnits
from . import objects as obj
from .pdo_layout import (
    COB_ID_MASK,
    MAX_MAPPED_OBJECTS,
    PDO_COUNT,
    PDO_NOT_VALID,
    RPDO_COMM,
    RPDO_MAP,
    TPDO_COMM,
    TPDO_MAP,
    MappedObject,
    PdoLayout,
    PdoLayoutError,
    od_variable,
)

log = logging.getLogger(__name__)

ABORT_DEVICE_STATE = 0x08000022  # data cannot be transferred because of the present device state
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_CANNOT_STORE = 0x08000020

SUPPORTED_MODES = (ModesOfOperation.NO_MODE, ModesOfOperation.CYCLIC_SYNC_TORQUE)

_U8, _I8, _U16, _I16, _U32, _I32 = (struct.Struct(f) for f in ("<B", "<b", "<H", "<h", "<I", "<i"))


class SlaveDevice(Protocol):
    """What the slave needs from the device behind it (SimulatedElmoDrive satisfies it)."""

    units: ElmoUnits

    def step(self, controlword: int, target_permille: int) -> tuple[int, int, int, int, int]:
        """Advance one period; (statusword, position_counts, velocity_counts_s,
        current_permille, error_code)."""
        ...


@dataclass(slots=True)
class SlaveCounters:
    syncs: int = 0  # SYNCs processed (in OPERATIONAL)
    rpdos: int = 0  # RPDO frames received
    syncs_without_rpdo: int = 0  # SYNCs with no new RPDO data since the previous one
    tpdos_sent: int = 0
    sdo_aborts: int = 0  # PDO configuration writes refused


@dataclass(frozen=True, slots=True)
class _Pdo:
    number: int  # 1..4
    cob_id: int
    transmission_type: int
    layout: PdoLayout


def _open_od(source: ObjectDictionary | str | Path | None, node_id: int) -> ObjectDictionary:
    if isinstance(source, ObjectDictionary):
        return source
    return canopen.import_od(str(source or obj.elmo_eds_path()), node_id)


class EmulatedElmoSlave:
    """The emulated drive on a python-can bus. start() / stop(), or use as a context manager.

    device: the simulated drive stepped once per SYNC. object_dictionary: elmo.eds by default;
    tests pass a modified one (an entry missing or read-only) to see the master's error.
    overrides: {(index, subindex): value} written into the object dictionary after the
    device's own values (e.g. a wrong 0x6075 for a units test). bus: an already-open
    python-can bus (else one is opened from interface/channel/bitrate). network: a connected
    canopen network shared with other slaves (EmulatedBus; then bus and channel are its).
    on_sync(controlword, target, result): called for every SYNC processed, after the step,
    before the TPDOs go out.
    """

    def __init__(
        self,
        device: SlaveDevice,
        *,
        node_id: int = 1,
        interface: str = "virtual",
        channel: str = "evrr",
        bitrate: int = 1_000_000,
        object_dictionary: ObjectDictionary | str | Path | None = None,
        overrides: Mapping[tuple[int, int], int] | None = None,
        bus: can.BusABC | None = None,
        network: canopen.Network | None = None,
        on_sync: Callable[[int, int, tuple[int, int, int, int, int]], None] | None = None,
    ) -> None:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise ValueError(f"node_id = {node_id!r}: allowed an integer in [1, 127]")
        self.device = device
        self.node_id = node_id
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.od = _open_od(object_dictionary, node_id)
        self._overrides = dict(overrides or {})
        self._max_current = 32767  # 0x6073 in per-mille of rated; set from the device in start()
        self._shared = network
        self._bus = network.bus if network is not None else bus
        self._own_bus = self._bus is None
        self.on_sync = on_sync
        self.counters = SlaveCounters()
        self.network: canopen.Network | None = None
        self.node: canopen.LocalNode | None = None
        self._store: dict[int, dict[int, bytes]] = {}
        self._rpdos: list[_Pdo] = []
        self._tpdos: list[_Pdo] = []
        self._rpdo_pending: dict[int, bytes] = {}
        self._subscribed: list[int] = []
        self._layouts_dirty = True
        self._sync_cob_id = 0x80
        self._last_error_code = 0
        self._started = False

    # ----------------------------------------------------------------------------- lifecycle
    def start(self) -> EmulatedElmoSlave:
        if self._started:
            return self
        if self._bus is None:
            self._bus = can.Bus(interface=self.interface, channel=self.channel,
                                bitrate=self.bitrate)
        self.network = self._shared if self._shared is not None else canopen.Network(self._bus)
        self.node = canopen.LocalNode(self.node_id, self.od)
        self._store = self.node.data_store
        self.network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self._init_objects()
        self.network.subscribe(0, self._on_nmt)  # after the node's own NMT handler
        if self._shared is None:
            self.network.NOTIFIER_CYCLE = 0.05  # bounds how long stop() waits for the rx thread
            self.network.connect()
        self._started = True
        self.node.nmt.send_command(0x81)  # reset node: boot-up frame
        self.node.nmt.send_command(0x80)  # -> PRE-OPERATIONAL (heartbeat from 0x1017)
        self._subscribe_sync()
        return self

    def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        assert self.network is not None and self.node is not None
        self.node.nmt.stop_heartbeat()
        if self._shared is not None:
            self._leave_shared_network()
        elif self._own_bus:
            self.network.disconnect()  # stops the notifier, shuts the bus down
            self._bus = None
        else:
            if self.network.notifier is not None:
                self.network.notifier.stop()
        self.network = None

    def _leave_shared_network(self) -> None:
        """This node's callbacks off the network; the network and its bus stay (EmulatedBus's)."""
        network = self.network
        mine = [(0, self._on_nmt), (self._sync_cob_id, self._on_sync)]
        mine += [(cob, self._on_rpdo) for cob in self._subscribed]
        for cob, callback in mine:
            if callback in network.subscribers.get(cob, ()):
                network.unsubscribe(cob, callback)
        self._subscribed = []
        if self.node_id in network.nodes:
            del network[self.node_id]  # the node's own SDO server and NMT handler

    def __enter__(self) -> EmulatedElmoSlave:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def match_scheduling(self, policy: int, priority: int) -> bool:
        """Run the slave's receive thread (where the device steps) under this scheduling
        policy/priority, e.g. the real-time loop's: an emulated drive stands for hardware that
        the host's load does not starve. False if not permitted or not supported."""
        notifier = self.network.notifier if self.network is not None else None
        if notifier is None or not hasattr(os, "sched_setscheduler"):
            return False
        done = False
        for reader in getattr(notifier, "_readers", []):
            tid = getattr(reader, "native_id", None)
            if tid is None:
                continue
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(priority))
                done = True
            except OSError as exc:
                log.info("emulated slave: scheduling policy %s not applied: %s", policy, exc)
        return done

    # ----------------------------------------------------------------------------- inspection
    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state if self.node is not None else "STOPPED"

    def read(self, index: int, subindex: int = 0) -> int:
        """An object's present value as the slave holds it (decoded)."""
        var = od_variable(self.od, index, subindex)
        if var is None:
            raise KeyError(f"0x{index:04X}:{subindex:02X} is not in the slave's dictionary")
        return var.decode_raw(self._raw(index, subindex))

    def mapping(self, kind: str, number: int) -> tuple[MappedObject, ...]:
        """The mapping stored in the slave's dictionary: kind 'rpdo' | 'tpdo', number 1..4."""
        base = {"rpdo": RPDO_MAP, "tpdo": TPDO_MAP}[kind] + number - 1
        count = self.read(base, 0)
        return tuple(MappedObject.from_entry(self.read(base, s)) for s in range(1, count + 1))

    def pdo_valid(self, kind: str, number: int) -> bool:
        base = {"rpdo": RPDO_COMM, "tpdo": TPDO_COMM}[kind] + number - 1
        return not self.read(base, 1) & PDO_NOT_VALID

    # ----------------------------------------------------------------------------- internals
    def _raw(self, index: int, subindex: int) -> bytes:
        try:
            return self._store[index][subindex]
        except KeyError:
            assert self.node is not None
            return self.node.get_data(index, subindex)

    def _put(self, index: int, subindex: int, data: bytes) -> None:
        self._store.setdefault(index, {})[subindex] = data

    def _put_value(self, index: int, subindex: int, value: int) -> None:
        var = od_variable(self.od, index, subindex)
        if var is None:
            return  # a reduced dictionary (test) without this object
        self._put(index, subindex, var.encode_raw(value))

    @property
    def max_current_permille(self) -> int:
        """0x6073 in force: the device never gets a target beyond +-this."""
        return self._max_current

    def _peak_permille(self) -> int:
        """The device's peak current in per-mille of its rated current (INTEGER16 range)."""
        config = getattr(self.device, "config", None)
        peak = getattr(config, "peak_current", None)
        if not isinstance(peak, int | float):
            return 32767
        return min(32767, self.device.units.amps_to_permille(float(peak)))

    def _init_objects(self) -> None:
        units = self.device.units
        self._put_value(obj.MOTOR_RATED_CURRENT, 0, units.rated_current_ma)
        self._put_value(obj.MOTOR_RATED_TORQUE, 0, units.rated_current_ma)
        self._put_value(obj.POSITION_ENCODER_RESOLUTION, 1, units.counts_per_rev)
        self._put_value(obj.POSITION_ENCODER_RESOLUTION, 2, 1)
        # Max current starts at the device's own peak (an Elmo's is capped by its peak limit).
        self._put_value(obj.MAX_CURRENT, 0, self._peak_permille())
        sw = getattr(self.device, "statusword", None)
        if isinstance(sw, int):
            self._put_value(obj.STATUSWORD, 0, sw)
        for (index, subindex), value in self._overrides.items():
            self._put_value(index, subindex, value)
        self._max_current = self._overrides.get((obj.MAX_CURRENT, 0), self._peak_permille())

    def _subscribe_sync(self) -> None:
        assert self.network is not None
        try:
            cob = self.read(obj.COB_ID_SYNC) & COB_ID_MASK
        except (KeyError, SdoAbortedError):
            cob = 0x80
        if self._on_sync in self.network.subscribers.get(self._sync_cob_id, ()):
            self.network.unsubscribe(self._sync_cob_id, self._on_sync)
        self._sync_cob_id = cob
        self.network.subscribe(cob, self._on_sync)

    # -- SDO write checks (called by LocalNode.set_data before the value is stored) ----------
    def _on_write(self, index: int, subindex: int, od, data: bytes, **_: object) -> None:
        try:
            self._check_write(index, subindex, od.decode_raw(data))
        except SdoAbortedError:
            self.counters.sdo_aborts += 1
            raise

    def _check_write(self, index: int, subindex: int, value: int) -> None:
        for comm, mapping, receive in ((RPDO_COMM, RPDO_MAP, True), (TPDO_COMM, TPDO_MAP, False)):
            if comm <= index < comm + PDO_COUNT:
                self._layouts_dirty = True
                if subindex == 1 and not value & PDO_NOT_VALID:
                    # Making a PDO valid: its mapping must be complete and consistent.
                    self._check_mapping(mapping + index - comm, receive)
                return
            if mapping <= index < mapping + PDO_COUNT:
                self._layouts_dirty = True
                if not self.read(comm + index - mapping, 1) & PDO_NOT_VALID:
                    raise SdoAbortedError(ABORT_DEVICE_STATE)  # mapping while the PDO is valid
                if subindex == 0:
                    if value > MAX_MAPPED_OBJECTS:
                        raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
                    if value:
                        self._check_mapping(index, receive, count=value)
                else:
                    if self.read(index, 0) != 0:
                        raise SdoAbortedError(ABORT_DEVICE_STATE)  # sub 0 must be 0 first
                    if value:
                        self._layout([MappedObject.from_entry(value)], receive)
                return
        if index == obj.MODES_OF_OPERATION:
            if value not in SUPPORTED_MODES:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            # The drive switches at once; the display follows.
            self._put_value(obj.MODES_OF_OPERATION_DISPLAY, 0, value)
        elif index in (obj.MOTOR_RATED_CURRENT, obj.MOTOR_RATED_TORQUE,
                       obj.POSITION_ENCODER_RESOLUTION):
            if value != self.read(index, subindex):
                raise SdoAbortedError(ABORT_CANNOT_STORE)  # fixed by the emulated motor
        elif index == obj.COB_ID_SYNC:
            self._layouts_dirty = True
        elif index == obj.MAX_CURRENT:
            if value > self._peak_permille():
                raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)  # beyond what the drive delivers
            self._max_current = value  # stored by the node once this check returns

    def _check_mapping(self, map_index: int, receive: bool, count: int | None = None) -> None:
        n = self.read(map_index, 0) if count is None else count
        entries = [MappedObject.from_entry(self.read(map_index, s)) for s in range(1, n + 1)]
        self._layout(entries, receive)

    def _layout(self, entries: list[MappedObject], receive: bool) -> PdoLayout:
        try:
            return PdoLayout.build(entries, self.od, receive=receive)
        except PdoLayoutError as exc:
            raise SdoAbortedError(exc.abort_code) from exc

    # -- NMT ----------------------------------------------------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        # The node's own handler has already changed the state. Entering OPERATIONAL: take
        # the PDO set-up now, so the first RPDO (sent right after NMT start) is received.
        if self.node is not None and self.node.nmt.state == "OPERATIONAL":
            self._rebuild_layouts()
        else:
            self._layouts_dirty = True

    def _rebuild_layouts(self) -> None:
        assert self.network is not None
        for cob in self._subscribed:
            self.network.unsubscribe(cob, self._on_rpdo)
        self._subscribed = []
        self._rpdos = self._read_pdos(RPDO_COMM, RPDO_MAP, receive=True)
        self._tpdos = self._read_pdos(TPDO_COMM, TPDO_MAP, receive=False)
        for pdo in self._rpdos:
            self.network.subscribe(pdo.cob_id, self._on_rpdo)
            self._subscribed.append(pdo.cob_id)
        self._rpdo_pending.clear()
        self._subscribe_sync()
        self._layouts_dirty = False

    def _read_pdos(self, comm: int, mapping: int, *, receive: bool) -> list[_Pdo]:
        pdos = []
        for n in range(PDO_COUNT):
            if comm + n not in self.od:
                continue
            cob = self.read(comm + n, 1)
            if cob & PDO_NOT_VALID:
                continue
            count = self.read(mapping + n, 0)
            entries = [MappedObject.from_entry(self.read(mapping + n, s))
                       for s in range(1, count + 1)]
            try:
                layout = PdoLayout.build(entries, self.od, receive=receive)
            except PdoLayoutError as exc:  # cannot happen after the write checks
                log.error("PDO 0x%04X unusable: %s", comm + n, exc)
                continue
            pdos.append(_Pdo(n + 1, cob & COB_ID_MASK, self.read(comm + n, 2), layout))
        return pdos

    # -- PDO / SYNC -------------------------------------------------------------------------
    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._rpdo_pending[can_id] = bytes(data)
        self.counters.rpdos += 1

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        node = self.node
        if node is None or node.nmt.state != "OPERATIONAL":
            return
        if self._layouts_dirty:
            self._rebuild_layouts()
        counters = self.counters
        counters.syncs += 1
        if not self._rpdo_pending:
            counters.syncs_without_rpdo += 1
        for pdo in self._rpdos:
            raw = self._rpdo_pending.pop(pdo.cob_id, None)
            if raw is None or len(raw) < pdo.layout.size:
                continue
            offset = 0
            for entry in pdo.layout.objects:
                size = entry.bits // 8
                self._put(entry.index, entry.subindex, raw[offset:offset + size])
                offset += size
        self._rpdo_pending.clear()

        controlword = _U16.unpack(self._raw(obj.CONTROLWORD, 0))[0]
        target = _I16.unpack(self._raw(obj.TARGET_TORQUE, 0))[0]
        mode = _I8.unpack(self._raw(obj.MODES_OF_OPERATION_DISPLAY, 0))[0]
        if mode != ModesOfOperation.CYCLIC_SYNC_TORQUE:
            target = 0
        # The drive's own limit on the commanded current (0x6073, per-mille of rated).
        limit = self._max_current
        target = max(-limit, min(limit, target))
        result = self.device.step(controlword, target)
        statusword, position, velocity, current, error_code = result
        self._put(obj.STATUSWORD, 0, _U16.pack(statusword & 0xFFFF))
        self._put(obj.POSITION_ACTUAL, 0, _I32.pack(position))
        self._put(obj.VELOCITY_ACTUAL, 0, _I32.pack(velocity))
        self._put(obj.CURRENT_ACTUAL, 0, _I16.pack(current))
        self._put(obj.TORQUE_ACTUAL, 0, _I16.pack(current))  # Elmo: rated torque = rated current
        self._put(obj.ERROR_CODE, 0, _U16.pack(error_code & 0xFFFF))
        if error_code != self._last_error_code:
            self._put(obj.ERROR_REGISTER, 0, _U8.pack(0x01 if error_code else 0x00))
            if error_code:
                node.emcy.send(error_code, 0x01)
            else:
                node.emcy.reset()
            self._last_error_code = error_code

        if self.on_sync is not None:  # before the TPDOs: whoever got them sees the record
            self.on_sync(controlword, target, result)
        count = counters.syncs
        for pdo in self._tpdos:
            ttype = pdo.transmission_type
            if not 1 <= ttype <= 240 or count % ttype:
                continue  # acyclic / event-driven types are not emulated
            payload = b"".join(self._raw(e.index, e.subindex) for e in pdo.layout.objects)
            self.network.send_message(pdo.cob_id, payload)
            counters.tpdos_sent += 1


class EmulatedBus:
    """Several emulated slaves on one bus end: one canopen network, one notifier thread (a real
    bus's drives each see every frame at once; here one thread steps them in turn, in the order
    they were added, on every SYNC). start() connects; add(device, node_id) starts a slave on
    it; stop() stops the slaves, then the network (and its bus, if opened here)."""

    def __init__(self, *, interface: str = "virtual", channel: str = "evrr",
                 bitrate: int = 1_000_000, bus: can.BusABC | None = None) -> None:
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self._bus = bus
        self._own_bus = bus is None
        self.network: canopen.Network | None = None
        self.slaves: list[EmulatedElmoSlave] = []

    def start(self) -> EmulatedBus:
        if self.network is not None:
            return self
        if self._bus is None:
            self._bus = can.Bus(interface=self.interface, channel=self.channel,
                                bitrate=self.bitrate)
        self.network = canopen.Network(self._bus)
        self.network.NOTIFIER_CYCLE = 0.05  # bounds how long stop() waits for the rx thread
        self.network.connect()
        return self

    def add(self, device: SlaveDevice, node_id: int, **options: object) -> EmulatedElmoSlave:
        """A slave for node_id on this bus, started (options: EmulatedElmoSlave's)."""
        if self.network is None:
            raise RuntimeError("EmulatedBus.add() before start()")
        if any(s.node_id == node_id for s in self.slaves):
            raise ValueError(f"node_id {node_id} is on this bus already")
        slave = EmulatedElmoSlave(device, node_id=node_id, interface=self.interface,
                                  channel=self.channel, bitrate=self.bitrate,
                                  network=self.network, **options)
        self.slaves.append(slave.start())
        return slave

    def match_scheduling(self, policy: int, priority: int) -> bool:
        """The one receive thread (where every device steps) under this scheduling."""
        return self.slaves[0].match_scheduling(policy, priority) if self.slaves else False

    def stop(self) -> None:
        for slave in reversed(self.slaves):
            slave.stop()
        self.slaves = []
        if self.network is None:
            return
        if self._own_bus:
            self.network.disconnect()  # stops the notifier, shuts the bus down
            self._bus = None
        elif self.network.notifier is not None:
            self.network.notifier.stop()
        self.network = None

    def __enter__(self) -> EmulatedBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
