"""CiA 402: statusword decoding, every drive-side transition (controlword in -> statusword out)
on the bare state machine and on the simulated Elmo, fault / fault reset, and the master-side
PowerSequencer."""

from __future__ import annotations

import itertools

import pytest
from evrr_control.model import (
    Leg,
    LegParams,
    MotorModel,
    MotorParams,
    PlantParams,
    make_transmission,
    platform_mechanism,
)
from evrr_control.model.plant import PlatformPlant
from evrr_drivers.cia402 import (
    DISABLE_OPERATION,
    DISABLE_VOLTAGE,
    ENABLE_OPERATION,
    FAULT_RESET,
    QUICK_STOP,
    SHUTDOWN,
    SWITCH_ON,
    Cia402StateMachine,
    ModesOfOperation,
    PowerSequencer,
    decode_statusword,
)
from evrr_drivers.sim.simulated_elmo import SimElmoConfig, SimulatedElmoDrive
from evrr_msgs_py.drive import DriveRequestKind, DriveState
from hypothesis import given, settings
from hypothesis import strategies as st

S = DriveState

# The standard's statusword table, written as in IEC 61800-7-201 (bit 15 ... bit 0, x = any).
STANDARD_STATUS_TABLE = {
    S.NOT_READY_TO_SWITCH_ON: "xxxx xxxx x0xx 0000",
    S.SWITCH_ON_DISABLED: "xxxx xxxx x1xx 0000",
    S.READY_TO_SWITCH_ON: "xxxx xxxx x01x 0001",
    S.SWITCHED_ON: "xxxx xxxx x01x 0011",
    S.OPERATION_ENABLED: "xxxx xxxx x01x 0111",
    S.QUICK_STOP_ACTIVE: "xxxx xxxx x00x 0111",
    S.FAULT_REACTION_ACTIVE: "xxxx xxxx x0xx 1111",
    S.FAULT: "xxxx xxxx x0xx 1000",
}


def _matches(pattern: str, sw: int) -> bool:
    bits = pattern.replace(" ", "")
    return all(ch == "x" or (sw >> i) & 1 == int(ch) for i, ch in enumerate(reversed(bits)))


def test_constants_are_the_standard_values():
    assert (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION) == (0x06, 0x07, 0x0F)
    assert (DISABLE_VOLTAGE, QUICK_STOP, DISABLE_OPERATION, FAULT_RESET) == (0x00, 0x02, 0x07, 0x80)
    assert ModesOfOperation.CYCLIC_SYNC_TORQUE == 10


@given(st.integers(0, 0xFFFF))
def test_decode_statusword_follows_the_standard_table(sw):
    matching = [state for state, pat in STANDARD_STATUS_TABLE.items() if _matches(pat, sw)]
    assert len(matching) <= 1  # the standard's patterns are disjoint
    expected = matching[0] if matching else S.DISCONNECTED
    assert decode_statusword(sw) is expected


@pytest.mark.parametrize("sw,state", [
    (0x0250, S.SWITCH_ON_DISABLED), (0x0231, S.READY_TO_SWITCH_ON), (0x0233, S.SWITCHED_ON),
    (0x0237, S.OPERATION_ENABLED), (0x1637, S.OPERATION_ENABLED), (0x0217, S.QUICK_STOP_ACTIVE),
    (0x021F, S.FAULT_REACTION_ACTIVE), (0x0218, S.FAULT), (0x0000, S.NOT_READY_TO_SWITCH_ON),
    (0x0001, S.DISCONNECTED),  # bit 0 without bit 5 or 6: no state of the standard
])
def test_decode_typical_elmo_statuswords(sw, state):
    assert decode_statusword(sw) is state


# ------------------------------------------------------------------ bare drive-side machine
# Controlwords that bring a fresh (SWITCH_ON_DISABLED) machine into each start state.
PATHS = {
    S.SWITCH_ON_DISABLED: [],
    S.READY_TO_SWITCH_ON: [SHUTDOWN],
    S.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
    S.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION],
    S.QUICK_STOP_ACTIVE: [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, QUICK_STOP],
}

# (start, controlword, end, transition number); the standard's device control commands.
TRANSITIONS = [
    (S.SWITCH_ON_DISABLED, SHUTDOWN, S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, SWITCH_ON, S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, ENABLE_OPERATION, S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, DISABLE_OPERATION, S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, SHUTDOWN, S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, QUICK_STOP, S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, SHUTDOWN, S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, QUICK_STOP, S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, QUICK_STOP, S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 12),
]

# Commands a state must NOT react to.
NON_TRANSITIONS = [
    (S.SWITCH_ON_DISABLED, SWITCH_ON), (S.SWITCH_ON_DISABLED, ENABLE_OPERATION),
    (S.SWITCH_ON_DISABLED, QUICK_STOP), (S.READY_TO_SWITCH_ON, SHUTDOWN),
    (S.SWITCHED_ON, SWITCH_ON), (S.OPERATION_ENABLED, ENABLE_OPERATION),
    (S.QUICK_STOP_ACTIVE, ENABLE_OPERATION),  # option code 2: no transition 16
    (S.QUICK_STOP_ACTIVE, QUICK_STOP), (S.QUICK_STOP_ACTIVE, SHUTDOWN),
    (S.OPERATION_ENABLED, FAULT_RESET | ENABLE_OPERATION),  # bit 7 set: no command
]


def _machine_in(state: DriveState, option_code: int = 2) -> Cia402StateMachine:
    sm = Cia402StateMachine(option_code)
    for cw in PATHS[state]:
        sm.apply_controlword(cw)
    assert sm.state is state
    return sm


@pytest.mark.parametrize("start,cw,end,number", TRANSITIONS)
def test_state_machine_transition(start, cw, end, number):
    sm = _machine_in(start)
    sm.apply_controlword(cw)
    assert sm.state is end
    assert sm.last_transition == number
    assert decode_statusword(sm.statusword) is end
    assert sm.operation_enabled == (end is S.OPERATION_ENABLED)


@pytest.mark.parametrize("start,cw", NON_TRANSITIONS)
def test_state_machine_ignores_commands_not_defined_for_the_state(start, cw):
    sm = _machine_in(start)
    sm.apply_controlword(cw)
    assert sm.state is start


def test_transitions_0_and_1_power_on():
    sm = Cia402StateMachine(initialised=False)
    assert sm.state is S.NOT_READY_TO_SWITCH_ON and sm.last_transition == 0
    sm.apply_controlword(SHUTDOWN)  # ignored while initialising
    assert sm.state is S.NOT_READY_TO_SWITCH_ON
    sm.initialisation_done()
    assert sm.state is S.SWITCH_ON_DISABLED and sm.last_transition == 1


def test_switch_on_plus_enable_operation_from_ready_is_3_and_4():
    sm = _machine_in(S.READY_TO_SWITCH_ON)
    sm.apply_controlword(ENABLE_OPERATION)
    assert sm.state is S.OPERATION_ENABLED


def test_transition_12_after_the_quick_stop_completes():
    sm = _machine_in(S.QUICK_STOP_ACTIVE)
    assert sm.ramping_down and not sm.operation_enabled
    assert sm.statusword & 0x20 == 0  # quick stop bit is active low
    sm.quick_stop_done()
    assert sm.state is S.SWITCH_ON_DISABLED and sm.last_transition == 12


def test_option_code_6_stays_in_quick_stop_and_allows_transition_16():
    sm = _machine_in(S.QUICK_STOP_ACTIVE, option_code=6)
    sm.quick_stop_done()
    assert sm.state is S.QUICK_STOP_ACTIVE
    sm.apply_controlword(ENABLE_OPERATION)
    assert sm.state is S.OPERATION_ENABLED and sm.last_transition == 16


def test_option_code_0_has_no_quick_stop_ramp():
    sm = _machine_in(S.OPERATION_ENABLED, option_code=0)
    sm.apply_controlword(QUICK_STOP)
    assert sm.state is S.SWITCH_ON_DISABLED


@pytest.mark.parametrize("code", [-1, 9, 2.0, True])
def test_bad_quick_stop_option_code(code):
    with pytest.raises(ValueError, match="quick_stop_option_code"):
        Cia402StateMachine(code)


@pytest.mark.parametrize("start", list(PATHS))
def test_fault_13_14_and_reset_15_on_the_rising_edge(start):
    sm = _machine_in(start)
    sm.trigger_fault(0x2310, "over-current")
    assert sm.state is S.FAULT_REACTION_ACTIVE and sm.last_transition == 13
    assert decode_statusword(sm.statusword) is S.FAULT_REACTION_ACTIVE
    sm.apply_controlword(ENABLE_OPERATION)  # ignored during the reaction
    sm.apply_controlword(FAULT_RESET)  # edge during the reaction: ignored too
    assert sm.state is S.FAULT_REACTION_ACTIVE
    sm.fault_reaction_done()
    assert sm.state is S.FAULT and sm.last_transition == 14
    assert sm.error_code == 0x2310 and sm.fault_text == "over-current"
    sm.trigger_fault(0x8400, "second fault")  # the first fault is kept
    assert sm.error_code == 0x2310
    # bit 7 was already high from the ignored reset: no rising edge yet
    sm.apply_controlword(FAULT_RESET)
    assert sm.state is S.FAULT
    for cw in (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION):  # no command leaves FAULT
        sm.apply_controlword(cw)
        assert sm.state is S.FAULT
    sm.apply_controlword(FAULT_RESET)  # 0 -> 1 edge
    assert sm.state is S.SWITCH_ON_DISABLED and sm.last_transition == 15
    assert sm.error_code == 0 and sm.fault_text == ""


def test_fault_reset_refused_while_the_cause_persists():
    sm = _machine_in(S.OPERATION_ENABLED)
    sm.trigger_fault(0x3220, "under-voltage")
    sm.fault_reaction_done()
    sm.apply_controlword(DISABLE_VOLTAGE)
    sm.apply_controlword(FAULT_RESET, reset_allowed=False)
    assert sm.state is S.FAULT
    sm.apply_controlword(DISABLE_VOLTAGE)
    sm.apply_controlword(FAULT_RESET)
    assert sm.state is S.SWITCH_ON_DISABLED


EVENTS = st.sampled_from(["quick_stop_done", "fault_reaction_done", "fault", None])
MEANINGFUL_CW = st.sampled_from([SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE,
                                 QUICK_STOP, FAULT_RESET, 0x000B, 0x008F])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.one_of(MEANINGFUL_CW, st.integers(0, 0xFFFF)), EVENTS),
                max_size=40),
       st.sampled_from([0, 2, 6]))
def test_machine_statusword_always_decodes_to_its_state(steps, option_code):
    sm = Cia402StateMachine(option_code)
    for cw, event in steps:
        before = sm.state
        sm.apply_controlword(cw)
        if event == "fault":
            sm.trigger_fault(0x1000, "x")
        elif event is not None:
            getattr(sm, event)()
        assert decode_statusword(sm.statusword) is sm.state
        assert sm.operation_enabled == (sm.state is S.OPERATION_ENABLED)
        # Only transition 4, 3+4 or 16 enter OPERATION_ENABLED, and only by an enable command.
        if sm.state is S.OPERATION_ENABLED and before is not S.OPERATION_ENABLED:
            assert cw & 0x8F == 0x0F


# ------------------------------------------------------------------ on the simulated Elmo
def _platform_plant() -> tuple[PlatformPlant, MotorModel]:
    motor = MotorModel(MotorParams())
    leg = Leg(LegParams(l1=0.42, l2=0.42, m1=3.16, m2=1.77, m3=20.0))
    return PlatformPlant(leg, make_transmission(platform_mechanism()), motor, PlantParams(),
                         dt=1e-3, q2_0=-2.27), motor


def _sim(**values) -> SimulatedElmoDrive:
    # State and current of the same instant (no SYNC latch): the device's own invariants.
    plant, motor = _platform_plant()
    return SimulatedElmoDrive(SimElmoConfig(**{"sample_at_sync": False, **values}), plant,
                              motor)


def _sim_in(state: DriveState) -> SimulatedElmoDrive:
    dev = _sim()
    path = PATHS[state]
    for cw in path[:3]:
        dev.step(cw, 0)
    if state is S.QUICK_STOP_ACTIVE:
        for _ in range(3):  # current must flow for the quick-stop ramp to last
            dev.step(ENABLE_OPERATION, 1000)
        dev.step(QUICK_STOP, 0)
    assert dev.state is state
    return dev


@pytest.mark.parametrize("start,cw,end,number", TRANSITIONS)
def test_simulated_drive_transition(start, cw, end, number):
    dev = _sim_in(start)
    if start is S.OPERATION_ENABLED:
        for _ in range(3):  # current flowing, so a quick stop has something to ramp down
            dev.step(ENABLE_OPERATION, 1000)
    sw, *_ = dev.step(cw, 0)
    assert decode_statusword(sw) is end
    assert dev.sm.last_transition == number


def test_simulated_drive_statuswords_are_elmo_like():
    dev = _sim()
    seen = [dev.step(cw, 0)[0] & 0x027F for cw in (DISABLE_VOLTAGE, SHUTDOWN, SWITCH_ON,
                                                    ENABLE_OPERATION)]
    assert seen == [0x0250, 0x0231, 0x0233, 0x0237]


def test_simulated_drive_fault_and_reset():
    dev = _sim_in(S.OPERATION_ENABLED)
    dev.inject_fault(0x5530, "test fault")
    sw, _, _, cur, err = dev.step(ENABLE_OPERATION, 1000)
    assert decode_statusword(sw) is S.FAULT_REACTION_ACTIVE and err == 0x5530 and cur == 0
    sw, _, _, cur, err = dev.step(ENABLE_OPERATION, 1000)
    assert decode_statusword(sw) is S.FAULT and err == 0x5530 and cur == 0
    sw, *_ = dev.step(FAULT_RESET, 0)
    assert decode_statusword(sw) is S.SWITCH_ON_DISABLED
    assert dev.error_code == 0


def test_simulated_quick_stop_ramps_then_disables():
    dev = _sim_in(S.OPERATION_ENABLED)
    for _ in range(5):
        dev.step(ENABLE_OPERATION, 1500)  # 45 A at 30 A rated
    currents, states = [], []
    for _ in range(10):
        sw, _, _, cur, _ = dev.step(QUICK_STOP, 1500)  # target ignored in quick stop
        currents.append(abs(cur))
        states.append(decode_statusword(sw))
    assert states[0] is S.QUICK_STOP_ACTIVE
    assert all(b <= a for a, b in itertools.pairwise(currents))
    assert currents[-1] == 0 and states[-1] is S.SWITCH_ON_DISABLED
    # 45 A at 92 A / 10 ms: at least 4 periods of ramp
    assert states.count(S.QUICK_STOP_ACTIVE) >= 4


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.one_of(MEANINGFUL_CW, st.integers(0, 0xFFFF)),
                          st.integers(-4000, 4000)), min_size=1, max_size=30))
def test_random_controlwords_never_give_current_outside_operation_enabled(steps):
    dev = _sim(overspeed_limit=1e4)
    previous = 0.0
    for cw, target in steps:
        sw, _, _, cur, _ = dev.step(cw, target)
        state = decode_statusword(sw)
        assert state is dev.state
        if state is S.QUICK_STOP_ACTIVE:
            assert abs(dev.iq_actual) <= abs(previous)  # only ramping down
        elif state is not S.OPERATION_ENABLED:
            assert dev.iq_actual == 0.0 and cur == 0 and dev.motor_torque == 0.0
        previous = dev.iq_actual


# ------------------------------------------------------------------ master-side sequencer
def _run(seq: PowerSequencer, sm: Cia402StateMachine, max_cycles: int = 20) -> list[int]:
    sent = []
    while not seq.goal_reached(sm.state) and len(sent) < max_cycles:
        cw = seq.next_controlword(sm.state, sm.statusword)
        sent.append(cw)
        sm.apply_controlword(cw)
    return sent


def test_sequencer_enables_in_three_cycles_from_switch_on_disabled():
    sm, seq = Cia402StateMachine(), PowerSequencer()
    assert seq.goal is DriveRequestKind.DISABLE and seq.goal_reached(sm.state)
    seq.set_goal(DriveRequestKind.ENABLE)
    assert _run(seq, sm) == [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION]
    assert sm.state is S.OPERATION_ENABLED
    assert seq.next_controlword(sm.state) == ENABLE_OPERATION  # holds


def test_sequencer_on_the_simulated_drive_enables_in_three_periods():
    dev, seq = _sim(), PowerSequencer()
    seq.set_goal(DriveRequestKind.ENABLE)
    state, cycles = dev.state, 0
    while not seq.goal_reached(state):
        sw, *_ = dev.step(seq.next_controlword(state, None), 0)
        state = decode_statusword(sw)
        cycles += 1
    assert cycles == 3


def test_sequencer_disable_goes_through_disable_operation():
    sm, seq = _machine_in(S.OPERATION_ENABLED), PowerSequencer()
    seq.set_goal(DriveRequestKind.DISABLE)
    assert _run(seq, sm) == [DISABLE_OPERATION, DISABLE_VOLTAGE]
    assert sm.state is S.SWITCH_ON_DISABLED


def test_sequencer_quick_stop_waits_for_the_ramp():
    sm, seq = _machine_in(S.OPERATION_ENABLED), PowerSequencer()
    seq.set_goal(DriveRequestKind.QUICK_STOP)
    for _ in range(3):  # ramp still running: the sequencer holds quick stop
        cw = seq.next_controlword(sm.state, sm.statusword)
        assert cw == QUICK_STOP
        sm.apply_controlword(cw)
        assert sm.state is S.QUICK_STOP_ACTIVE and not seq.goal_reached(sm.state)
    sm.quick_stop_done()
    assert seq.goal_reached(sm.state)


def test_sequencer_quick_stop_leaves_a_drive_that_stays_in_quick_stop():
    sm, seq = _machine_in(S.QUICK_STOP_ACTIVE, option_code=6), PowerSequencer()
    seq.set_goal(DriveRequestKind.QUICK_STOP)
    assert seq.next_controlword(sm.state, sm.statusword) == QUICK_STOP
    sm.target_reached = True  # the drive reports the stop complete
    cw = seq.next_controlword(sm.state, sm.statusword)
    assert cw == DISABLE_VOLTAGE
    sm.apply_controlword(cw)
    assert seq.goal_reached(sm.state)


@pytest.mark.parametrize("previous_cw,expected", [
    (DISABLE_VOLTAGE, [FAULT_RESET]),
    (FAULT_RESET, [DISABLE_VOLTAGE, FAULT_RESET]),
])
def test_sequencer_fault_reset_pulses_bit_7(previous_cw, expected):
    sm = _machine_in(S.OPERATION_ENABLED)
    sm.trigger_fault(0x2310, "x")
    sm.apply_controlword(previous_cw)  # what the master sent during the fault reaction
    sm.fault_reaction_done()
    seq = PowerSequencer()
    seq.set_goal(DriveRequestKind.FAULT_RESET)
    seq._last_cw = previous_cw
    assert _run(seq, sm) == expected
    assert sm.state is S.SWITCH_ON_DISABLED
    assert seq.next_controlword(sm.state) == DISABLE_VOLTAGE  # holds, no re-enable


def test_sequencer_retries_a_refused_fault_reset():
    sm = _machine_in(S.OPERATION_ENABLED)
    sm.trigger_fault(0x3220, "under-voltage")
    sm.fault_reaction_done()
    seq = PowerSequencer()
    seq.set_goal(DriveRequestKind.FAULT_RESET)
    for _ in range(6):
        sm.apply_controlword(seq.next_controlword(sm.state), reset_allowed=False)
    assert sm.state is S.FAULT
    _run(seq, sm, max_cycles=2)
    assert sm.state is S.SWITCH_ON_DISABLED


def test_sequencer_never_resets_a_fault_on_its_own():
    sm = _machine_in(S.OPERATION_ENABLED)
    sm.trigger_fault(0x2310, "x")
    seq = PowerSequencer()
    seq.set_goal(DriveRequestKind.ENABLE)
    sent = _run(seq, sm, max_cycles=10)
    sm.fault_reaction_done()
    sent += _run(seq, sm, max_cycles=10)
    assert not any(cw & 0x80 for cw in sent)
    assert sm.state is S.FAULT


def test_sequencer_enable_from_quick_stop_goes_through_disable_voltage():
    sm, seq = _machine_in(S.QUICK_STOP_ACTIVE), PowerSequencer()
    seq.set_goal(DriveRequestKind.ENABLE)
    assert _run(seq, sm) == [DISABLE_VOLTAGE, SHUTDOWN, SWITCH_ON, ENABLE_OPERATION]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(list(DriveRequestKind)), st.integers(0, 6)),
                min_size=1, max_size=12))
def test_sequencer_reaches_every_goal_from_anywhere(goals):
    sm = Cia402StateMachine()
    seq = PowerSequencer()
    for goal, cycles in goals:
        seq.set_goal(goal)
        for _ in range(cycles):  # switch goals before they are reached, too
            sm.apply_controlword(seq.next_controlword(sm.state, sm.statusword))
            if sm.state is S.QUICK_STOP_ACTIVE:
                sm.quick_stop_done()
    seq.set_goal(DriveRequestKind.ENABLE)
    assert len(_run(seq, sm, max_cycles=10)) <= 4
    assert sm.state is S.OPERATION_ENABLED
