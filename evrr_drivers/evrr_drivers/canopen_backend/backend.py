"""The canopen backend: N Elmo drives (one CANopen node each) on one bus, one SYNC per period.

CanopenAxes is the master (the driver's DriveAxes): one python-can bus, one canopen.Network, a
CanopenAxis per node (axis.py: its SDO set-up, PDO mapping, its half of the exchange).
CanopenDrive is the one-node view of it with the one-drive Drive interface (tools, tests).

Before the loop (open(), may block): bus, then every node's SDO set-up in axis order (each
read back), then every node's NMT start.

In the loop (exchange(), never blocks past the period): every node's RPDO1 (controlword from
its PowerSequencer, target in per-mille), then ONE SYNC, then every node's TPDOs read until the
reply deadline (a fraction of the period), each decoded. The library's p402 helpers (blocking)
are never used. Frames that miss their deadline are counted per node (PdoStats) and discarded
when they come; a node silent for canopen.max_missed_cycles periods reads DISCONNECTED.

While open, the loop thread itself reads the bus (python-can's notifier thread is stopped):
one thread hand-over less per frame, so the reply is seen sooner and with less jitter. Other
frames (EMCY, heartbeat, SDO answers) are passed on to the canopen library from there, so SDO
calls from another thread work while the loop runs; the notifier is back for close().

This module knows nothing of what is behind the bus. The emulated Elmo (canopen.emulate) is
assembled by the backend factory (evrr_drivers.backends), which hands the master only
callables: open_bus (the master's end of a private bus), on_release, fault details, sim_truth.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from evrr_msgs_py.drive import DriveRequestKind, DriveState
from evrr_msgs_py.sim import SimTruth

from ..backends import SequencedAxes
from ..cia402 import DISABLE_VOLTAGE
from ..drive import DriveFeedback, DriveSequencing, SequencedDrive
from ..units import DriveConfigError, DriveError, ElmoUnits
from . import objects as obj
from .axis import CanopenAxis, PdoStats, TpdoSlot
from .config import CanopenConfig
from .pdo_layout import PdoLayout

log = logging.getLogger(__name__)

SYNC_COB_ID = 0x80
_CLOSE_CYCLES = 20  # periods close() may take to bring the drives to SWITCH_ON_DISABLED
_MAX_FRAMES_BETWEEN_CYCLES = 64  # per node: bounds the settling read at the start of a period
_NOT_POWERED = (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON,
                DriveState.FAULT, DriveState.DISCONNECTED)
# Settings of a node that may differ between the axes of one bus; the rest is the bus's.
_PER_NODE_NEUTRAL = {"node_id": 1, "max_current_a": 0.0, "peak_current_a": None}
# Interfaces without a bit rate on a wire (no bus-load limit).
_NO_WIRE = ("virtual",)


def _never() -> bool:
    return False


def _channel_value(interface: str, channel: str) -> str | int:
    # python-can adapters such as kvaser/ixxat number their channels.
    return int(channel) if interface != "virtual" and channel.isdigit() else channel


def frame_bits(data_bytes: int) -> int:
    """Worst-case bits of a CAN 2.0A data frame on the wire: 47 fixed (with the 3-bit
    interframe space), the data, and a stuff bit per 4 bits of the stuffed region."""
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


# One node's frames each period: RPDO1 (4 bytes), TPDO1 (6), TPDO2 (8); the SYNC has none.
BITS_PER_NODE = frame_bits(4) + frame_bits(6) + frame_bits(8)
SYNC_BITS = frame_bits(0)


def _check_bus(configs: Sequence[CanopenConfig], names: Sequence[str]) -> None:
    """One bus: its settings the same for every axis, each node id once, and every period's
    frames fitting the bit rate (a wire only)."""
    first = configs[0]
    bus_settings = dataclasses.replace(first, **_PER_NODE_NEUTRAL)
    for cfg, name in zip(configs[1:], names[1:], strict=True):
        other = dataclasses.replace(cfg, **_PER_NODE_NEUTRAL)
        if other != bus_settings:
            differ = [f.name for f in dataclasses.fields(CanopenConfig)
                      if getattr(other, f.name) != getattr(bus_settings, f.name)]
            raise DriveConfigError(
                f"canopen.{differ[0]} (axis '{name}')", getattr(cfg, differ[0]),
                f"the bus's value {getattr(first, differ[0])!r}: one bus, one setting for "
                "every axis")
    ids = [cfg.node_id for cfg in configs]
    if len(set(ids)) != len(ids):
        raise DriveConfigError("canopen.node_ids", ids, "each node id once (one per axis)")
    if first.emulate or first.interface in _NO_WIRE:
        return
    bits = SYNC_BITS + BITS_PER_NODE * len(configs)
    capacity = first.bitrate * first.period_s
    if bits > capacity:
        fit = max(0, int((capacity - SYNC_BITS) // BITS_PER_NODE))
        raise DriveConfigError(
            "canopen.node_ids", ids,
            f"at most {fit} node(s) on one bus at canopen.bitrate = {first.bitrate} and "
            f"{1 / first.period_s:g} Hz: each period needs up to {bits} bits (SYNC + "
            f"{BITS_PER_NODE} per node), the bus carries {capacity:g} (a lower control rate "
            "or a second bus)")


class CanopenAxes(SequencedAxes):
    """The canopen backend for N axes. configs: one CanopenConfig (or the mapping it is read
    from) per axis, in axis order; they differ only in node_id, max_current_a and
    peak_current_a (the rest is the bus's: DriveConfigError naming the first that differs);
    node ids unique. names: the axes' names (default 'knee' for one axis).

    Where the bus comes from: bus, an already-open python-can bus the caller keeps (tests);
    else open_bus(), called by every open() (the master shuts that bus down when it lets go);
    else can.Bus(canopen.interface, canopen.channel, canopen.bitrate). on_release() is called
    after the master let go of its bus (close(), a failed open()). fault_details[i]() is axis
    i's device's own words for a fault; sim_truth(stamp_ns) the ground truth of a simulated
    device (the first axis's). The factory passes these for the emulated drives."""

    backend_name = "canopen"

    def __init__(self, configs: Sequence[CanopenConfig | Mapping[str, Any]],
                 names: Sequence[str] | None = None, *,
                 bus: can.BusABC | None = None,
                 open_bus: Callable[[], can.BusABC] | None = None,
                 on_release: Callable[[], None] | None = None,
                 fault_details: Sequence[Callable[[], str] | None] | None = None,
                 sim_truth: Callable[[int | None], SimTruth | None] | None = None) -> None:
        cfgs = [c if isinstance(c, CanopenConfig) else CanopenConfig.from_mapping(c)[0]
                for c in configs]
        if not cfgs:
            raise DriveConfigError("canopen.node_ids", [], "at least one node (one per axis)")
        names = tuple(names) if names is not None else (
            ("knee",) if len(cfgs) == 1 else tuple(f"node{c.node_id}" for c in cfgs))
        if len(names) != len(cfgs):
            raise DriveConfigError("axes", list(names), f"{len(cfgs)} names, one per node")
        _check_bus(cfgs, names)
        if cfgs[0].emulate and bus is None and open_bus is None:
            # Hosting the emulated drive is the factory's job; alone this would open a CAN
            # adapter while the configuration says there is none.
            raise DriveConfigError(
                "canopen.emulate", True,
                "false for a CanopenDrive made directly (the emulated drive is assembled by "
                "evrr_drivers.backends.make_drive('canopen', ...), which passes its bus)")
        self.config = cfgs[0]  # the bus's settings (the reply deadline is read every period)
        self.names = names
        details = list(fault_details or [])
        self.axes = tuple(CanopenAxis(cfg, details[i] if i < len(details) else None)
                          for i, cfg in enumerate(cfgs))
        self._given_bus = bus
        self._open_bus_hook = open_bus
        self._on_release = on_release
        self._sim_truth = sim_truth
        self._bus: can.BusABC | None = None
        self._network: canopen.Network | None = None
        self._slot_by_cob: dict[int, TpdoSlot] = {}
        self._slots_total = 2 * len(cfgs)
        self._fresh = 0  # slots with this period's frame in
        self._pumping = False  # True while exchange() reads the bus (no notifier thread)
        self._sync_msg = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)
        self._operational = False
        self._opened = False
        self._closed = False
        self.syncs = 0  # SYNC frames sent

    # ----------------------------------------------------------------------------- properties
    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(a.node_id for a in self.axes)

    @property
    def control_period(self) -> float:
        return self.config.period_s

    # ----------------------------------------------------------------------------- open
    def open(self) -> None:
        if self._closed:
            raise DriveError("canopen drive was closed; make a new one")
        if self._opened:
            return
        try:
            self._open_bus()
            for axis in self.axes:
                axis.configure(self._network)
            for axis in self.axes:
                axis.start()
            self._slot_by_cob = {slot.cob_id: slot for a in self.axes for slot in a.slots}
            self._stop_notifier()  # from here on the loop thread reads the bus
            self._operational = True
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
        for axis in self.axes:
            axis.attach(self._network)
        self._network.NOTIFIER_CYCLE = 0.05  # bounds how long close() waits for the rx thread
        self._network.connect()

    # ----------------------------------------------------------------------------- frames
    def _on_tpdo(self, slot: TpdoSlot, data: bytearray, between_cycles: bool) -> None:
        """One frame owed per SYNC; while more than one is owed the frame belongs to an
        earlier SYNC whose deadline has passed (late: dropped). between_cycles: read before
        this cycle's SYNC went out, so late whatever the count says."""
        slot.received += 1
        stats = slot.axis.stats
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
        self._fresh += 1

    def _all_fresh(self) -> bool:
        return self._fresh >= self._slots_total

    def _read_bus(self, deadline: float, done: Callable[[], bool], *,
                  between_cycles: bool = False, limit: int = 1 << 30) -> None:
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

    # ----------------------------------------------------------------------------- the loop
    def request(self, kind: DriveRequestKind) -> None:
        for axis in self.axes:
            axis.seq.request(kind)

    def safe_stop(self, reason: str) -> None:
        for axis in self.axes:
            axis.seq.safe_stop(reason)

    def exchange(self, iq_targets: Sequence[float]) -> list[DriveFeedback]:
        t_start = time.perf_counter()
        self._check_operational()
        words = []
        for axis, iq in zip(self.axes, iq_targets, strict=True):
            seq = axis.seq
            words.append((seq.next_controlword(),
                          axis.units.amps_to_permille(seq.gate_target(iq))))  # type: ignore[union-attr]
        return self._cycle(words, t_start)

    def exchange_raw(self, words: Sequence[tuple[int, int]]) -> list[DriveFeedback]:
        """One period with a raw (controlword, target per-mille) per axis, bypassing the
        sequencers and the target gating: for commissioning tools and protocol tests only."""
        t_start = time.perf_counter()
        self._check_operational()
        return self._cycle([(int(cw) & 0xFFFF, max(-32768, min(32767, int(t))))
                            for cw, t in words], t_start)

    def _check_operational(self) -> None:
        if not self._operational:
            raise DriveError("canopen drive not open (call open() first)" if not self._closed
                             else "canopen drive closed")

    def _cycle(self, words: Sequence[tuple[int, int]], t_start: float) -> list[DriveFeedback]:
        """Every RPDO, then the SYNC, out; this SYNC's TPDOs in (until the reply deadline)."""
        bus = self._bus
        assert bus is not None
        axes = self.axes
        # Frames that came since the last deadline answer earlier SYNCs: settle them first.
        self._read_bus(0.0, _never, between_cycles=True,
                       limit=_MAX_FRAMES_BETWEEN_CYCLES * len(axes))
        msgs = [axis.begin(cw, target) for axis, (cw, target) in zip(axes, words, strict=True)]
        self._fresh = 0
        try:
            with self._network.send_lock:  # type: ignore[union-attr]
                for msg in msgs:
                    bus.send(msg)
                bus.send(self._sync_msg)
        except can.CanError as exc:
            log.warning("canopen: sending RPDO/SYNC failed: %s", exc)
        self.syncs += 1
        self._read_bus(t_start + self.config.reply_timeout_s, self._all_fresh)
        feedback = []
        for axis in axes:
            fb = axis.finish()
            axis.seq.observe(fb.statusword, fb.state)
            feedback.append(fb)
        return feedback

    def drain(self, timeout: float = 0.05) -> int:
        """Read (blocking, from the loop's thread, not inside a period) until no TPDO is owed
        or the timeout; returns how many are still owed, i.e. never came."""
        if self._pumping:
            slots = list(self._slot_by_cob.values())
            self._read_bus(time.perf_counter() + timeout,
                           lambda: all(s.outstanding <= 0 for s in slots))
        for axis in self.axes:
            axis.stats.outstanding = axis.owed()
        return sum(axis.stats.outstanding for axis in self.axes)

    # ----------------------------------------------------------------------------- close
    def close(self) -> None:
        if self._closed:
            return
        if self._operational:
            try:
                self.request(DriveRequestKind.DISABLE)
                period = self.config.period_s
                zeros = [0.0] * len(self.axes)
                for _ in range(_CLOSE_CYCLES):
                    if all(a.seq.state in _NOT_POWERED for a in self.axes):
                        break
                    t0 = time.perf_counter()
                    self.exchange(zeros)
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
        network = self._network
        self._start_notifier()  # SDO answers need a reader again
        if network is not None and network.bus is not None:
            for axis in self.axes:
                node = axis.node
                if node is None:
                    continue
                if best_effort_disable:
                    try:
                        node.sdo.RESPONSE_TIMEOUT = min(axis.config.sdo_timeout_s, 0.1)
                        node.sdo[obj.CONTROLWORD].raw = DISABLE_VOLTAGE
                    except Exception as exc:  # a silent drive: nothing more to do here
                        log.info("canopen: SDO disable of node %d at close failed: %s",
                                 axis.node_id, exc)
                try:
                    node.nmt.state = "PRE-OPERATIONAL"
                except Exception as exc:
                    log.info("canopen: NMT pre-operational of node %d at close failed: %s",
                             axis.node_id, exc)
        if network is not None:
            if self._given_bus is None:
                network.disconnect()
            elif network.notifier is not None:
                network.notifier.stop()
        for axis in self.axes:
            axis.node = None
        self._network = None
        self._bus = None
        if self._on_release is not None:
            self._on_release()

    def sim_truth(self, stamp_ns: int | None = None) -> SimTruth | None:
        """Ground truth of a simulated device behind the bus (the sim_truth source given, the
        first emulated drive's plant); None on hardware."""
        return self._sim_truth(stamp_ns) if self._sim_truth is not None else None

    def __repr__(self) -> str:
        cfg = self.config
        state = "closed" if self._closed else "open" if self._opened else "not open"
        where = "emulated" if cfg.emulate else f"{cfg.interface}:{cfg.channel}"
        nodes = ", ".join(str(a.node_id) for a in self.axes)
        return f"CanopenAxes({state}, nodes {nodes} on {where}, period={cfg.period_s})"


class CanopenDrive(SequencedDrive):
    """The canopen backend for one drive, with the one-drive Drive interface: a CanopenAxes of
    one node. config: a CanopenConfig, or the mapping it is read from: 'canopen.*' parameters
    (see config.CANOPEN_PARAM_SPECS; flat dotted keys or a nested 'canopen' section),
    'control_period' [s], 'max_current_a', 'lockstep_reply_timeout_s', 'peak_current'.
    Validated at construction (DriveConfigError naming the key). bus, open_bus, on_release,
    sim_truth: as CanopenAxes'; fault_detail() the device's own words for a fault."""

    backend_name = "canopen"

    def __init__(self, config: CanopenConfig | Mapping[str, Any] | None = None, *,
                 bus: can.BusABC | None = None,
                 open_bus: Callable[[], can.BusABC] | None = None,
                 on_release: Callable[[], None] | None = None,
                 fault_detail: Callable[[], str] | None = None,
                 sim_truth: Callable[[int | None], SimTruth | None] | None = None) -> None:
        cfg = config if isinstance(config, CanopenConfig) \
            else CanopenConfig.from_mapping(config or {})[0]
        self._axes = CanopenAxes([cfg], bus=bus, open_bus=open_bus, on_release=on_release,
                                 fault_details=[fault_detail], sim_truth=sim_truth)
        self._axis = self._axes.axes[0]

    # ----------------------------------------------------------------------------- properties
    @property
    def config(self) -> CanopenConfig:
        return self._axes.config

    @config.setter
    def config(self, value: CanopenConfig) -> None:
        """The bus's settings in force from the next period (e.g. a longer reply deadline)."""
        self._axes.config = value

    @property
    def _seq(self) -> DriveSequencing:  # type: ignore[override]
        return self._axis.seq

    @property
    def units(self) -> ElmoUnits:  # type: ignore[override]
        return self._axes.units[0]

    @property
    def stats(self) -> PdoStats:
        return self._axis.stats

    @property
    def layouts(self) -> dict[str, PdoLayout]:
        return self._axis.layouts

    @property
    def identity(self) -> dict[str, int]:
        return self._axis.identity

    @property
    def last_emcy(self) -> EmcyError | None:
        """The newest emergency message of the drive (code, error register)."""
        return self._axis.last_emcy

    @property
    def last_complete(self) -> bool:
        """The last exchange got all its TPDOs before the deadline."""
        return self._axis.last_complete

    @property
    def control_period(self) -> float:
        return self._axes.control_period

    @property
    def node_id(self) -> int:
        return self._axis.node_id

    @property
    def _bus(self) -> can.BusABC | None:
        return self._axes._bus

    # ----------------------------------------------------------------------------- Drive
    def open(self) -> None:
        self._axes.open()

    def read_sdo(self, index: int, subindex: int = 0) -> int:
        """Read one object (blocking; set-up and diagnostics only, never in the loop). While
        the drive is open the answer is read by exchange(): call it from another thread while
        the loop runs (it then takes up to a period longer)."""
        return self._axis.read_sdo(index, subindex)

    def write_sdo(self, index: int, subindex: int, value: int) -> None:
        """Write one object (blocking; set-up only). A refusal -> DriveConfigError naming it."""
        self._axis.write_sdo(index, subindex, value)

    def request(self, kind: DriveRequestKind) -> None:
        self._axes.request(kind)

    def safe_stop(self, reason: str) -> None:
        self._axes.safe_stop(reason)

    def exchange(self, iq_target: float) -> DriveFeedback:
        return self._axes.exchange((iq_target,))[0]

    def exchange_controlword(self, controlword: int, target_permille: int) -> DriveFeedback:
        """One period with a raw controlword and target (per-mille), bypassing the sequencer
        and the target gating: for commissioning tools and protocol tests only."""
        return self._axes.exchange_raw(((controlword, target_permille),))[0]

    def drain(self, timeout: float = 0.05) -> int:
        """Read until no TPDO is owed or the timeout; how many are still owed (never came)."""
        return self._axes.drain(timeout)

    def close(self) -> None:
        self._axes.close()

    def sim_truth(self, stamp_ns: int | None = None) -> SimTruth | None:
        return self._axes.sim_truth(stamp_ns)

    def __repr__(self) -> str:
        return repr(self._axes).replace("CanopenAxes", "CanopenDrive", 1).replace(
            "nodes", "node", 1)


__all__ = ["BITS_PER_NODE", "CanopenAxes", "CanopenDrive", "PdoStats", "frame_bits"]
