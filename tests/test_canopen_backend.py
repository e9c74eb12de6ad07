"""The canopen backend against the emulated Elmo slave on python-can's virtual bus.

Covers: every CiA 402 transition (controlword in -> statusword out, fault, fault reset) over
the bus; the PDO mapping read back from the slave's object dictionary; 5 s of 1 kHz PDO
exchange with no lost or reordered frames; the canopen backend's trajectory equal to the sim
backend's for the same commands; bad input (interface, node id, silent drive, rejected
mapping, units that do not add up); the emulator executable.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import statistics
import struct
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import pytest
from evrr_drivers.backends import build_emulated_canopen
from evrr_drivers.canopen_backend import CanopenDrive, EmulatedElmoSlave, elmo_eds_path
from evrr_drivers.canopen_backend.config import LOCKSTEP_REPLY_KEY
from evrr_drivers.drive import make_drive
from evrr_drivers.sim.backend import SimDrive
from evrr_drivers.units import DriveConfigError, DriveError, ElmoUnits
from evrr_msgs_py.drive import DriveRequestKind, DriveState
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

# CiA 402 controlwords and statusword patterns, written from the standard (not the code).
SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE = 0x0006, 0x0007, 0x000F, 0x0000
QUICK_STOP, DISABLE_OPERATION, FAULT_RESET = 0x0002, 0x0007, 0x0080
PATTERN = {  # state -> (mask, value)
    "SWITCH_ON_DISABLED": (0x4F, 0x40),
    "READY_TO_SWITCH_ON": (0x6F, 0x21),
    "SWITCHED_ON": (0x6F, 0x23),
    "OPERATION_ENABLED": (0x6F, 0x27),
    "QUICK_STOP_ACTIVE": (0x6F, 0x07),
    "FAULT_REACTION_ACTIVE": (0x4F, 0x0F),
    "FAULT": (0x4F, 0x08),
}
PERIOD = 1e-3


def shows(statusword: int, state: str) -> bool:
    mask, value = PATTERN[state]
    return statusword & mask == value


@pytest.fixture(autouse=True)
def fast_thread_switching() -> Iterator[None]:
    # Master, slave notifier and test threads share the GIL: without this a waiting thread can
    # be held back by the 5 ms default switch interval (the driver node does the same).
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    yield
    sys.setswitchinterval(old)


@contextlib.contextmanager
def patient(drive: CanopenDrive) -> Iterator[CanopenDrive]:
    """For tests about values, not timing: the master waits up to 95 ms for each reply (its
    own period setting only; the emulated drive still steps the configured 1 ms), so a busy
    host cannot turn a period into a 'missing' one."""
    original = drive.config
    drive.config = dataclasses.replace(original, period_s=0.1, reply_fraction=0.95)
    try:
        yield drive
    finally:
        drive.config = original


def channel_name() -> str:
    return f"test-{uuid.uuid4().hex[:10]}"


def sim_device(**settings_: object):
    sim = SimDrive(dict(settings_))
    sim.open()
    return sim.device


@contextlib.contextmanager
def bench(device=None, *, node_id: int = 1, od=None, overrides=None, on_sync=None,
          **config: object) -> Iterator[tuple[CanopenDrive, EmulatedElmoSlave]]:
    """An emulated slave and an open CanopenDrive on a private virtual channel."""
    channel = channel_name()
    slave = EmulatedElmoSlave(device if device is not None else sim_device(), node_id=node_id,
                              channel=channel, object_dictionary=od, overrides=overrides,
                              on_sync=on_sync).start()
    # A generous SDO timeout: set-up must not fail because a busy host answered slowly.
    drive = CanopenDrive({"canopen.interface": "virtual", "canopen.channel": channel,
                          "canopen.node_id": node_id, "canopen.sdo_timeout_s": 2.0, **config})
    try:
        drive.open()
        yield drive, slave
    finally:
        drive.close()
        slave.stop()


# --------------------------------------------------------------------------- PDO mapping
def test_pdo_mapping_read_back_from_the_slave_object_dictionary() -> None:
    node_id = 5
    with bench(node_id=node_id) as (drive, slave):
        assert slave.nmt_state == "OPERATIONAL"
        # The slave's own dictionary holds what the master wrote (CiA 402 objects, bits).
        assert [(m.index, m.subindex, m.bits) for m in slave.mapping("rpdo", 1)] == \
            [(0x6040, 0, 16), (0x6071, 0, 16)]
        assert [(m.index, m.subindex, m.bits) for m in slave.mapping("tpdo", 1)] == \
            [(0x6041, 0, 16), (0x6078, 0, 16), (0x603F, 0, 16)]
        assert [(m.index, m.subindex, m.bits) for m in slave.mapping("tpdo", 2)] == \
            [(0x6064, 0, 32), (0x606C, 0, 32)]
        # Predefined connection set COB-IDs, valid, synchronous every SYNC.
        assert slave.read(0x1400, 1) == 0x200 + node_id
        assert slave.read(0x1800, 1) == 0x180 + node_id
        assert slave.read(0x1801, 1) == 0x280 + node_id
        for index in (0x1400, 0x1800, 0x1801):
            assert slave.read(index, 2) == 1
        # Nothing else is sent or consumed.
        assert [slave.pdo_valid("rpdo", n) for n in (1, 2, 3, 4)] == [True, False, False, False]
        assert [slave.pdo_valid("tpdo", n) for n in (1, 2, 3, 4)] == [True, True, False, False]
        # SDO set-up: cyclic synchronous torque, 1 ms interpolation and cycle period.
        assert slave.read(0x6060) == 10 and slave.read(0x6061) == 10
        assert (slave.read(0x60C2, 1), slave.read(0x60C2, 2)) == (1, -3)
        assert slave.read(0x1006) == 1000
        # Units from the drive's 0x6075 (mA) and 0x608F.
        assert drive.units.rated_current_ma == slave.read(0x6075)
        assert drive.units.counts_per_rev == 2**18


# --------------------------------------------------------------------------- CiA 402
TRANSITIONS = [  # (number, controlwords from SWITCH_ON_DISABLED, state after each)
    (2, [SHUTDOWN], ["READY_TO_SWITCH_ON"]),
    (3, [SHUTDOWN, SWITCH_ON], ["READY_TO_SWITCH_ON", "SWITCHED_ON"]),
    (4, [SHUTDOWN, SWITCH_ON, ENABLE], ["READY_TO_SWITCH_ON", "SWITCHED_ON", "OPERATION_ENABLED"]),
    (5, [SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_OPERATION],
     ["READY_TO_SWITCH_ON", "SWITCHED_ON", "OPERATION_ENABLED", "SWITCHED_ON"]),
    (6, [SHUTDOWN, SWITCH_ON, SHUTDOWN], ["READY_TO_SWITCH_ON", "SWITCHED_ON", "READY_TO_SWITCH_ON"]),
    (7, [SHUTDOWN, DISABLE_VOLTAGE], ["READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED"]),
    (7, [SHUTDOWN, QUICK_STOP], ["READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED"]),
    (8, [SHUTDOWN, SWITCH_ON, ENABLE, SHUTDOWN],
     ["READY_TO_SWITCH_ON", "SWITCHED_ON", "OPERATION_ENABLED", "READY_TO_SWITCH_ON"]),
    (9, [SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE],
     ["READY_TO_SWITCH_ON", "SWITCHED_ON", "OPERATION_ENABLED", "SWITCH_ON_DISABLED"]),
    (10, [SHUTDOWN, SWITCH_ON, DISABLE_VOLTAGE],
     ["READY_TO_SWITCH_ON", "SWITCHED_ON", "SWITCH_ON_DISABLED"]),
    (10, [SHUTDOWN, SWITCH_ON, QUICK_STOP],
     ["READY_TO_SWITCH_ON", "SWITCHED_ON", "SWITCH_ON_DISABLED"]),
]


class Recorder:
    """on_sync hook of the slave: what the device got and returned, per SYNC."""

    def __init__(self) -> None:
        self.steps: list[tuple[int, int, tuple[int, int, int, int, int]]] = []

    def __call__(self, controlword: int, target: int, result) -> None:
        self.steps.append((controlword, target, result))


def step_checked(drive: CanopenDrive, slave: EmulatedElmoSlave, rec: Recorder,
                 controlword: int, target: int = 0) -> int:
    """One period; the statusword the slave produced for THIS controlword (from the TPDO when
    it made the deadline, else from the slave's own record after draining)."""
    before = len(rec.steps)
    fb = drive.exchange_controlword(controlword, target)
    if not drive.last_complete:
        drive.drain(2.0)
    assert len(rec.steps) == before + 1, "the slave must step exactly once per SYNC"
    assert rec.steps[-1][0] == controlword
    sw = rec.steps[-1][2][0]
    if drive.last_complete:
        assert fb.statusword == sw
    return sw


def test_every_cia402_transition_over_the_virtual_bus() -> None:
    rec = Recorder()
    with bench(on_sync=rec) as (drive, slave):
        device = slave.device
        for number, controlwords, states in TRANSITIONS:
            device.reset(-2.27)
            for cw, expected in zip(controlwords, states, strict=True):
                sw = step_checked(drive, slave, rec, cw)
                assert shows(sw, expected), (number, hex(cw), hex(sw), expected)
            assert device.sm.last_transition == number

        # 11 and 12 (automatic, ramp done): quick stop with current flowing.
        device.reset(-2.27)
        for cw in (SHUTDOWN, SWITCH_ON):
            step_checked(drive, slave, rec, cw)
        for _ in range(5):
            sw = step_checked(drive, slave, rec, ENABLE, 667)  # 20 A of 30 A rated
        assert shows(sw, "OPERATION_ENABLED") and device.iq_actual > 10.0
        sw = step_checked(drive, slave, rec, QUICK_STOP)
        assert shows(sw, "QUICK_STOP_ACTIVE") and device.sm.last_transition == 11
        cycles = 0
        while shows(sw, "QUICK_STOP_ACTIVE") and cycles < 20:
            sw = step_checked(drive, slave, rec, QUICK_STOP)
            cycles += 1
        assert shows(sw, "SWITCH_ON_DISABLED") and device.sm.last_transition == 12
        assert cycles <= 5  # 20 A ramped at 92 A / 10 ms
        assert device.iq_actual == 0.0

        # 12 by Disable voltage from QUICK_STOP_ACTIVE.
        device.reset(-2.27)
        for cw in (SHUTDOWN, SWITCH_ON):
            step_checked(drive, slave, rec, cw)
        for _ in range(5):
            step_checked(drive, slave, rec, ENABLE, 2000)
        assert shows(step_checked(drive, slave, rec, QUICK_STOP), "QUICK_STOP_ACTIVE")
        sw = step_checked(drive, slave, rec, DISABLE_VOLTAGE)
        assert shows(sw, "SWITCH_ON_DISABLED") and device.sm.last_transition == 12

        # 13, 14: a fault (with current flowing) -> reaction -> FAULT, error code, EMCY.
        device.reset(-2.27)
        for cw in (SHUTDOWN, SWITCH_ON, ENABLE):
            step_checked(drive, slave, rec, cw)
        device.inject_fault(0x2310, "test over-current")
        sw = step_checked(drive, slave, rec, ENABLE, 500)
        assert shows(sw, "FAULT_REACTION_ACTIVE") and device.sm.last_transition == 13
        assert rec.steps[-1][2][4] == 0x2310 and rec.steps[-1][2][3] == 0  # error, no current
        sw = step_checked(drive, slave, rec, ENABLE, 500)
        assert shows(sw, "FAULT") and device.sm.last_transition == 14
        fb = drive.exchange_controlword(ENABLE, 500)
        drive.drain(2.0)
        deadline = time.monotonic() + 1.0
        while drive.last_emcy is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert drive.last_emcy is not None and drive.last_emcy.code == 0x2310
        assert slave.read(0x603F) == 0x2310 and slave.read(0x1001) & 0x01
        if drive.last_complete:
            assert fb.state is DriveState.FAULT and "0x2310" in fb.fault_text
        # Bit 7 low keeps FAULT; its rising edge resets (15).
        sw = step_checked(drive, slave, rec, DISABLE_VOLTAGE)
        assert shows(sw, "FAULT")
        sw = step_checked(drive, slave, rec, FAULT_RESET)
        assert shows(sw, "SWITCH_ON_DISABLED") and device.sm.last_transition == 15
        assert slave.read(0x603F) == 0


def test_quick_stop_option_code_6_allows_transition_16() -> None:
    rec = Recorder()
    with bench(sim_device(quick_stop_option_code=6), on_sync=rec) as (drive, slave):
        for cw in (SHUTDOWN, SWITCH_ON, ENABLE):
            step_checked(drive, slave, rec, cw)
        for _ in range(30):  # the ramp ends, the drive stays in QUICK_STOP_ACTIVE
            sw = step_checked(drive, slave, rec, QUICK_STOP)
            assert shows(sw, "QUICK_STOP_ACTIVE")
        sw = step_checked(drive, slave, rec, ENABLE)
        assert shows(sw, "OPERATION_ENABLED") and slave.device.sm.last_transition == 16


COMMANDS = st.sampled_from([SHUTDOWN, SWITCH_ON, ENABLE, DISABLE_VOLTAGE, QUICK_STOP,
                            FAULT_RESET]) | st.integers(0, 0xFFFF)


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(steps=st.lists(st.tuples(COMMANDS, st.integers(-4000, 4000)), min_size=1, max_size=25),
       fault_at=st.integers(-1, 24))
def test_bus_is_transparent_to_the_device(steps, fault_at) -> None:
    """Property: any controlword/target sequence through RPDO/SYNC/TPDO gives the device the
    same inputs, and the master the same outputs, as stepping the simulated drive directly;
    the one change on the way is the drive's own current limit (0x6073, here the device's
    92 A peak = 3067 per-mille of 30 A)."""
    rec = Recorder()
    reference = sim_device()
    with bench(on_sync=rec) as (drive, slave), patient(drive):
        limit = slave.max_current_permille
        assert limit == reference.units.amps_to_permille(92.0) == slave.read(0x6073)
        steps = [(cw, target, max(-limit, min(limit, target))) for cw, target in steps]
        for k, (cw, target, delivered) in enumerate(steps):
            if k == fault_at:
                assert drive.drain(2.0) == 0  # the slave has stepped every SYNC so far
                slave.device.inject_fault(0xFF00, "property test")
                reference.inject_fault(0xFF00, "property test")
            fb = drive.exchange_controlword(cw, target)
            expected = reference.step(cw, delivered)
            assert drive.last_complete
            assert (fb.statusword, fb.position_counts, fb.velocity_counts_s,
                    fb.current_permille, fb.error_code) == expected
        assert drive.drain(2.0) == 0
        consumed = [(c, t) for c, t, _ in rec.steps]  # before close() adds its cycles
    assert consumed == [(c, delivered) for c, _, delivered in steps]


# --------------------------------------------------------------------------- 1 kHz exchange
class EchoDevice:
    """A device that makes order visible: position = SYNC count, current = the target echoed."""

    def __init__(self) -> None:
        self.units = ElmoUnits(30.0)
        self.count = 0
        self.statusword = 0x0237

    def step(self, controlword: int, target_permille: int) -> tuple[int, int, int, int, int]:
        self.count += 1
        return 0x0237, self.count, -self.count, target_permille, 0


def paced(drive: CanopenDrive, cycles: int, command) -> tuple[list[float], list[bool]]:
    """exchange at 1 kHz on absolute deadlines; per-cycle duration and completeness."""
    durations, complete = [], []
    next_t = time.perf_counter()
    for k in range(cycles):
        t0 = time.perf_counter()
        command(k)
        durations.append(time.perf_counter() - t0)
        complete.append(getattr(drive, "last_complete", True))
        next_t += PERIOD
        rest = next_t - time.perf_counter()
        if rest > 0:
            time.sleep(rest)
        else:
            next_t = time.perf_counter()  # overran: restart the grid, as the loop does
    return durations, complete


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def sniff(bus: can.BusABC) -> dict[int, list[bytes]]:
    """Every frame a third bus on the channel saw, by COB-ID, in order."""
    frames: dict[int, list[bytes]] = {}
    while (msg := bus.recv(0.0)) is not None:
        frames.setdefault(msg.arbitration_id, []).append(bytes(msg.data))
    return frames


def test_five_seconds_at_1khz_no_lost_or_reordered_frames() -> None:
    cycles = 5000
    device = EchoDevice()
    sent: list[int] = []
    mismatches: list[int] = []
    with bench(device) as (drive, slave):
        sniffer = can.Bus(interface="virtual", channel=slave.channel)

        def command(k: int) -> None:
            target = (k % 20001) - 10000  # unique over the run: names the cycle
            sent.append(target)
            fb = drive.exchange_controlword(ENABLE, target)
            if drive.last_complete and (fb.position_counts != k + 1
                                        or fb.velocity_counts_s != -(k + 1)
                                        or fb.current_permille != target):
                mismatches.append(k)

        try:
            durations, complete = paced(drive, cycles, command)
            lost = drive.drain(2.0)
            stats = dataclasses.replace(drive.stats)
            counters = dataclasses.replace(slave.counters)  # before close() adds its cycles
            frames = sniff(sniffer)
        finally:
            sniffer.shutdown()
        print(f"\n1 kHz echo exchange: median {1e6 * statistics.median(durations):.0f} us, "
              f"p99 {1e6 * pct(durations, 0.99):.0f} us, max {1e6 * max(durations):.0f} us; "
              f"{stats}")
    # On the wire: every RPDO, SYNC and TPDO, once each, in order.
    assert [struct.unpack("<Hh", f)[1] for f in frames[0x201]] == sent
    assert len(frames[0x80]) == cycles
    assert [struct.unpack("<HhH", f)[1] for f in frames[0x181]] == sent  # current echoes target
    assert [struct.unpack("<ii", f)[0] for f in frames[0x281]] == list(range(1, cycles + 1))
    assert counters.syncs == counters.rpdos == cycles and counters.syncs_without_rpdo == 0
    # The master received them all and used each only for its own SYNC.
    assert lost == 0 and stats.frames_received == 2 * cycles
    assert stats.cycles == cycles and stats.complete == sum(complete)
    assert stats.complete + stats.missing_cycles == cycles
    # A write-off can only be wrong under a long lag (then its frame comes 'unexpected');
    # each wrong one may show one period of data one SYNC old, nothing else.
    assert stats.unexpected_frames == stats.written_off
    assert len(mismatches) <= stats.written_off, mismatches
    # Timing on a shared 2-core machine (a loose floor: the assertions above are the test).
    assert stats.complete >= 0.5 * cycles, stats


def test_a_lost_tpdo_is_written_off_and_the_exchange_realigns() -> None:
    """A frame that never comes (adapter overflow on a real bus) must not shift the matching
    of TPDOs to SYNCs for ever: the master writes it off and the data is this cycle's again."""
    cycles, drop_at = 300, 100
    device = EchoDevice()
    mismatches: list[int] = []
    with bench(device) as (drive, slave):
        send = slave.network.send_message
        tpdo2 = 0x281
        sent_tpdo2 = 0

        def lossy_send(can_id: int, data: bytes, remote: bool = False) -> None:
            nonlocal sent_tpdo2
            if can_id == tpdo2:
                sent_tpdo2 += 1
                if sent_tpdo2 == drop_at:
                    return  # lost on the wire
            send(can_id, data, remote)

        slave.network.send_message = lossy_send

        def command(k: int) -> None:
            fb = drive.exchange_controlword(ENABLE, k)
            if drive.last_complete and (fb.position_counts != k + 1
                                        or fb.current_permille != k):
                mismatches.append(k)

        _, complete = paced(drive, cycles, command)
        lost = drive.drain(2.0)
        stats = dataclasses.replace(drive.stats)
    # The one lost frame is written off (and never comes); any further write-off was a lag.
    assert stats.written_off >= 1 and lost == 0
    assert stats.unexpected_frames == stats.written_off - 1
    assert len(mismatches) <= stats.written_off - 1, mismatches
    assert not any(complete[drop_at - 1:drop_at + 4])  # TPDO2 of those SYNCs looked late
    assert sum(complete[drop_at + 10:]) >= 0.5 * (cycles - drop_at - 10)


def test_exchange_time_with_the_simulated_drive_behind_the_bus() -> None:
    """The real device (plant step) behind the slave, a paced second at 1 kHz, each SYNC's
    TPDOs waited for (the driver's lockstep reply timeout): every period complete, enabled from
    the third exchange on, whatever the machine's load. The exchange times are printed; their
    bands are the benchmark's."""
    with bench(**{LOCKSTEP_REPLY_KEY: 5.0}) as (drive, _slave):
        drive.request(DriveRequestKind.ENABLE)
        states = []
        durations, complete = paced(drive, 1000, lambda k: states.append(drive.exchange(5.0).state))
        drive.drain(2.0)
        print(f"\n1 kHz exchange, simulated drive: median "
              f"{1e6 * statistics.median(durations):.0f} us, p99 "
              f"{1e6 * pct(durations, 0.99):.0f} us, max {1e6 * max(durations):.0f} us; "
              f"{drive.stats}")
        assert all(s is DriveState.OPERATION_ENABLED for s in states[3:]), states[:10]
        assert drive.stats.outstanding == 0
        assert all(complete)


# --------------------------------------------------------------------------- sim == canopen
def run_commands(drive, commands) -> tuple[list[tuple[int, ...]], list[bool]]:
    """The same request/command script on any backend, paced at 1 kHz like the loop."""
    out, complete = [], []

    def command(k: int) -> None:
        if k == 0:
            drive.request(DriveRequestKind.ENABLE)
        if k == 280:
            drive.safe_stop("test")
        fb = drive.exchange(commands[k])
        out.append((fb.statusword, fb.position_counts, fb.velocity_counts_s,
                    fb.current_permille, fb.error_code))
        complete.append(getattr(drive, "last_complete", True))

    paced(drive, len(commands), command)
    return out, complete


def test_canopen_backend_follows_the_sim_backend_trajectory() -> None:
    """Same commands -> same feedback, cycle by cycle: the CANopen layer (sequencing, units,
    PDO packing) adds nothing but the per-mille quantisation both backends share."""
    commands = [0.0] * 5 + [92.0] * 240 + [0.0] * 55  # the peak burst from q2 = -2.27
    settings_ = {"control_period": PERIOD, "q2_0": -2.27}
    sim = SimDrive(settings_)
    sim.open()
    sim_inputs = Recorder()
    device_step = sim.device.step

    def recording_step(cw: int, target: int):
        result = device_step(cw, target)
        sim_inputs(cw, target, result)
        return result

    sim.device.step = recording_step
    expected, _ = run_commands(sim, commands)
    truth_sim = sim.sim_truth()
    sim.close()
    moved = abs(expected[244][1] - expected[4][1])
    assert moved > 2**18  # the burst turns the motor by more than a revolution
    assert any(e[3] < 3067 for e in expected[200:245])  # Iq actual under the command late

    for _attempt in range(3):
        drive, emulator = build_emulated_canopen(settings_)
        drive.open()
        inputs = Recorder()
        emulator.slave.on_sync = inputs
        try:
            with patient(drive):
                got, complete = run_commands(drive, commands)
            drive.drain(2.0)
            truth = drive.sim_truth()
            consumed = [(c, t) for c, t, _ in inputs.steps]
        finally:
            drive.close()
        # A reply later than even 95 ms would delay the sequencer by a period (correct loop
        # behaviour, a different run): only a run with the same inputs compares.
        if consumed == [(c, t) for c, t, _ in sim_inputs.steps] and all(complete):
            break
    else:
        pytest.fail("no attempt gave the emulated drive the sim backend's inputs in time")
    for k, (a, b) in enumerate(zip(got, expected, strict=True)):
        assert a[0] == b[0] and a[4] == b[4], k  # statusword, error code
        assert abs(a[1] - b[1]) <= 1 and abs(a[2] - b[2]) <= 1000, k  # counts, counts/s
        assert abs(a[3] - b[3]) <= 1, k  # per-mille
    assert truth is not None and truth_sim is not None
    assert truth.q2 == pytest.approx(truth_sim.q2, abs=1e-9)


def test_make_drive_builds_the_canopen_backend_with_its_emulated_slave() -> None:
    # Every SYNC's TPDOs waited for (the lockstep reply timeout): no load can time them out.
    drive = make_drive("canopen", {"canopen.emulate": True, "control_period": PERIOD,
                                   LOCKSTEP_REPLY_KEY: 5.0})
    assert isinstance(drive, CanopenDrive)
    drive.open()
    try:
        drive.request(DriveRequestKind.ENABLE)
        states = [drive.exchange(0.0).state for _ in range(3)]  # one CiA 402 step each
        assert states[-1] is DriveState.OPERATION_ENABLED, states
        assert drive.state is DriveState.OPERATION_ENABLED
        assert drive.sim_truth() is not None  # the emulated plant's ground truth
    finally:
        drive.close()
    drive.close()  # idempotent
    with pytest.raises(DriveError):
        drive.exchange(0.0)


# --------------------------------------------------------------------------- bad input
def assert_left_disabled(slave: EmulatedElmoSlave) -> None:
    assert slave.nmt_state != "OPERATIONAL"
    assert slave.read(0x6040) == DISABLE_VOLTAGE
    assert slave.device.state is DriveState.SWITCH_ON_DISABLED
    assert slave.counters.syncs == 0


@pytest.mark.parametrize("node_id", [0, 128, -1, 255])
def test_node_id_outside_1_127_is_a_config_error(node_id: int) -> None:
    with pytest.raises(DriveConfigError, match=r"canopen\.node_id.*\[1, 127\]"):
        CanopenDrive({"canopen.node_id": node_id})


def test_unknown_or_mistyped_settings_are_config_errors() -> None:
    with pytest.raises(DriveConfigError, match=r"canopen\.nodeid"):
        CanopenDrive({"canopen.nodeid": 3})
    with pytest.raises(DriveConfigError, match=r"canopen\.interface"):
        CanopenDrive({"canopen.interface": "no_such_adapter"})
    with pytest.raises(DriveConfigError, match=r"canopen\.interface"):
        CanopenDrive({"canopen.interface": "udp_multicast"})  # LAN traffic: refused
    with pytest.raises(DriveConfigError, match=r"canopen\.bitrate"):
        CanopenDrive({"canopen.bitrate": "fast"})
    with pytest.raises(DriveConfigError, match=r"q2_0"):
        make_drive("canopen", {"canopen.emulate": True, "q2_0": 1.0})


def test_a_can_interface_that_does_not_exist_is_named() -> None:
    drive = CanopenDrive({"canopen.interface": "socketcan", "canopen.channel": "evrrnone9"})
    with pytest.raises(DriveConfigError, match=r"canopen\.interface.*socketcan:evrrnone9"):
        drive.open()
    drive.close()


def test_a_drive_that_does_not_answer_sdos_times_out_clearly() -> None:
    channel = channel_name()
    # Another node is on the bus, node 7 is not.
    with EmulatedElmoSlave(sim_device(), node_id=3, channel=channel) as other:
        drive = CanopenDrive({"canopen.interface": "virtual", "canopen.channel": channel,
                              "canopen.node_id": 7, "canopen.sdo_timeout_s": 0.05})
        t0 = time.monotonic()
        with pytest.raises(DriveError, match=r"node 7.*did not answer.*0x1000.*0\.05 s"):
            drive.open()
        assert time.monotonic() - t0 < 1.5
        drive.close()
        assert other.counters.syncs == 0


def reduced_od(mutate) -> canopen.ObjectDictionary:
    od = canopen.import_od(str(elmo_eds_path()), 1)
    mutate(od)
    return od


def _lock(od, index: int) -> None:
    for sub in od[index].subindices.values():
        sub.access_type = "ro"


def _unmappable(od, index: int) -> None:
    od[index].pdo_mappable = False


@pytest.mark.parametrize("mutate, names", [
    (lambda od: od.__delitem__(0x6078), r"TPDO1 mapping \(0x1A00\).*0x6078"),
    (lambda od: _unmappable(od, 0x6071), r"RPDO1 mapping \(0x1600\).*cannot be mapped"),
    (lambda od: _lock(od, 0x1A01), r"TPDO2 mapping \(0x1A01\)"),
])
def test_a_pdo_mapping_the_drive_rejects_is_named_and_the_drive_stays_disabled(
        mutate, names) -> None:
    channel = channel_name()
    with EmulatedElmoSlave(sim_device(), channel=channel,
                           object_dictionary=reduced_od(mutate)) as slave:
        drive = CanopenDrive({"canopen.interface": "virtual", "canopen.channel": channel,
                              "canopen.sdo_timeout_s": 2.0})
        with pytest.raises(DriveConfigError, match=names):
            drive.open()
        drive.close()
        assert_left_disabled(slave)


def open_refused(match: str, overrides=None, **config: object) -> EmulatedElmoSlave:
    """open() against an emulated slave fails with a DriveConfigError matching `match` and
    leaves the drive disabled; returns the (stopped) slave."""
    channel = channel_name()
    with EmulatedElmoSlave(sim_device(), channel=channel, overrides=overrides) as slave:
        drive = CanopenDrive({"canopen.interface": "virtual", "canopen.channel": channel,
                              "canopen.sdo_timeout_s": 2.0, **config})
        with pytest.raises(DriveConfigError, match=match):
            drive.open()
        drive.close()
        assert_left_disabled(slave)
    return slave


@pytest.mark.parametrize("overrides, names", [
    ({(0x6075, 0): 0}, r"0x6075.*= 0"),
    ({(0x608F, 1): 100_000}, r"0x608F"),
    ({(0x1000, 0): 0x00000191}, r"0x1000.*402"),
    ({(0x6502, 0): 0x0000000D}, r"0x6502.*cyclic synchronous torque"),
])
def test_units_or_device_that_do_not_add_up_are_named(overrides, names) -> None:
    open_refused(names, overrides)


def test_peak_current_beyond_int16_per_mille_of_rated_is_named() -> None:
    # A drive configured with a 1 A rated current cannot be commanded 92 A in per-mille.
    open_refused(r"peak_current.*32767 per-mille", {(0x6075, 0): 1000}, peak_current=92.0)


def test_the_master_current_limit_is_the_drive_limit_too() -> None:
    """max_current_a (driver_node's iq_limit_a) is written to 0x6073 at set-up: the drive
    clamps a larger target itself (a master fault or a corrupted frame cannot ask for more)."""
    rec = Recorder()
    with bench(on_sync=rec, max_current_a=50.0) as (drive, slave), patient(drive):
        expected = drive.units.amps_to_permille(50.0)
        assert expected == 1667 and slave.read(0x6073) == expected
        assert slave.max_current_permille == expected
        for target in (2667, -2667, 1000):
            drive.exchange_controlword(0x06, target)
        assert drive.drain(2.0) == 0
    assert [t for _, t, _ in rec.steps[:3]] == [1667, -1667, 1000]


def test_a_current_limit_beyond_the_drive_peak_is_refused_before_anything_moves() -> None:
    # The emulated drive's peak is 92 A (3067 per-mille of 30 A): it aborts 0x6073 = 3333.
    slave = open_refused(r"iq_limit_a.*refused 0x6073 max current = 3333.*too high",
                         max_current_a=100.0)
    assert slave.max_current_permille == 3067


def test_a_silent_drive_never_blocks_the_loop_and_becomes_disconnected() -> None:
    # Reply deadline 0.5 ms: the margin to the 1 ms period absorbs wake-up delays of a busy box.
    with bench(**{"canopen.max_missed_cycles": 5, "canopen.reply_fraction": 0.5}) as (drive,
                                                                                     slave):
        drive.request(DriveRequestKind.ENABLE)
        for _ in range(50):  # end on a complete period: the count below starts from zero
            drive.exchange(0.0)
            if drive.last_complete and drive.state is DriveState.OPERATION_ENABLED:
                break
        slave.stop()  # the drive goes silent (power cut, cable pulled)
        drive.drain(0.01)
        durations, states = [], []
        for _ in range(8):
            t0 = time.perf_counter()
            fb = drive.exchange(10.0)
            durations.append(time.perf_counter() - t0)
            states.append(fb.state)
        # The wait ends at the 0.5 ms reply deadline; the margins only absorb a busy host's
        # wake-up delays (a wait for the reply itself would last until close()).
        assert statistics.median(durations) < 5 * PERIOD
        assert max(durations) < 50 * PERIOD
        # DISCONNECTED after at most max_missed_cycles silent periods (sooner if a period
        # before the cut already went unanswered on a loaded machine), and it stays.
        first = states.index(DriveState.DISCONNECTED)
        assert first <= 4 and states[first:] == [DriveState.DISCONNECTED] * (8 - first), states
        assert "no TPDO" in fb.fault_text
        t0 = time.monotonic()
        drive.close()
        assert time.monotonic() - t0 < 2.0


# --------------------------------------------------------------------------- executable
EMULATOR = Path(sys.executable).parent / "elmo_emulator"


@pytest.mark.skipif(not EMULATOR.is_file(), reason="elmo_emulator not installed in this env")
def test_emulator_demo_and_bad_arguments() -> None:
    demo = subprocess.run([str(EMULATOR), "--demo", "0.3"], capture_output=True, text=True,
                          timeout=60)
    assert demo.returncode == 0, demo.stderr
    assert "demo: 300 cycles" in demo.stdout and "last: " in demo.stdout
    assert "stopped after" in demo.stdout and "RPDOs" in demo.stdout
    bad = subprocess.run([str(EMULATOR), "--node-id", "0"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "--node-id" in bad.stderr and "[1, 127]" in bad.stderr


@pytest.mark.skipif(not EMULATOR.is_file(), reason="elmo_emulator not installed in this env")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_emulator_stops_cleanly_on_signal(signum: int) -> None:
    proc = subprocess.Popen([str(EMULATOR), "--channel", "sigtest"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert "node 1 on virtual:sigtest" in proc.stdout.readline()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped after" in out
