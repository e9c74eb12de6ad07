"""DriverCycle: everything one control period does, ROS-free (it publishes CDR bytes through
callables), so the benchmark and unit tests run it without a node.

N axes (DriveAxes, evrr_drivers.backends): one exchange() per period for every axis (one SYNC),
one motor state naming every axis, one drive status per axis (published when it changes). A
fault of any axis, a non-finite command for any axis, a lost command stream: one safe stop of
every axis. Commands come through channels, each with its slot, selector and watchdog:
- no cycle hook: the topic, one command naming every axis;
- a cycle hook (the composed controller): the hook drives the first axis; with more axes the
  topic drives the others (a command naming exactly those), which get zero current until
  commanded.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Sequence

from evrr_control.recording.recorder import serialize_for_bag
from evrr_msgs_py.drive import (
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
    joint_name,
)

from ..backends import DriveAxes, as_axes
from ..cia402 import _DISCONNECTED, _ENABLED, _FAULTED
from ..command_slot import _LATE_APPLIED, _NON_FINITE, _NONE, _ON_TIME, CommandSlot
from ..drive import Drive, DriveFeedback
from ..loop_stats import CommandStats
from ..watchdog import Watchdog
from .commands import AxesSelector, Channel, Channels, build_channels, parse_axes_command
from .config import DriverConfig

# Split out (one job per module), importable from here as before: the messages' CDR
# templates (cycle_messages) and the command sources (commands).
from .cycle_messages import (
    _STAMP_END,
    Publish,
    _command_cdr,
    _state_cdr,
    _truth_cdr,
    _truth_values,  # noqa: F401 (imported from here by tests)
    _values_of_sim_truth,
    raw_publish,
)

CycleHook = Callable[[MotorState], "float | None"]
Log = Callable[[str, str], None]  # (level 'info'|'warn'|'error', text)
# Statusword bits that may change every cycle (warning, target reached, internal limit):
# a change of only these does not republish DriveStatus.
_PER_CYCLE_STATUS_BITS = 0x0080 | 0x0400 | 0x0800
_STATUS_MASK = ~_PER_CYCLE_STATUS_BITS
# The enum members the cycle compares with every period (_ENABLED, _NONE, ...) are module
# globals of cia402 / command_slot: `DriveState.X` is slow on CPython 3.11.
CLAMP_WARN_PERIOD_NS = 1_000_000_000

__all__ = ["CLAMP_WARN_PERIOD_NS", "AxesSelector", "Channels", "CycleHook", "DriverCycle", "Log",
           "Publish", "build_channels", "parse_axes_command", "raw_publish"]


class _AxisWatch:
    """Per axis: what its last published DriveStatus was made of."""

    __slots__ = ("error_code", "fault_text", "state", "status", "statusword")

    def __init__(self) -> None:
        self.state: DriveState | None = None
        self.statusword = -1
        self.error_code = -1
        self.fault_text = ""
        self.status: DriveStatus | None = None


# ------------------------------------------------------------------------------ the cycle


class DriverCycle:
    """Everything one control period does; ROS-free (publishing CDR bytes through callables),
    so the benchmark and unit tests can run it without a node. Runs in the loop thread only; other
    threads talk to it through `slot` (commands) and `requests` (drive requests).

    drive: DriveAxes (config.axes names them), or a one-axis Drive (the axis config.axes[0])."""

    def __init__(
        self,
        drive: Drive | DriveAxes,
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
        self.drive = axes = as_axes(drive, config.axes[0])
        if tuple(axes.names) != tuple(config.axes):
            raise ValueError(f"drive axes {list(axes.names)} are not config.axes "
                             f"{list(config.axes)}")
        self.config = config
        self.axes = tuple(config.axes)
        self.joints = tuple(joint_name(a) for a in self.axes)
        n = self._n = len(self.axes)
        self._exchange = axes.exchange
        self.command_stats = CommandStats()
        self.slot = CommandSlot()
        self.hook_slot = CommandSlot()
        self.watchdog = Watchdog(config.watchdog_ns)
        self.topic_watchdog = Watchdog(config.watchdog_ns)  # the topic's, beside a hook
        self.requests: collections.deque[DriveRequestKind] = collections.deque()
        self._publish_state = publish_state
        self._publish_status = publish_status
        self._publish_truth = publish_truth
        self._publish_command = publish_command
        self._log = log or (lambda level, text: None)
        self._state_cdr = _state_cdr(self.joints)
        self._truth_cdr = _truth_cdr()
        self._command_cdr = _command_cdr(self.joints[0])
        # The bytes after the stamp up to the current are fixed (frame, name, empty arrays).
        a, b = self._command_cdr(0, (0.0,)), self._command_cdr(1, (1.0,))
        self._own_size = len(a)
        self._own_fixed = next(i for i in range(_STAMP_END, len(a)) if a[i] != b[i])
        self._own_head = a[_STAMP_END:self._own_fixed]
        # The truth as (stamp, the published values): the sim backend's own sim_truth_values
        # (no SimTruth per cycle), else from sim_truth().
        self._sim_truth_values = getattr(axes, "sim_truth_values", None) \
            or (lambda: _values_of_sim_truth(axes))
        # Stamps: the monotonic wake-up time shifted to the wall clock once (cheap, monotonic).
        self.epoch_offset_ns = (time.time_ns() - time.monotonic_ns()
                                if epoch_offset_ns is None else epoch_offset_ns)
        self._targets = [0.0] * n
        self._zeros = [0.0] * n
        self.cycle_hook = cycle_hook
        self._build_channels()
        self.safe_stop_active = False
        self.safe_stop_reason = ""
        self.safe_stops = 0
        self.rejected_commands = 0
        self.drive_state = DriveState.SWITCH_ON_DISABLED  # the first axis's
        self.axis_states = [DriveState.SWITCH_ON_DISABLED] * n
        self._enabled = 0  # axes OPERATION_ENABLED
        self._watch = [_AxisWatch() for _ in range(n)]
        self._watch0 = self._watch[0]
        self._stop_key: tuple[bool, str] | None = None  # (several axes)
        self._stop_active: bool | None = None  # (one axis)
        self._stop_reason = ""
        if n == 1:
            one = getattr(axes, "exchange_one", None)
            self._exchange_one = one or (lambda iq, exchange=axes.exchange: exchange((iq,))[0])
            self.step = self._step_one
        else:
            self.step = self._step_axes
        self.status: DriveStatus | None = None  # the first axis's last status
        self.status_changes = 0
        self.cycles = 0
        self.last_stamp_ns = 0
        # Lifecycle: commands and drive requests are taken only while active (set_commanding).
        self.commanding = commanding
        self._commanding_wanted = commanding
        self._pending_drive_stop = ""
        self._requested_stop = ""  # set by request_safe_stop, acted on by the next step
        self._last_clamp_warn_ns = -CLAMP_WARN_PERIOD_NS
        self._clamped_since_warn = 0

    # -- channels -----------------------------------------------------------------------------
    def _build_channels(self) -> None:
        """The command sources of the present hook setting (commands.build_channels)."""
        ch = self._command_sources = build_channels(
            self.config, self.axes, self.joints, self.cycle_hook is not None, self.slot,
            self.hook_slot, self.watchdog, self.topic_watchdog, self.command_stats)
        self._channels = ch.channels
        self.selector = ch.channels[0].selector
        self._topic_joints = ch.topic_joints
        self._own_command = ch.own_command

    def is_own_command(self, data: bytes) -> bool:
        """Whether CDR bytes read on the command topic are a command this cycle published for
        the cycle hook (its one-joint layout, whatever stamp and current): a raw reader skips
        them without deserializing."""
        if self._own_command is None:
            return False
        return len(data) == self._own_size and data[_STAMP_END:self._own_fixed] == self._own_head

    def closed_status(self, state: DriveState, statusword: int) -> DriveStatus | None:
        """The first axis's drive status after the drive was closed (closed_statuses)."""
        return self.closed_statuses([state], [statusword])[0]

    def closed_statuses(self, states: Sequence[DriveState], statuswords: Sequence[int]
                        ) -> list[DriveStatus | None]:
        """Each axis's drive status after the drive was closed (loop stopped), stamped one
        period after the last state (lockstep) or now; None for an axis whose last status
        says so already."""
        stamp_ns = (self.last_stamp_ns + self.config.period_ns if self.config.lockstep
                    else self.epoch_offset_ns + time.monotonic_ns())
        out: list[DriveStatus | None] = []
        for i, (state, statusword) in enumerate(zip(states, statuswords, strict=False)):
            last = self._watch[i].status
            if last is not None and last.state is state and last.statusword == statusword:
                out.append(None)
                continue
            out.append(self._new_status(i, state, statusword,
                                        last.error_code if last is not None else 0,
                                        self.safe_stop_reason, stamp_ns))
        return out

    @property
    def statuses(self) -> list[DriveStatus | None]:
        """Each axis's last drive status (None before its first)."""
        return [w.status for w in self._watch]

    def _new_status(self, i: int, state: DriveState, statusword: int, error_code: int,
                    fault: str, stamp_ns: int) -> DriveStatus:
        """Axis i's new last drive status (counted in status_changes)."""
        status = DriveStatus(
            state=state, statusword=statusword, error_code=error_code, fault=fault,
            backend=self.drive.backend_name, safe_stop=self.safe_stop_active, stamp_ns=stamp_ns,
            axis=self.axes[i])
        self._watch[i].status = status
        if i == 0:
            self.status = status
        self.status_changes += 1
        return status

    # -- inputs from other threads --------------------------------------------------------
    def submit_command(self, answers_stamp_ns: int, iq_command: float) -> bool:
        """From the subscription callback, one axis; False when ignored (a cycle hook is in
        charge, or there are several axes: submit_axes_command)."""
        if self.cycle_hook is not None or self._n != 1:
            return False
        self.slot.put(answers_stamp_ns, iq_command)
        return True

    def submit_axes_command(self, answers_stamp_ns: int, joints: Sequence[str],
                            efforts: Sequence[float]) -> str | None:
        """From the subscription callback: a command naming each topic-commanded axis's joint
        once (any order), or no names and one effort per such axis (axis order). '' when
        taken, the reason when refused, None when it is the in-process controller's own
        command (published by this cycle, heard back beside other axes: ignored)."""
        hook_joint = self.joints[0] if self.cycle_hook is not None else None
        values = parse_axes_command(self._command_sources, joints, efforts, hook_joint)
        if values is None or isinstance(values, str):
            return values
        topic = self._topic_joints
        if len(topic) == 1 and not self._channels[-1].vector:
            self.slot.put(answers_stamp_ns, float(values[0]))
        else:
            self.slot.put(answers_stamp_ns, tuple(float(v) for v in values))
        return ""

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
        stamps = self.selector._stamps, self.selector._stamps_held
        self.cycle_hook = hook
        self._build_channels()
        for ch in self._channels:
            ch.selector._stamps, ch.selector._stamps_held = list(stamps[0]), stamps[1]
            ch.selector.zero()

    # -- the period -------------------------------------------------------------------------
    # step() is _step_one with one axis (the drive's one-axis exchange, no lists: the knee's
    # cycle costs what it did before there were axes) and _step_axes with several.
    def step(self, deadline_ns: int, wake_ns: int) -> None:
        """One control period (each instance holds _step_one or _step_axes as `step`)."""
        (self._step_one if self._n == 1 else self._step_axes)(deadline_ns, wake_ns)

    def _begin(self) -> bool:
        """The start of every period: a pending quick stop, the lifecycle switch; whether
        commands are taken (the drive requests are handed over then)."""
        if self._pending_drive_stop:
            # Zero current went out last cycle; now the quick stop.
            self.drive.safe_stop(self._pending_drive_stop)
            self._pending_drive_stop = ""
        if self._commanding_wanted is not self.commanding:
            self._switch_commanding(self._commanding_wanted)
        if not self.commanding:
            return False
        while self.requests:
            self._apply_request(self.requests.popleft())
        return True

    def _step_one(self, deadline_ns: int, wake_ns: int) -> None:
        stamp_ns = wake_ns + self.epoch_offset_ns
        ch = self._channels[0]
        if self._pending_drive_stop or self._commanding_wanted is not self.commanding \
                or self.requests:
            commanding = self._begin()
        else:
            commanding = self.commanding
        if commanding:
            iq = self._command_one(ch, deadline_ns)
        else:
            ch.selector.take()  # dropped: not commanding
            iq = 0.0
        fb = self._exchange_one(iq)
        self.cycles += 1
        # The drive status of this cycle goes out before its state: a separate-process
        # controller then steps state n knowing status n (in lockstep the status publisher
        # waits for its acknowledgements), as the composed one reads it directly.
        self._observe_one(fb, stamp_ns)
        self._publish_state(self._state_cdr(stamp_ns, (fb.motor_angle, fb.motor_speed,
                                                       fb.iq_actual)))
        ch.selector.note_state(stamp_ns)
        self._end_cycle(stamp_ns, fb)

    def _step_axes(self, deadline_ns: int, wake_ns: int) -> None:
        stamp_ns = wake_ns + self.epoch_offset_ns
        if self._begin():
            targets = self._commands_for_this_cycle(deadline_ns)
        else:
            for ch in self._channels:
                ch.selector.take()  # dropped: not commanding
            targets = self._zeros
        fbs = self._exchange(targets)
        self.cycles += 1
        values = self._observe_drive(fbs, stamp_ns)  # the statuses before the state (_step_one)
        self._publish_state(self._state_cdr(stamp_ns, values))
        for ch in self._channels:
            ch.selector.note_state(stamp_ns)
        self._end_cycle(stamp_ns, fbs[0])

    def _end_cycle(self, stamp_ns: int, first: DriveFeedback) -> None:
        """What both cycle forms do after the state: the ground truth (simulated drives) and
        the in-process controller, stepped with the first axis."""
        self.last_stamp_ns = stamp_ns
        if self._publish_truth is not None:
            truth = self._sim_truth_values()
            if truth is not None:
                self._publish_truth(self._truth_cdr(stamp_ns, truth[1]))
        if self.cycle_hook is not None and self.commanding:
            self._step_hook(stamp_ns, first)

    def _switch_commanding(self, on: bool) -> None:
        self.commanding = on
        if on:
            for ch in self._channels:
                ch.selector.discard_pending()  # never apply a command sent while inactive
            return
        self.requests.clear()
        for ch in self._channels:
            ch.selector.zero()
            ch.watchdog.stand_down()
        self._pending_drive_stop = ""
        self.drive.request(DriveRequestKind.DISABLE)
        self._log("info", "not commanding (inactive): zero current from this cycle, drive "
                          "request 'disable'")

    def _command_one(self, ch: Channel, deadline_ns: int) -> float:
        """The one axis's current this period (0 in a safe stop)."""
        sel = ch.selector
        outcome = sel.take()
        if self._requested_stop:
            reason, self._requested_stop = self._requested_stop, ""
            self._safe_stop(reason, stop_now=False)
        if self.safe_stop_active:
            if outcome is not _NONE:
                self.command_stats.ignored_safe_stop += 1
            return 0.0
        wd = ch.watchdog
        if outcome is _ON_TIME or outcome is _LATE_APPLIED:
            if self.drive_state is _ENABLED:
                wd.feed(deadline_ns)
            if sel.last_clamped:
                self._note_clamp(deadline_ns)
        elif outcome is _NON_FINITE:
            if self.config.nan_policy == "safe_stop":
                self._safe_stop("non-finite current command (NaN/inf)", stop_now=False)
                return 0.0
            self.rejected_commands += 1
        elif outcome is _NONE and wd.running:
            self.command_stats.missing += 1
        if wd.check(deadline_ns):
            self._watchdog_stop(ch, deadline_ns)
            return 0.0
        return sel.iq_in_force

    def _watchdog_stop(self, ch: Channel, deadline_ns: int) -> None:
        wd = ch.watchdog
        silence_ms = (deadline_ns - wd.last_fresh_ns) / 1e6
        self._safe_stop(
            f"watchdog: no fresh current command for {silence_ms:.1f} ms "
            f"(watchdog_ms = {self.config.watchdog_ns / 1e6:g}){ch.label}",
            stop_now=False,
        )

    def _commands_for_this_cycle(self, deadline_ns: int) -> list[float]:
        """The current target of every axis this period (zeros in a safe stop)."""
        channels = self._channels
        outcomes = [ch.selector.take() for ch in channels]
        stats = self.command_stats
        if self._requested_stop:
            reason, self._requested_stop = self._requested_stop, ""
            self._safe_stop(reason, stop_now=False)
        if self.safe_stop_active:
            for outcome in outcomes:
                if outcome is not _NONE:
                    stats.ignored_safe_stop += 1
            return self._zeros
        all_enabled = self._enabled == self._n
        targets = self._targets
        for ch, outcome in zip(channels, outcomes, strict=True):
            sel = ch.selector
            wd = ch.watchdog
            if outcome is _ON_TIME or outcome is _LATE_APPLIED:
                if all_enabled:
                    wd.feed(deadline_ns)
                if sel.last_clamped:
                    self._note_clamp(deadline_ns)
            elif outcome is _NON_FINITE:
                if self.config.nan_policy == "safe_stop":
                    self._safe_stop("non-finite current command (NaN/inf)"
                                    + self._bad_axis_text(ch), stop_now=False)
                    return self._zeros
                self.rejected_commands += 1
            elif outcome is _NONE and wd.running:
                stats.missing += 1
            if wd.check(deadline_ns):
                self._watchdog_stop(ch, deadline_ns)
                return self._zeros
            if ch.vector:
                for i, v in zip(ch.axes, sel.iq_in_force, strict=True):
                    targets[i] = v
            else:
                targets[ch.axes[0]] = sel.iq_in_force
        return targets

    def _bad_axis_text(self, ch: Channel) -> str:
        if self._n == 1:
            return ""
        k = ch.selector.bad_axis if ch.vector else 0
        return f" for axis '{self.axes[ch.axes[k]]}'"

    def request_safe_stop(self, reason: str) -> None:
        """The watchdog's safe stop, taken by the next step: zero current from that step on,
        quick stop the one after. From the loop thread (a lost lockstep participant) or another
        thread (a single string store)."""
        self._requested_stop = reason

    def _note_clamp(self, now_ns: int) -> None:
        self._clamped_since_warn += 1
        if now_ns - self._last_clamp_warn_ns >= CLAMP_WARN_PERIOD_NS:
            limits = self.config.iq_limits
            limit = (f"iq_limit_a = {self.config.iq_limit_a:g} A"
                     if all(v == self.config.iq_limit_a for v in limits)
                     else "the axes' limits (" + ", ".join(
                         f"{a} {v:g} A" for a, v in zip(self.axes, limits, strict=True)) + ")")
            self._log(
                "warn",
                f"{self._clamped_since_warn} current command(s) beyond {limit} clamped (total "
                f"{self.command_stats.clamped})",
            )
            self._last_clamp_warn_ns = now_ns
            self._clamped_since_warn = 0

    def _safe_stop(self, reason: str, stop_now: bool) -> None:
        """Every axis: zero current from this cycle on; quick stop now (stop_now) or next
        cycle."""
        if self.safe_stop_active:
            return
        self.safe_stop_active = True
        self.safe_stop_reason = reason
        self.safe_stops += 1
        for ch in self._channels:
            ch.selector.zero()
            ch.watchdog.stand_down()
        if stop_now:
            self.drive.safe_stop(reason)
        else:
            self._pending_drive_stop = reason
        every = f" (every axis: {', '.join(self.axes)})" if self._n > 1 else ""
        self._log("error", f"safe stop: {reason}{every}")

    def _apply_request(self, kind: DriveRequestKind) -> None:
        for ch in self._channels:
            ch.selector.zero()
        if kind is DriveRequestKind.ENABLE or kind is DriveRequestKind.FAULT_RESET:
            if self.safe_stop_active:
                self._log("info", f"safe stop cleared by '{kind.value}' ({self.safe_stop_reason})")
            self.safe_stop_active = False
            self.safe_stop_reason = ""
            self._pending_drive_stop = ""
            for ch in self._channels:
                ch.watchdog.reset()
                # Never enable into a command sent before the request.
                ch.selector.discard_pending()
        else:
            for ch in self._channels:
                ch.watchdog.stand_down()
        self.drive.request(kind)
        self._log("info", f"drive request '{kind.value}'")

    def _observe_one(self, fb: DriveFeedback, stamp_ns: int) -> None:
        """_observe_drive for one axis, with no loop (it runs every period)."""
        if fb.state is not self.drive_state:
            self._state_changed(0, fb)
        w = self._watch0
        if fb.state is not w.state or fb.statusword & _STATUS_MASK != w.statusword \
                or fb.error_code != w.error_code or fb.fault_text != w.fault_text \
                or self.safe_stop_active is not self._stop_active \
                or self.safe_stop_reason != self._stop_reason:
            self._stop_active, self._stop_reason = self.safe_stop_active, self.safe_stop_reason
            self._publish_axis_status(0, fb, stamp_ns)

    def _publish_axis_status(self, i: int, fb: DriveFeedback, stamp_ns: int) -> None:
        w = self._watch[i]
        w.state, w.statusword = fb.state, fb.statusword & _STATUS_MASK
        w.error_code, w.fault_text = fb.error_code, fb.fault_text
        fault = self.safe_stop_reason or fb.fault_text
        if fb.fault_text and self.safe_stop_reason and fb.fault_text not in fault:
            fault = f"{fault}; drive: {fb.fault_text}"
        status = self._new_status(i, fb.state, fb.statusword, fb.error_code, fault, stamp_ns)
        self._publish_status(serialize_for_bag(status.to_msg()))

    def _observe_drive(self, fbs: Sequence[DriveFeedback], stamp_ns: int) -> list[float]:
        """Every axis's feedback: state changes (faults first: a safe stop marks every status
        of this period), the statuses that changed published; returns the motor state's values
        (angle, speed, Iq of each axis in turn). One pass when nothing changed."""
        values: list[float] = []
        changed = []
        for i, (fb, w) in enumerate(zip(fbs, self._watch, strict=True)):
            values += (fb.motor_angle, fb.motor_speed, fb.iq_actual)
            if fb.state is not w.state or fb.statusword & _STATUS_MASK != w.statusword \
                    or fb.error_code != w.error_code or fb.fault_text != w.fault_text:
                changed.append(i)
        states = self.axis_states
        for i in changed:
            if fbs[i].state is not states[i]:
                self._state_changed(i, fbs[i])
        stop_key = (self.safe_stop_active, self.safe_stop_reason)
        if stop_key != self._stop_key:
            self._stop_key = stop_key
            changed = range(len(fbs))  # the safe stop is in every axis's status
        for i in changed:
            self._publish_axis_status(i, fbs[i], stamp_ns)
        return values

    def _state_changed(self, i: int, fb: DriveFeedback) -> None:
        """Axis i's state changed this period: a fault (or a lost drive) safe-stops every axis;
        leaving OPERATION_ENABLED stands the command watchdogs down."""
        state, before = fb.state, self.axis_states[i]
        if not self.safe_stop_active and (state in _FAULTED or state is _DISCONNECTED):
            what = (f"drive fault 0x{fb.error_code:04X}: {fb.fault_text or 'no text'}"
                    if state is not _DISCONNECTED
                    else f"drive disconnected: {fb.fault_text or 'no feedback'}")
            self._safe_stop(what if self._n == 1 else f"axis '{self.axes[i]}': {what}",
                            stop_now=True)
        if state is _ENABLED:
            self._enabled += 1
        elif before is _ENABLED:
            self._enabled -= 1
        if state is not _ENABLED:
            for ch in self._channels:
                ch.watchdog.stand_down()
        self.axis_states[i] = state
        if i == 0:
            self.drive_state = state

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
