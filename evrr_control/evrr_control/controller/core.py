"""The jump controller's phase state machine (evrr_model.md §7), ROS-free.

    idle --position--> positioning --settled--> ready --start--> burst --q2>=takeoff--> flight
    flight --arrived/timeout--> landing --touchdown, settled--> done --reset--> idle
    any phase --limit, drive fault, stale/NaN state, abort--> fault --reset--> idle

One call of step() per motor state (the driver's 1 kHz cycle) returns the Iq command that
answers it, the phase transition it caused (if any) and the drive power-state request the
controller wants (if any). Time comes from the motor-state stamps, so a scripted stream and
the real loop run the same code. Cheap by construction: scalar math only, no allocation but
the small output object, at most one transition per step.

Control laws (joint space, tau_J -> Iq = tau_J / (k(q2) K_T), see kinematics.py):
- positioning/ready: PD to a set point ramped from the current angle to q2_0 at
  positioning_speed, plus the static load torque gravity_compensation * M g J(q2).
- burst: Iq = iq_peak, open loop; ends on the first sample with q2 >= q2_takeoff_detect (that
  same sample already gets the flight command).
- flight: PD to q2_flight (flight gains), no load feed-forward (the foot is off the ground).
- landing: PD to q2_landing (landing gains). Touchdown is detected when the ground pushes the
  knee into flexion: the angle falls more than touchdown_angle_error below q2_landing, or the
  knee flexes faster than touchdown_speed. From then on the load feed-forward is added, and
  the landing is complete (-> done) once |error| < landing_settle_tol and |omega_J| <
  settle_speed_tol held for landing_settle_time.
- done: the landing law keeps holding the load until 'reset' (which disables the drive).
- fault: Iq = 0 and one quick_stop request on entry.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from evrr_msgs_py.drive import DriveRequestKind, DriveState, DriveStatus, MotorState
from evrr_msgs_py.jump import JumpCommandKind, JumpPhase, PhaseTransition

from .config import JumpConfig, validate_config
from .kinematics import KneeKinematics

if TYPE_CHECKING:
    from ..platform_params import Platform

_NS = 1_000_000_000
_ENERGIZED = frozenset({
    JumpPhase.POSITIONING, JumpPhase.READY, JumpPhase.BURST, JumpPhase.FLIGHT,
    JumpPhase.LANDING, JumpPhase.DONE,
})
_DRIVE_FAULT_STATES = frozenset({DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE})
_JUMPING = frozenset({JumpPhase.BURST, JumpPhase.FLIGHT, JumpPhase.LANDING})


class MotorStateLike(Protocol):
    stamp_ns: int
    motor_angle: float
    motor_speed: float
    iq_actual: float


@dataclass(slots=True)
class StepOutput:
    """What one step answers: the Iq command [A] and, rarely, a transition / drive request."""

    iq_command: float
    q2: float
    omega_j: float
    transition: PhaseTransition | None = None
    drive_request: DriveRequestKind | None = None


@dataclass(slots=True)
class CommandResult:
    command: JumpCommandKind
    accepted: bool
    reason: str
    transition: PhaseTransition | None = None
    drive_request: DriveRequestKind | None = None


def _ns(seconds: float) -> int:
    return round(seconds * _NS)


class JumpStateMachine:
    """The phase state machine. Thread-safe: step(), handle_command(), set_drive_status()
    and check_stale() may be called from different threads (one uncontended lock)."""

    def __init__(self, config: JumpConfig, kinematics: KneeKinematics) -> None:
        self.config = config
        self._kin = kinematics
        self._lock = threading.Lock()
        c = config
        # Everything the 1 kHz path reads, pre-converted (ns for times).
        self._q0 = c.q2_0
        self._q_detect = c.q2_takeoff_detect
        self._q_flight = c.q2_flight
        self._q_land = c.q2_landing
        self._q_lo, self._q_hi = c.q2_limit_min, c.q2_limit_max
        self._iq_lim = c.iq_limit_a
        self._iq_peak = min(c.iq_peak, c.iq_limit_a)
        self._iq_pos = min(c.positioning_iq_max, c.iq_limit_a)
        self._w_lim = c.motor_speed_limit
        self._gc = c.gravity_compensation
        self._stale_ns = _ns(c.stale_state_s)
        self._settle_ns = _ns(c.settle_time)
        self._land_settle_ns = _ns(c.landing_settle_time)
        self._t_pos_ns = _ns(c.positioning_timeout)
        self._t_enable_ns = _ns(c.enable_timeout)
        self._t_burst_ns = _ns(c.burst_timeout)
        self._t_flight_ns = _ns(c.flight_timeout)
        self._t_land_ns = _ns(c.landing_timeout)
        self._auto_delay_ns = _ns(c.auto_start_delay)

        self._phase = JumpPhase.IDLE
        self._phase_since: int | None = None  # stamp at which the phase began
        self._last_stamp: int | None = None
        self._q2 = math.nan
        self._drive: DriveStatus | None = None
        self._auto_armed = c.auto_start
        self._enabled = False  # positioning: the drive has reported OPERATION_ENABLED
        self._setpoint = math.nan
        self._settle_since: int | None = None
        self._touchdown = False
        self.touchdown_stamp_ns = 0  # stamp of the last touchdown detection (landing)
        self.transitions: list[PhaseTransition] = []

    @classmethod
    def from_platform(cls, config: JumpConfig, platform: Platform) -> JumpStateMachine:
        """Validate the configuration against the platform and build the machine."""
        validate_config(config, platform)
        kin = KneeKinematics(platform.transmission, platform.leg, platform.kt,
                             platform.plant_params.g, config.k_min)
        return cls(config, kin)

    # -- inspection ---------------------------------------------------------------------------
    @property
    def phase(self) -> JumpPhase:
        return self._phase

    @property
    def energized(self) -> bool:
        """True in the phases where the controller commands current."""
        return self._phase in _ENERGIZED

    @property
    def drive_status(self) -> DriveStatus | None:
        return self._drive

    # -- inputs -------------------------------------------------------------------------------
    def set_drive_status(self, status: DriveStatus) -> None:
        with self._lock:
            self._drive = status

    def step(self, state: MotorStateLike, drive_status: DriveStatus | None = None) -> StepOutput:
        """Answer one motor state. drive_status, when given, replaces the last known one."""
        with self._lock:
            if drive_status is not None:
                self._drive = drive_status
            return self._step(state.stamp_ns, state.motor_angle, state.motor_speed,
                              state.iq_actual)

    def check_stale(self, seconds_since_last_state: float) -> StepOutput | None:
        """Wall-clock watchdog (the node's timer): fault when the state stream stopped."""
        with self._lock:
            if self._phase not in _ENERGIZED or seconds_since_last_state * _NS <= self._stale_ns:
                return None
            stamp = self._last_stamp or 0
            return self._fault(stamp, self._q2,
                               f"stale motor state: none for {seconds_since_last_state * 1e3:.1f} ms"
                               f" > stale_state_ms = {self.config.stale_state_ms:g} ms")

    def handle_command(self, kind: JumpCommandKind) -> CommandResult:
        with self._lock:
            return self._command(JumpCommandKind(kind))

    # -- commands -----------------------------------------------------------------------------
    def _command(self, kind: JumpCommandKind) -> CommandResult:
        phase = self._phase
        stamp = self._last_stamp
        if kind is JumpCommandKind.POSITION:
            if phase is not JumpPhase.IDLE:
                return CommandResult(kind, False, f"'position' is accepted only in idle "
                                                  f"(phase is {phase.value})")
            if stamp is None:
                # Nothing to position from: the joint angle is unknown and the stale-state
                # watchdog would fault the moment the drive is enabled.
                return CommandResult(kind, False, "no motor state received yet: the joint "
                                                  "angle is unknown (is the driver running?)")
            drive = self._drive
            if drive is not None and drive.state in _DRIVE_FAULT_STATES:
                return CommandResult(kind, False, f"drive reports {drive.state.value} "
                                                  f"({drive.fault or 'no text'}); clear it first")
            tr = self._start_positioning(stamp, "position command")
            return CommandResult(kind, True, "positioning to q2_0", tr, DriveRequestKind.ENABLE)
        if kind is JumpCommandKind.START:
            if phase is JumpPhase.READY:
                tr = self._enter(JumpPhase.BURST, stamp, "start command")
                return CommandResult(kind, True, "burst", tr)
            if phase in _JUMPING:
                return CommandResult(kind, False, f"a jump is already in progress "
                                                  f"(phase {phase.value})")
            return CommandResult(kind, False, f"not positioned: 'start' is accepted only in "
                                              f"ready (phase is {phase.value})")
        if kind is JumpCommandKind.ABORT:
            if phase in _ENERGIZED:
                out = self._fault(stamp or 0, self._q2, "abort command")
                return CommandResult(kind, True, "safe stop", out.transition, out.drive_request)
            if phase is JumpPhase.FAULT:
                return CommandResult(kind, True, "already in fault; quick stop repeated", None,
                                     DriveRequestKind.QUICK_STOP)
            return CommandResult(kind, True, "idle: nothing is energized")
        if kind is JumpCommandKind.RESET:
            if phase not in (JumpPhase.DONE, JumpPhase.FAULT):
                return CommandResult(kind, False, f"'reset' is accepted only in done or fault "
                                                  f"(phase is {phase.value})")
            drive = self._drive
            request = (DriveRequestKind.FAULT_RESET
                       if drive is not None and drive.state in _DRIVE_FAULT_STATES
                       else DriveRequestKind.DISABLE)
            tr = self._enter(JumpPhase.IDLE, stamp, "reset command")
            return CommandResult(kind, True, f"idle, drive {request.value}", tr, request)
        raise ValueError(f"unknown jump command {kind!r}")  # unreachable: JumpCommandKind()

    # -- the 1 kHz step ----------------------------------------------------------------------
    def _step(self, stamp: int, theta: float, omega_m: float, iq_actual: float) -> StepOutput:
        phase = self._phase
        if not (math.isfinite(theta) and math.isfinite(omega_m) and math.isfinite(iq_actual)):
            if phase is JumpPhase.FAULT:
                return StepOutput(0.0, math.nan, math.nan)
            return self._fault(stamp, math.nan,
                               f"non-finite motor state (angle={theta}, speed={omega_m}, "
                               f"iq={iq_actual})")
        prev = self._last_stamp
        self._last_stamp = stamp
        try:
            q2, k_eff, wj = self._kin.measure(theta, omega_m)
        except (OverflowError, ValueError):  # an absurd encoder value overflows the map
            if phase is JumpPhase.FAULT:
                return StepOutput(0.0, math.nan, math.nan)
            return self._fault(stamp, math.nan, f"motor state outside the transmission's map "
                                                f"(angle={theta}, speed={omega_m})")
        self._q2 = q2
        if phase not in _ENERGIZED:
            if phase is JumpPhase.IDLE and self._auto_armed:
                self._auto_armed = False
                tr = self._start_positioning(stamp, "auto_start")
                return StepOutput(0.0, q2, wj, tr, DriveRequestKind.ENABLE)
            return StepOutput(0.0, q2, wj)

        if self._phase_since is None:
            self._phase_since = stamp
        if prev is not None:
            gap = stamp - prev
            if gap < 0:
                return self._fault(stamp, q2, f"motor state stamp went back by {-gap / 1e6:.3f} ms")
            if gap > self._stale_ns:
                return self._fault(stamp, q2, f"stale motor state: {gap / 1e6:.1f} ms gap > "
                                              f"stale_state_ms = {self.config.stale_state_ms:g} ms")
            dt = gap * 1e-9
        else:
            dt = 0.0
        if q2 < self._q_lo or q2 > self._q_hi:
            return self._fault(stamp, q2, f"joint range exceeded: q2 = {q2:.4f} rad outside "
                                          f"[q2_limit_min, q2_limit_max] = "
                                          f"[{self._q_lo:g}, {self._q_hi:g}]")
        if abs(omega_m) > self._w_lim:
            return self._fault(stamp, q2, f"motor speed limit: |{omega_m:.1f}| rad/s > "
                                          f"motor_speed_limit = {self._w_lim:.1f} rad/s")
        drive_problem = self._drive_problem()
        if drive_problem:
            return self._fault(stamp, q2, drive_problem)
        elapsed = stamp - self._phase_since

        if phase is JumpPhase.POSITIONING:
            return self._positioning(stamp, q2, k_eff, wj, dt, elapsed)
        if phase is JumpPhase.READY:
            tr = None
            if self.config.auto_start and elapsed >= self._auto_delay_ns:
                tr = self._enter(JumpPhase.BURST, stamp, "auto_start", q2)
                return StepOutput(self._iq_peak, q2, wj, tr)
            return StepOutput(self._hold(self._q0, 0.0, q2, k_eff, wj), q2, wj)
        if phase is JumpPhase.BURST:
            if q2 >= self._q_detect:
                tr = self._enter(JumpPhase.FLIGHT, stamp,
                                 f"take-off detected: q2 = {q2:.4f} >= q2_takeoff_detect = "
                                 f"{self._q_detect:g} rad", q2)
                return StepOutput(self._flight_law(q2, k_eff, wj), q2, wj, tr)
            if elapsed > self._t_burst_ns:
                return self._fault(stamp, q2, f"burst timeout: q2 = {q2:.4f} rad did not reach "
                                              f"q2_takeoff_detect within "
                                              f"{self.config.burst_timeout:g} s")
            return StepOutput(self._iq_peak, q2, wj)
        if phase is JumpPhase.FLIGHT:
            e = self._q_flight - q2
            arrived = abs(e) < self.config.flight_arrive_tol and \
                abs(wj) < self.config.flight_arrive_speed
            if arrived or elapsed > self._t_flight_ns:
                reason = ("flight angle reached" if arrived
                          else f"flight_timeout ({self.config.flight_timeout:g} s)")
                tr = self._enter(JumpPhase.LANDING, stamp, reason, q2)
                return StepOutput(self._landing_law(q2, k_eff, wj), q2, wj, tr)
            return StepOutput(self._flight_law(q2, k_eff, wj), q2, wj)
        if phase is JumpPhase.LANDING:
            return self._landing(stamp, q2, k_eff, wj, elapsed)
        # DONE: keep holding the landed pose.
        return StepOutput(self._landing_law(q2, k_eff, wj), q2, wj)

    def _drive_problem(self) -> str:
        """Why the drive is unusable now, or '' (positioning waits for the enable first)."""
        d = self._drive
        if self._phase is JumpPhase.POSITIONING and not self._enabled:
            if d is not None and d.state in _DRIVE_FAULT_STATES:
                return f"drive fault while enabling: {d.state.value} (0x{d.error_code:04X} {d.fault})"
            return ""
        if d is None:
            return "drive status unknown"
        if d.state in _DRIVE_FAULT_STATES:
            return f"drive fault: {d.state.value} (error 0x{d.error_code:04X} {d.fault})".strip()
        if d.safe_stop:
            return f"drive safe stop: {d.fault or d.state.value}"
        if d.state is not DriveState.OPERATION_ENABLED:
            return f"drive left OPERATION_ENABLED: {d.state.value}"
        return ""

    def _positioning(self, stamp: int, q2: float, k_eff: float, wj: float, dt: float,
                     elapsed: int) -> StepOutput:
        cfg = self.config
        if elapsed > self._t_pos_ns:
            return self._fault(stamp, q2, f"positioning timeout: not settled at q2_0 within "
                                          f"{cfg.positioning_timeout:g} s (q2 = {q2:.4f} rad)")
        if not self._enabled:
            d = self._drive
            if d is not None and d.state is DriveState.OPERATION_ENABLED and not d.safe_stop:
                self._enabled = True
                self._setpoint = q2  # ramp from where the knee is
            elif elapsed > self._t_enable_ns:
                state = d.state.value if d is not None else "no drive status"
                return self._fault(stamp, q2, f"drive not OPERATION_ENABLED within "
                                              f"enable_timeout = {cfg.enable_timeout:g} s ({state})")
            else:
                return StepOutput(0.0, q2, wj)
        # Set-point ramp towards q2_0.
        sp, step = self._setpoint, cfg.positioning_speed * dt
        if sp < self._q0 - step:
            sp, sp_dot = sp + step, cfg.positioning_speed
        elif sp > self._q0 + step:
            sp, sp_dot = sp - step, -cfg.positioning_speed
        else:
            sp, sp_dot = self._q0, 0.0
        self._setpoint = sp
        iq = self._hold(sp, sp_dot, q2, k_eff, wj)
        if sp == self._q0 and abs(q2 - self._q0) < cfg.settle_angle_tol \
                and abs(wj) < cfg.settle_speed_tol:
            if self._settle_since is None:
                self._settle_since = stamp
            if stamp - self._settle_since >= self._settle_ns:
                tr = self._enter(JumpPhase.READY, stamp,
                                 f"settled at q2_0: |error| = {abs(q2 - self._q0):.4f} rad, "
                                 f"|omega_J| = {abs(wj):.3f} rad/s for {cfg.settle_time:g} s", q2)
                return StepOutput(iq, q2, wj, tr)
        else:
            self._settle_since = None
        return StepOutput(iq, q2, wj)

    def _landing(self, stamp: int, q2: float, k_eff: float, wj: float,
                 elapsed: int) -> StepOutput:
        cfg = self.config
        e = self._q_land - q2
        if not self._touchdown and (e > cfg.touchdown_angle_error or wj < -cfg.touchdown_speed):
            self._touchdown = True
            self.touchdown_stamp_ns = stamp
        iq = self._landing_law(q2, k_eff, wj)
        if self._touchdown and abs(e) < cfg.landing_settle_tol and abs(wj) < cfg.settle_speed_tol:
            if self._settle_since is None:
                self._settle_since = stamp
            if stamp - self._settle_since >= self._land_settle_ns:
                td_ms = (stamp - self.touchdown_stamp_ns) / 1e6
                tr = self._enter(JumpPhase.DONE, stamp,
                                 f"landed and settled ({td_ms:.0f} ms after touchdown): "
                                 f"|error| = {abs(e):.4f} rad", q2)
                return StepOutput(iq, q2, wj, tr)
        else:
            self._settle_since = None
        if elapsed > self._t_land_ns:
            what = "did not settle" if self._touchdown else "no touchdown detected"
            return self._fault(stamp, q2, f"landing timeout ({cfg.landing_timeout:g} s): {what}")
        return StepOutput(iq, q2, wj)

    # -- control laws (return a clipped Iq) ----------------------------------------------------
    def _hold(self, sp: float, sp_dot: float, q2: float, k_eff: float, wj: float) -> float:
        c = self.config
        tau = c.positioning_kp * (sp - q2) + c.positioning_kd * (sp_dot - wj) \
            + self._gc * self._kin.load_torque(q2)
        return _clip(self._kin.current_for_torque(tau, k_eff), self._iq_pos)

    def _flight_law(self, q2: float, k_eff: float, wj: float) -> float:
        c = self.config
        tau = c.flight_kp * (self._q_flight - q2) - c.flight_kd * wj
        return _clip(self._kin.current_for_torque(tau, k_eff), self._iq_lim)

    def _landing_law(self, q2: float, k_eff: float, wj: float) -> float:
        c = self.config
        tau = c.landing_kp * (self._q_land - q2) - c.landing_kd * wj
        if self._touchdown:
            tau += self._gc * self._kin.load_torque(q2)
            return _clip(self._kin.current_for_torque(tau, k_eff), self._iq_pos)
        return _clip(self._kin.current_for_torque(tau, k_eff), self._iq_lim)

    # -- phase bookkeeping ---------------------------------------------------------------------
    def _enter(self, phase: JumpPhase, stamp: int | None, reason: str,
               q2: float | None = None) -> PhaseTransition:
        tr = PhaseTransition(phase=phase, previous=self._phase, reason=reason,
                             stamp_ns=stamp or 0, q2=self._q2 if q2 is None else q2)
        self._phase = phase
        self._phase_since = stamp
        self._settle_since = None
        if phase is JumpPhase.LANDING:
            self._touchdown = False
        self.transitions.append(tr)
        return tr

    def _start_positioning(self, stamp: int | None, reason: str) -> PhaseTransition:
        self._enabled = False
        self._setpoint = math.nan
        self._touchdown = False
        tr = self._enter(JumpPhase.POSITIONING, stamp, reason)
        # Stamps before the enable request do not count towards the gap check.
        self._last_stamp = None
        return tr

    def _fault(self, stamp: int, q2: float, reason: str) -> StepOutput:
        tr = self._enter(JumpPhase.FAULT, stamp, reason, q2)
        return StepOutput(0.0, q2, math.nan, tr, DriveRequestKind.QUICK_STOP)


def _clip(x: float, limit: float) -> float:
    if x > limit:
        return limit
    if x < -limit:
        return -limit
    return x


CycleHook = Callable[[MotorState], float | None]


def make_cycle_hook(machine: JumpStateMachine,
                    on_output: Callable[[MotorStateLike, StepOutput], None] | None = None,
                    drive_status: Callable[[], DriveStatus | None] | None = None,
                    ) -> CycleHook:
    """A driver-loop hook for the composed pipeline: hook(state) -> Iq command [A].

    The driver calls it inside its cycle with the state it just read and applies the returned
    current at the next cycle (as it would a command arriving over the topic). drive_status,
    when given, is polled every cycle for the drive's newest status (e.g. the driver's
    ``status`` attribute); otherwise feed changes with machine.set_drive_status(). on_output,
    when given, receives every (state, output) pair: the host publishes the transition and
    hands the drive request to the drive from there; it runs on the 1 kHz path, so it must
    only enqueue.
    """
    step = machine.step

    def hook(state: MotorStateLike) -> float:
        out = step(state, drive_status() if drive_status is not None else None)
        if on_output is not None:
            on_output(state, out)
        return out.iq_command

    return hook


__all__ = [
    "CommandResult",
    "CycleHook",
    "JumpStateMachine",
    "MotorStateLike",
    "StepOutput",
    "make_cycle_hook",
]
