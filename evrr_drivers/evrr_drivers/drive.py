"""The one drive interface every backend implements (sim, canopen; later ethercat), the
per-cycle feedback record and a reusable sequencing helper. make_drive and BACKENDS are the
backend factory's (evrr_drivers.backends, which imports no backend until one is asked for),
re-exported here."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from evrr_msgs_py.drive import DriveRequestKind, DriveState
from evrr_msgs_py.sim import SimTruth

# The factory imports nothing of this module at import time: no cycle.
from .backends import BACKENDS, make_drive
from .cia402 import _ENABLED, PowerSequencer
from .units import DriveConfigError, DriveError, ElmoUnits


@dataclass(slots=True)
class DriveFeedback:
    """What one control period returns: raw Elmo values and the same in SI (via ElmoUnits)."""

    statusword: int
    state: DriveState
    error_code: int
    position_counts: int
    velocity_counts_s: int
    current_permille: int
    motor_angle: float  # rad
    motor_speed: float  # rad/s
    iq_actual: float  # A
    fault_text: str = ""


class Drive(ABC):
    """A CiA 402 drive in cyclic synchronous torque mode, one exchange per control period."""

    backend_name: str
    units: ElmoUnits

    @abstractmethod
    def open(self) -> None:
        """All set-up before the loop (may block). Leaves the drive disabled.
        Raises DriveConfigError (bad config) or DriveError (drive/bus failure)."""

    @abstractmethod
    def request(self, kind: DriveRequestKind) -> None:
        """Non-blocking: set the power-state goal, walked over the following exchange() calls."""

    @abstractmethod
    def exchange(self, iq_target: float) -> DriveFeedback:
        """ONE control period: write controlword + target (A -> per-mille), return feedback.
        The target is sent as zero unless the drive was OPERATION_ENABLED (and not stopping)."""

    @abstractmethod
    def safe_stop(self, reason: str) -> None:
        """Zero target from now on, quick stop via the sequencer, then disable."""

    @abstractmethod
    def close(self) -> None:
        """Zero current, disable, release the bus. Idempotent."""

    def sim_truth(self) -> SimTruth | None:
        """Simulation ground truth; None on real hardware."""
        return None


class DriveSequencing:
    """The master-side bookkeeping every backend needs each period (optional helper):
    PowerSequencer goal, the safe-stop chain (QUICK_STOP, then DISABLE once reached), and
    target gating (zero unless OPERATION_ENABLED and not safe-stopping; non-finite -> zero)."""

    def __init__(self) -> None:
        self.sequencer = PowerSequencer()
        self.state = DriveState.SWITCH_ON_DISABLED
        self.statusword = 0
        self.safe_stop_reason = ""
        self._stopping = False

    @property
    def stopping(self) -> bool:
        return self._stopping

    def request(self, kind: DriveRequestKind) -> None:
        kind = DriveRequestKind(kind)
        if kind is DriveRequestKind.ENABLE:
            self._stopping = False  # an explicit enable ends a safe stop
            self.safe_stop_reason = ""
        self.sequencer.set_goal(kind)

    def safe_stop(self, reason: str) -> None:
        if not self._stopping:
            self.safe_stop_reason = reason
        self._stopping = True
        self.sequencer.set_goal(DriveRequestKind.QUICK_STOP)

    def next_controlword(self) -> int:
        return self.sequencer.next_controlword(self.state, self.statusword)

    def gate_target(self, iq_target: float) -> float:
        if self._stopping or self.state is not _ENABLED or not math.isfinite(iq_target):
            return 0.0
        return iq_target

    def observe(self, statusword: int, state: DriveState) -> None:
        """Record the state read this period; advance the safe-stop chain."""
        self.statusword = statusword
        self.state = state
        seq = self.sequencer
        if self._stopping and seq.goal is DriveRequestKind.QUICK_STOP and seq.goal_reached(state):
            seq.set_goal(DriveRequestKind.DISABLE)


class SequencedDrive(Drive):
    """A Drive whose power sequencing is a DriveSequencing in self._seq (both backends)."""

    _seq: DriveSequencing

    @property
    def state(self) -> DriveState:
        """The state read in the last period."""
        return self._seq.state

    @property
    def statusword(self) -> int:
        """The statusword read in the last period."""
        return self._seq.statusword

    @property
    def stopping(self) -> bool:
        """True while a safe stop holds the target at zero (cleared by request(ENABLE))."""
        return self._seq.stopping

    @property
    def safe_stop_reason(self) -> str:
        return self._seq.safe_stop_reason


__all__ = [
    "BACKENDS",
    "Drive",
    "DriveConfigError",
    "DriveError",
    "DriveFeedback",
    "DriveSequencing",
    "make_drive",
]
