"""DriverCycle: everything one control period does, ROS-free (it publishes CDR bytes
through callables), so the benchmark and unit tests run it without a node."""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

from evrr_control.recording.recorder import CdrTemplate, serialize_for_bag
from evrr_msgs_py.drive import (
    CurrentCommand,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
)
from evrr_msgs_py.sim import SimTruth

from ..cia402 import _ENABLED, _FAULTED
from ..command_slot import (
    _LATE_APPLIED,
    _NON_FINITE,
    _NONE,
    _ON_TIME,
    CommandSelector,
    CommandSlot,
)
from ..drive import Drive, DriveFeedback
from ..loop_stats import CommandStats
from ..watchdog import Watchdog
from .config import DriverConfig

CycleHook = Callable[[MotorState], "float | None"]
# Statusword bits that may change every cycle (warning, target reached, internal limit):
# a change of only these does not republish DriveStatus.
_PER_CYCLE_STATUS_BITS = 0x0080 | 0x0400 | 0x0800
# The enum members the cycle compares with every period (_ENABLED, _NONE, ...) are module
# globals of cia402 / command_slot: `DriveState.X` is slow on CPython 3.11.
CLAMP_WARN_PERIOD_NS = 1_000_000_000


# Every message of the cycle goes out as exact CDR bytes packed in one struct call (CdrTemplate,
# a microsecond or two, where filling and publishing a message object costs ~14 us), with
# zeroed padding: a serialized message object carries whatever the middleware's buffer held
# before in its padding bytes, so two identical runs would not record identical bytes.
def _state_cdr() -> CdrTemplate:
    return CdrTemplate(lambda st, v: MotorState(st, *v).to_msg(), 3)


def _command_cdr() -> CdrTemplate:
    return CdrTemplate(lambda st, v: CurrentCommand(st, v[0]).to_msg(), 1)


def _truth_cdr() -> CdrTemplate:
    def build(stamp_ns: int, values) -> Any:
        msg = SimTruth(stamp_ns, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False).to_msg()
        msg.position = [float(v) for v in values]
        return msg
    return CdrTemplate(build, 7)


def raw_publish(publisher: Any) -> Publish:
    """publisher.publish for the cycle's CDR bytes without rclpy's per-call type dispatch and
    handle guard (about half of a publish that no reader matches): the loop publishes bytes
    only, and it is stopped before any publisher is destroyed (_teardown, then destroy_node)."""
    return publisher.handle.publish_raw


def _truth_values(t: SimTruth) -> tuple[float, ...]:
    return (t.q2, t.q2_dot, t.com_height, t.com_velocity, t.hip_height, t.ground_force,
            1.0 if t.in_contact else 0.0)


def _values_of_sim_truth(drive: Drive) -> tuple[int, tuple[float, ...]] | None:
    """drive.sim_truth() as SimDrive.sim_truth_values() gives it: (stamp_ns, the values)."""
    t = drive.sim_truth()
    return None if t is None else (t.stamp_ns, _truth_values(t))


# ------------------------------------------------------------------------------ the cycle
Publish = Callable[[Any], None]
Log = Callable[[str, str], None]  # (level 'info'|'warn'|'error', text)


class DriverCycle:
    """Everything one control period does; ROS-free (publishing CDR bytes through callables),
    so the benchmark and unit tests can run it without a node. Runs in the loop thread only; other
    threads talk to it through `slot` (commands) and `requests` (drive requests)."""

    def __init__(
        self,
        drive: Drive,
        config: DriverConfig,
        publish_state: Publish,
        publish_status: Publish,
        publish_truth: Publish | None = None,
        publish_command: Publish | None = None,
        log: Log | None = None,
        cycle_hook: CycleHook | None = None,
        epoch_offset_ns: int | None = None,
        commanding: bool = True,
    ) -> None:
        """commanding: whether commands and drive requests are taken from the first cycle
        (the node starts inactive, False, and sets it on activate)."""
        self.drive = drive
        self.config = config
        self.command_stats = CommandStats()
        self.slot = CommandSlot()
        self.hook_slot = CommandSlot()
        self.selector = CommandSelector(self.slot, config.iq_limit_a, config.max_age_cycles,
                                        self.command_stats)
        self.watchdog = Watchdog(config.watchdog_ns)
        self.requests: collections.deque[DriveRequestKind] = collections.deque()
        self._publish_state = publish_state
        self._publish_status = publish_status
        self._publish_truth = publish_truth
        self._publish_command = publish_command
        self._log = log or (lambda level, text: None)
        self._state_cdr = _state_cdr()
        self._truth_cdr = _truth_cdr()
        self._command_cdr = _command_cdr()
        # The truth as (stamp, the published values): the sim backend's own sim_truth_values
        # (no SimTruth per cycle), else from sim_truth().
        self._sim_truth_values = getattr(drive, "sim_truth_values", None) \
            or (lambda: _values_of_sim_truth(drive))
        # Stamps: the monotonic wake-up time shifted to the wall clock once (cheap, monotonic).
        self.epoch_offset_ns = (time.time_ns() - time.monotonic_ns()
                                if epoch_offset_ns is None else epoch_offset_ns)
        self.cycle_hook = cycle_hook
        if cycle_hook is not None:
            self.selector.set_slot(self.hook_slot)
        self.safe_stop_active = False
        self.safe_stop_reason = ""
        self.safe_stops = 0
        self.rejected_commands = 0
        self.drive_state = DriveState.SWITCH_ON_DISABLED
        self.status: DriveStatus | None = None
        self.status_changes = 0
        self.cycles = 0
        self.last_stamp_ns = 0
        # Lifecycle: commands and drive requests are taken only while active (set_commanding).
        self.commanding = commanding
        self._commanding_wanted = commanding
        self._pending_drive_stop = ""
        self._requested_stop = ""  # set by request_safe_stop, acted on by the next step
        self._status_key: tuple | None = None
        self._last_clamp_warn_ns = -CLAMP_WARN_PERIOD_NS
        self._clamped_since_warn = 0

    def closed_status(self, state: DriveState, statusword: int) -> DriveStatus | None:
        """The drive status after the drive was closed (loop stopped), stamped one period
        after the last state (lockstep) or now; None when it is the last status already."""
        last = self.status
        if last is not None and last.state is state and last.statusword == statusword:
            return None
        stamp_ns = (self.last_stamp_ns + self.config.period_ns if self.config.lockstep
                    else self.epoch_offset_ns + time.monotonic_ns())
        return self._new_status(state, statusword, last.error_code if last is not None else 0,
                                self.safe_stop_reason, stamp_ns)

    def _new_status(self, state: DriveState, statusword: int, error_code: int, fault: str,
                    stamp_ns: int) -> DriveStatus:
        """The new last drive status (counted in status_changes)."""
        self.status = DriveStatus(
            state=state, statusword=statusword, error_code=error_code, fault=fault,
            backend=self.drive.backend_name, safe_stop=self.safe_stop_active, stamp_ns=stamp_ns)
        self.status_changes += 1
        return self.status

    # -- inputs from other threads --------------------------------------------------------
    def submit_command(self, answers_stamp_ns: int, iq_command: float) -> bool:
        """From the subscription callback; False when ignored (a cycle hook is in charge)."""
        if self.cycle_hook is not None:
            return False
        self.slot.put(answers_stamp_ns, iq_command)
        return True

    def submit_request(self, kind: DriveRequestKind) -> None:
        self.requests.append(kind)

    def set_commanding(self, on: bool) -> None:
        """Lifecycle active (True) or inactive (False), taken by the next step. Off: zero
        current from that cycle on and the drive disabled; requests and commands not taken.
        From any thread (one attribute store)."""
        self._commanding_wanted = on

    def set_cycle_hook(self, hook: CycleHook | None) -> None:
        """Switch the command source at the next cycle (call from the loop thread, or before
        the loop starts)."""
        self.cycle_hook = hook
        self.selector.set_slot(self.hook_slot if hook is not None else self.slot)
        self.selector.zero()

    # -- the period -------------------------------------------------------------------------
    def step(self, deadline_ns: int, wake_ns: int) -> None:
        stamp_ns = wake_ns + self.epoch_offset_ns
        if self._pending_drive_stop:
            # Zero current went out last cycle; now the quick stop.
            self.drive.safe_stop(self._pending_drive_stop)
            self._pending_drive_stop = ""
        if self._commanding_wanted is not self.commanding:
            self._switch_commanding(self._commanding_wanted)
        if self.commanding:
            while self.requests:
                self._apply_request(self.requests.popleft())
            iq = self._command_for_this_cycle(deadline_ns)
        else:
            self.selector.take()  # dropped: not commanding
            iq = 0.0
        fb = self.drive.exchange(iq)
        self.cycles += 1
        # The drive status of this cycle goes out before its state: a separate-process
        # controller then steps state n knowing status n (in lockstep the status publisher
        # waits for its acknowledgements), as the composed one reads it directly.
        self._observe_drive(fb, stamp_ns)
        self._publish_state(self._state_cdr(stamp_ns, (fb.motor_angle, fb.motor_speed,
                                                       fb.iq_actual)))
        self.selector.note_state(stamp_ns)
        self.last_stamp_ns = stamp_ns
        if self._publish_truth is not None:
            truth = self._sim_truth_values()
            if truth is not None:
                self._publish_truth(self._truth_cdr(stamp_ns, truth[1]))
        if self.cycle_hook is not None and self.commanding:
            self._step_hook(stamp_ns, fb)

    def _switch_commanding(self, on: bool) -> None:
        self.commanding = on
        if on:
            self.selector.discard_pending()  # never apply a command sent while inactive
            return
        self.requests.clear()
        self.selector.zero()
        self.watchdog.stand_down()
        self._pending_drive_stop = ""
        self.drive.request(DriveRequestKind.DISABLE)
        self._log("info", "not commanding (inactive): zero current from this cycle, drive "
                          "request 'disable'")

    def _command_for_this_cycle(self, deadline_ns: int) -> float:
        sel = self.selector
        outcome = sel.take()
        stats = self.command_stats
        if self._requested_stop:
            reason, self._requested_stop = self._requested_stop, ""
            self._safe_stop(reason, stop_now=False)
        if self.safe_stop_active:
            if outcome is not _NONE:
                stats.ignored_safe_stop += 1
            return 0.0
        if outcome is _ON_TIME or outcome is _LATE_APPLIED:
            if self.drive_state is _ENABLED:
                self.watchdog.feed(deadline_ns)
            if sel.last_clamped:
                self._note_clamp(deadline_ns)
        elif outcome is _NON_FINITE:
            if self.config.nan_policy == "safe_stop":
                self._safe_stop("non-finite current command (NaN/inf)", stop_now=False)
                return 0.0
            self.rejected_commands += 1
        elif outcome is _NONE and self.watchdog.running:
            stats.missing += 1
        if self.watchdog.check(deadline_ns):
            silence_ms = (deadline_ns - self.watchdog.last_fresh_ns) / 1e6
            self._safe_stop(
                f"watchdog: no fresh current command for {silence_ms:.1f} ms "
                f"(watchdog_ms = {self.config.watchdog_ns / 1e6:g})",
                stop_now=False,
            )
            return 0.0
        return sel.iq_in_force

    def request_safe_stop(self, reason: str) -> None:
        """The watchdog's safe stop, taken by the next step: zero current from that step on,
        quick stop the one after. From the loop thread (a lost lockstep participant) or another
        thread (a single string store)."""
        self._requested_stop = reason

    def _note_clamp(self, now_ns: int) -> None:
        self._clamped_since_warn += 1
        if now_ns - self._last_clamp_warn_ns >= CLAMP_WARN_PERIOD_NS:
            self._log(
                "warn",
                f"{self._clamped_since_warn} current command(s) beyond iq_limit_a = "
                f"{self.config.iq_limit_a:g} A clamped (total {self.command_stats.clamped})",
            )
            self._last_clamp_warn_ns = now_ns
            self._clamped_since_warn = 0

    def _safe_stop(self, reason: str, stop_now: bool) -> None:
        """Zero current from this cycle on; quick stop now (stop_now) or next cycle."""
        if self.safe_stop_active:
            return
        self.safe_stop_active = True
        self.safe_stop_reason = reason
        self.safe_stops += 1
        self.selector.zero()
        self.watchdog.stand_down()
        if stop_now:
            self.drive.safe_stop(reason)
        else:
            self._pending_drive_stop = reason
        self._log("error", f"safe stop: {reason}")

    def _apply_request(self, kind: DriveRequestKind) -> None:
        sel = self.selector
        sel.zero()
        if kind is DriveRequestKind.ENABLE or kind is DriveRequestKind.FAULT_RESET:
            if self.safe_stop_active:
                self._log("info", f"safe stop cleared by '{kind.value}' ({self.safe_stop_reason})")
            self.safe_stop_active = False
            self.safe_stop_reason = ""
            self._pending_drive_stop = ""
            self.watchdog.reset()
            # Never enable into a command sent before the request.
            sel.discard_pending()
        else:
            self.watchdog.stand_down()
        self.drive.request(kind)
        self._log("info", f"drive request '{kind.value}'")

    def _observe_drive(self, fb: DriveFeedback, stamp_ns: int) -> None:
        state = fb.state
        if state is not self.drive_state:
            if state in _FAULTED and not self.safe_stop_active:
                self._safe_stop(
                    f"drive fault 0x{fb.error_code:04X}: {fb.fault_text or 'no text'}",
                    stop_now=True,
                )
            if state is not _ENABLED:
                self.watchdog.stand_down()
            self.drive_state = state
        key = (state, fb.statusword & ~_PER_CYCLE_STATUS_BITS, fb.error_code, fb.fault_text,
               self.safe_stop_active, self.safe_stop_reason)
        if key != self._status_key:
            self._status_key = key
            fault = self.safe_stop_reason or fb.fault_text
            if fb.fault_text and self.safe_stop_reason and fb.fault_text not in fault:
                fault = f"{fault}; drive: {fb.fault_text}"
            status = self._new_status(state, fb.statusword, fb.error_code, fault, stamp_ns)
            self._publish_status(serialize_for_bag(status.to_msg()))

    def _step_hook(self, stamp_ns: int, fb: DriveFeedback) -> None:
        hook = self.cycle_hook
        try:
            command = hook(MotorState(stamp_ns, fb.motor_angle, fb.motor_speed, fb.iq_actual))
        except Exception as exc:
            self.cycle_hook = None  # a broken controller is not stepped again
            self._safe_stop(f"cycle hook raised {type(exc).__name__}: {exc}", stop_now=False)
            return
        if command is None:
            return
        iq = float(command)
        self.hook_slot.put(stamp_ns, iq)
        if self._publish_command is not None:
            self._publish_command(self._command_cdr(stamp_ns, (iq,)))

