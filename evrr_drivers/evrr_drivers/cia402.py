"""CiA 402 (IEC 61800-7-201) power state machine: statusword decoding, the drive-side state
machine (used by the simulated Elmo and the emulated CANopen slave) and the master-side,
non-blocking PowerSequencer (used by every backend inside the 1 kHz loop).

Transition numbers follow the standard's state diagram:

     0  start                    -> NOT_READY_TO_SWITCH_ON   automatic (power on)
     1  NOT_READY_TO_SWITCH_ON   -> SWITCH_ON_DISABLED       automatic (initialisation done)
     2  SWITCH_ON_DISABLED       -> READY_TO_SWITCH_ON       Shutdown
     3  READY_TO_SWITCH_ON       -> SWITCHED_ON              Switch on
     4  SWITCHED_ON              -> OPERATION_ENABLED        Enable operation
     5  OPERATION_ENABLED        -> SWITCHED_ON              Disable operation
     6  SWITCHED_ON              -> READY_TO_SWITCH_ON       Shutdown
     7  READY_TO_SWITCH_ON       -> SWITCH_ON_DISABLED       Quick stop / Disable voltage
     8  OPERATION_ENABLED        -> READY_TO_SWITCH_ON       Shutdown
     9  OPERATION_ENABLED        -> SWITCH_ON_DISABLED       Disable voltage
    10  SWITCHED_ON              -> SWITCH_ON_DISABLED       Disable voltage / Quick stop
    11  OPERATION_ENABLED        -> QUICK_STOP_ACTIVE        Quick stop
    12  QUICK_STOP_ACTIVE        -> SWITCH_ON_DISABLED       stop completed (option code 0..4)
                                                             or Disable voltage
    13  any                      -> FAULT_REACTION_ACTIVE    fault detected
    14  FAULT_REACTION_ACTIVE    -> FAULT                    fault reaction completed
    15  FAULT                    -> SWITCH_ON_DISABLED       Fault reset (rising edge of bit 7)
    16  QUICK_STOP_ACTIVE        -> OPERATION_ENABLED        Enable operation (option code 5..8)
"""

from __future__ import annotations

import enum

from evrr_msgs_py.drive import DriveRequestKind, DriveState

# ----------------------------------------------------------------------------- controlword
SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
ENABLE_OPERATION = 0x000F
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
DISABLE_OPERATION = 0x0007
FAULT_RESET = 0x0080

CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004  # active low: 0 = quick stop requested
CW_ENABLE_OPERATION = 0x0008
CW_FAULT_RESET = 0x0080
CW_HALT = 0x0100

# ----------------------------------------------------------------------------- statusword
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # active low: 0 = quick stop active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_FOLLOWS_TARGET = 0x1000  # cyclic sync modes: drive follows the target value

_MASK_4F = 0x004F
_MASK_6F = 0x006F

# (mask, value, state); the standard's table, checked in order.
_STATUS_PATTERNS: tuple[tuple[int, int, DriveState], ...] = (
    (_MASK_4F, 0x0000, DriveState.NOT_READY_TO_SWITCH_ON),
    (_MASK_4F, 0x0040, DriveState.SWITCH_ON_DISABLED),
    (_MASK_6F, 0x0021, DriveState.READY_TO_SWITCH_ON),
    (_MASK_6F, 0x0023, DriveState.SWITCHED_ON),
    (_MASK_6F, 0x0027, DriveState.OPERATION_ENABLED),
    (_MASK_6F, 0x0007, DriveState.QUICK_STOP_ACTIVE),
    (_MASK_4F, 0x000F, DriveState.FAULT_REACTION_ACTIVE),
    (_MASK_4F, 0x0008, DriveState.FAULT),
)

# The state bits (0x6F) a drive in each state reports.
STATE_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}


class ModesOfOperation(enum.IntEnum):
    """0x6060 modes of operation / 0x6061 display (only CST is used by this stack)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


# Enum members as module globals for the per-period code below: on CPython 3.11 `DriveState.X`
# takes EnumType's slow attribute path (its __getattr__ hook, ~0.3 us a lookup, dozens per
# 1 kHz cycle); a global is one cached load.  The drive's other per-period code (drive,
# sim.simulated_elmo, driver_node) imports them from here.
_NOT_READY = DriveState.NOT_READY_TO_SWITCH_ON
_DISABLED = DriveState.SWITCH_ON_DISABLED
_READY = DriveState.READY_TO_SWITCH_ON
_SWITCHED_ON = DriveState.SWITCHED_ON
_ENABLED = DriveState.OPERATION_ENABLED
_QUICK_STOP_ACTIVE = DriveState.QUICK_STOP_ACTIVE
_FAULT_REACTION = DriveState.FAULT_REACTION_ACTIVE
_FAULT = DriveState.FAULT
_DISCONNECTED = DriveState.DISCONNECTED
_G_ENABLE = DriveRequestKind.ENABLE
_G_DISABLE = DriveRequestKind.DISABLE
_G_QUICK_STOP = DriveRequestKind.QUICK_STOP
_G_FAULT_RESET = DriveRequestKind.FAULT_RESET


def decode_statusword(sw: int) -> DriveState:
    """Named CiA 402 state of a statusword (standard masks 0x4F / 0x6F).

    A bit pattern the standard does not define (a corrupt frame, a drive not following CiA 402)
    decodes to DISCONNECTED: the state is unknown, so it must be treated as 'not usable'.
    """
    for mask, value, state in _STATUS_PATTERNS:
        if sw & mask == value:
            return state
    return _DISCONNECTED


def is_valid_statusword(sw: int) -> bool:
    return decode_statusword(sw) is not _DISCONNECTED


class Command(enum.Enum):
    """A device control command decoded from a controlword (fault reset is an edge, not here)."""

    NONE = "none"  # bit 7 set, or a pattern that commands nothing
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch_on"  # same bits as DISABLE_OPERATION
    ENABLE_OPERATION = "enable_operation"  # also 'switch on + enable operation'
    DISABLE_VOLTAGE = "disable_voltage"
    QUICK_STOP = "quick_stop"


_C_NONE = Command.NONE  # module globals, as the DriveState members above
_C_SHUTDOWN = Command.SHUTDOWN
_C_SWITCH_ON = Command.SWITCH_ON
_C_ENABLE_OPERATION = Command.ENABLE_OPERATION
_C_QUICK_STOP = Command.QUICK_STOP
_C_DISABLE_VOLTAGE = Command.DISABLE_VOLTAGE


def decode_command(cw: int) -> Command:
    """The command a controlword gives (standard command table, bit 7 must be 0)."""
    if cw & CW_FAULT_RESET:
        return _C_NONE
    if cw & CW_ENABLE_VOLTAGE == 0:  # 0xxx xx0x
        return _C_DISABLE_VOLTAGE
    if cw & CW_QUICK_STOP == 0:  # 0xxx x01x
        return _C_QUICK_STOP
    if cw & CW_SWITCH_ON == 0:  # 0xxx x110
        return _C_SHUTDOWN
    if cw & CW_ENABLE_OPERATION == 0:  # 0xxx 0111
        return _C_SWITCH_ON
    return _C_ENABLE_OPERATION  # 0xxx 1111


# ----------------------------------------------------------------------------- drive side
class Cia402StateMachine:
    """The DRIVE-side CiA 402 state machine.

    The device owning it reports what the state machine cannot see itself:
    ``initialisation_done()`` (transition 1), ``quick_stop_done()`` once the current has ramped to
    zero (transition 12 for option codes 0..4), ``fault_reaction_done()`` (transition 14) and
    ``trigger_fault()`` (transition 13). ``voltage_present``, ``warning``, ``internal_limit``,
    ``target_reached`` and ``follows_target`` are statusword flags the device sets each period.

    quick_stop_option_code (0x605A): 0..4 leave QUICK_STOP_ACTIVE for SWITCH_ON_DISABLED when the
    stop is complete (0: at once), 5..8 stay in QUICK_STOP_ACTIVE (transition 16 allowed).
    """

    def __init__(self, quick_stop_option_code: int = 2, *, initialised: bool = True) -> None:
        if isinstance(quick_stop_option_code, bool) or not isinstance(quick_stop_option_code, int) \
                or not 0 <= quick_stop_option_code <= 8:
            raise ValueError(
                f"quick_stop_option_code = {quick_stop_option_code!r}: allowed an integer in [0, 8]")
        self.quick_stop_option_code = quick_stop_option_code
        self._state = _NOT_READY  # transition 0
        self._last_cw = 0
        self.error_code = 0
        self.fault_text = ""
        self.last_transition: int | None = 0
        self.voltage_present = True
        self.warning = False
        self.internal_limit = False
        self.target_reached = False
        self.follows_target = False
        if initialised:
            self.initialisation_done()

    # -- state ---------------------------------------------------------------------------
    @property
    def state(self) -> DriveState:
        return self._state

    @property
    def operation_enabled(self) -> bool:
        """True iff the drive may drive the commanded current."""
        return self._state is _ENABLED

    @property
    def ramping_down(self) -> bool:
        """True while current must ramp to zero (quick stop active, fault reaction active)."""
        return self._state in (_QUICK_STOP_ACTIVE, _FAULT_REACTION)

    @property
    def statusword(self) -> int:
        sw = STATE_BITS[self._state] | SW_REMOTE
        if self.voltage_present:
            sw |= SW_VOLTAGE_ENABLED
        if self.warning:
            sw |= SW_WARNING
        if self.internal_limit:
            sw |= SW_INTERNAL_LIMIT
        if self.target_reached:
            sw |= SW_TARGET_REACHED
        if self.follows_target and self._state is _ENABLED:
            sw |= SW_FOLLOWS_TARGET
        return sw

    def _go(self, state: DriveState, transition: int) -> None:
        self._state = state
        self.last_transition = transition

    # -- events ----------------------------------------------------------------------------
    def initialisation_done(self) -> None:
        """Transition 1: NOT_READY_TO_SWITCH_ON -> SWITCH_ON_DISABLED."""
        if self._state is _NOT_READY:
            self._go(_DISABLED, 1)

    def apply_controlword(self, cw: int, *, reset_allowed: bool = True) -> None:
        """Apply one controlword (one control period). reset_allowed=False refuses a fault reset
        while the fault's cause persists (e.g. bus under-voltage)."""
        cw = int(cw) & 0xFFFF
        rising_reset = bool(cw & CW_FAULT_RESET) and not self._last_cw & CW_FAULT_RESET
        self._last_cw = cw
        state = self._state
        if state is _FAULT:
            if rising_reset and reset_allowed:
                self.error_code = 0
                self.fault_text = ""
                self._go(_DISABLED, 15)
            return
        if state in (_FAULT_REACTION, _NOT_READY):
            return  # controlword ignored
        cmd = decode_command(cw)
        if cmd is _C_NONE:
            return
        if state is _DISABLED:
            if cmd is _C_SHUTDOWN:
                self._go(_READY, 2)
        elif state is _READY:
            if cmd is _C_SWITCH_ON:
                self._go(_SWITCHED_ON, 3)
            elif cmd is _C_ENABLE_OPERATION:  # 'switch on + enable operation': 3 then 4
                self._go(_ENABLED, 4)
            elif cmd in (_C_QUICK_STOP, _C_DISABLE_VOLTAGE):
                self._go(_DISABLED, 7)
        elif state is _SWITCHED_ON:
            if cmd is _C_ENABLE_OPERATION:
                self._go(_ENABLED, 4)
            elif cmd is _C_SHUTDOWN:
                self._go(_READY, 6)
            elif cmd in (_C_QUICK_STOP, _C_DISABLE_VOLTAGE):
                self._go(_DISABLED, 10)
        elif state is _ENABLED:
            if cmd is _C_SWITCH_ON:  # = disable operation
                self._go(_SWITCHED_ON, 5)
            elif cmd is _C_SHUTDOWN:
                self._go(_READY, 8)
            elif cmd is _C_DISABLE_VOLTAGE:
                self._go(_DISABLED, 9)
            elif cmd is _C_QUICK_STOP:
                self._go(_QUICK_STOP_ACTIVE, 11)
                if self.quick_stop_option_code == 0:  # no ramp: drive function disabled at once
                    self._go(_DISABLED, 12)
        elif state is _QUICK_STOP_ACTIVE:
            if cmd is _C_DISABLE_VOLTAGE:
                self._go(_DISABLED, 12)
            elif cmd is _C_ENABLE_OPERATION and self.quick_stop_option_code >= 5:
                self._go(_ENABLED, 16)

    def quick_stop_done(self) -> None:
        """The quick-stop ramp has reached zero: transition 12 for option codes 0..4."""
        if self._state is _QUICK_STOP_ACTIVE and self.quick_stop_option_code <= 4:
            self._go(_DISABLED, 12)

    def trigger_fault(self, error_code: int, text: str) -> None:
        """Transition 13 from any state. In FAULT_REACTION_ACTIVE/FAULT the first fault is kept."""
        if self._state in (_FAULT_REACTION, _FAULT):
            return
        self.error_code = int(error_code) & 0xFFFF
        self.fault_text = text
        self._go(_FAULT_REACTION, 13)

    def fault_reaction_done(self) -> None:
        """Transition 14: FAULT_REACTION_ACTIVE -> FAULT."""
        if self._state is _FAULT_REACTION:
            self._go(_FAULT, 14)


# ----------------------------------------------------------------------------- master side
# Controlword that keeps a drive where it is (used once a goal is reached).
_HOLD: dict[DriveState, int] = {
    _DISABLED: DISABLE_VOLTAGE,
    _READY: SHUTDOWN,
    _SWITCHED_ON: SWITCH_ON,
    _ENABLED: ENABLE_OPERATION,
    _QUICK_STOP_ACTIVE: QUICK_STOP,
}

_NOT_POWERED = frozenset({
    _DISABLED, _NOT_READY, _FAULT,
})
_FAULTED = frozenset({_FAULT, _FAULT_REACTION})


class PowerSequencer:
    """MASTER-side CiA 402 sequencer: one controlword per control period, never blocks.

    Goals (DriveRequestKind):
      ENABLE       SWITCH_ON_DISABLED -Shutdown-> READY -Switch on-> SWITCHED_ON -Enable op->
                   OPERATION_ENABLED (3 periods). Never resets a fault by itself; from
                   QUICK_STOP_ACTIVE it goes through Disable voltage (12) first.
      DISABLE      OPERATION_ENABLED -Disable operation (5)-> SWITCHED_ON -Disable voltage (10)->
                   SWITCH_ON_DISABLED; from other states Disable voltage at once.
      QUICK_STOP   Quick stop (11/7/10), held while QUICK_STOP_ACTIVE; for a drive that stays
                   there (option code 5..8) Disable voltage once the statusword's target-reached
                   bit reports the stop complete (pass ``statusword``).
      FAULT_RESET  in FAULT: bit 7 low, then high (rising edge) -> SWITCH_ON_DISABLED; a no-op
                   when not faulted (holds the present state).
    The initial goal is DISABLE.
    """

    def __init__(self) -> None:
        self._goal = _G_DISABLE
        self._last_cw = DISABLE_VOLTAGE
        self.cycles_since_goal = 0

    @property
    def goal(self) -> DriveRequestKind:
        return self._goal

    @property
    def last_controlword(self) -> int:
        return self._last_cw

    def set_goal(self, kind: DriveRequestKind) -> None:
        self._goal = DriveRequestKind(kind)
        self.cycles_since_goal = 0

    def goal_reached(self, state: DriveState) -> bool:
        goal = self._goal
        if goal is _G_ENABLE:
            return state is _ENABLED
        if goal is _G_DISABLE:
            return state in _NOT_POWERED
        if goal is _G_QUICK_STOP:
            return state in _NOT_POWERED
        return state not in _FAULTED and state is not _DISCONNECTED  # FAULT_RESET

    def next_controlword(self, state: DriveState, statusword: int | None = None) -> int:
        """The controlword for this period, given the state read in the last period."""
        self.cycles_since_goal += 1
        cw = self._controlword(state, statusword)
        self._last_cw = cw
        return cw

    def _controlword(self, state: DriveState, statusword: int | None) -> int:
        goal = self._goal
        if goal is _G_ENABLE and state is _ENABLED:
            return ENABLE_OPERATION  # the period's usual case first (as below)
        if goal is _G_FAULT_RESET:
            if state is _FAULT:
                # A rising edge needs bit 7 low in the previous period.
                return DISABLE_VOLTAGE if self._last_cw & CW_FAULT_RESET else FAULT_RESET
            return _HOLD.get(state, DISABLE_VOLTAGE)
        if state in _FAULTED or state in (_NOT_READY, _DISCONNECTED):
            return DISABLE_VOLTAGE
        if goal is _G_ENABLE:
            if state is _DISABLED:
                return SHUTDOWN
            if state is _READY:
                return SWITCH_ON
            if state in (_SWITCHED_ON, _ENABLED):
                return ENABLE_OPERATION
            return DISABLE_VOLTAGE  # QUICK_STOP_ACTIVE: leave it before enabling again
        if goal is _G_DISABLE:
            if state is _ENABLED:
                return DISABLE_OPERATION
            return DISABLE_VOLTAGE
        # QUICK_STOP
        if state is _QUICK_STOP_ACTIVE and statusword is not None \
                and statusword & SW_TARGET_REACHED:
            return DISABLE_VOLTAGE
        if state is _DISABLED:
            return DISABLE_VOLTAGE
        return QUICK_STOP


__all__ = [
    "DISABLE_OPERATION",
    "DISABLE_VOLTAGE",
    "ENABLE_OPERATION",
    "FAULT_RESET",
    "QUICK_STOP",
    "SHUTDOWN",
    "STATE_BITS",
    "SWITCH_ON",
    "Cia402StateMachine",
    "Command",
    "ModesOfOperation",
    "PowerSequencer",
    "decode_command",
    "decode_statusword",
    "is_valid_statusword",
]
