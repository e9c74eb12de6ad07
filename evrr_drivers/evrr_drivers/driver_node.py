"""driver_node: owns one drive backend and runs the 1 kHz loop (architecture: "The 1 kHz
pipeline").

Per cycle (loop thread, evrr_drivers.rt_loop): drive requests from the topic are handed to the
drive; the newest current command is judged (evrr_drivers.command_slot) and the watchdog
checked; ONE exchange() with the drive; MotorState published with the cycle's stamp; DriveStatus
published when it changes (latched); SimTruth published (sim backend); the in-process cycle hook,
if any, stepped.

Reactions (documented contract of the node):
- Start-up: the drive is opened disabled and stays disabled until an explicit `enable` on
  DRIVE_REQUEST; the command in force is zero and commands received before the enable request
  are discarded.
- Watchdog: once a command has been applied with the drive OPERATION_ENABLED, no fresh command
  for watchdog_ms (measured on the loop's deadlines) -> the cycle that notices sends zero
  current, the next one quick-stops (drive.safe_stop), logged, DriveStatus safe_stop=true with
  the reason in `fault`, and /diagnostics.
- NaN/inf command: command_nan_policy 'safe_stop' (default) -> the same safe stop (zero
  current in the cycle that takes it, quick stop the next); 'reject' -> dropped and counted,
  the previous command stays in force (the watchdog still runs).
- |Iq command| > iq_limit_a: clamped to +-iq_limit_a, counted (`clamped` in /diagnostics) and
  warned at most once a second.
- Drive fault (FAULT / FAULT_REACTION_ACTIVE): the same safe stop, the drive's error code and
  text on drive_status and /diagnostics.
- A safe stop holds (commands ignored and counted, zero current) until an explicit `enable` or
  `fault_reset` request. `disable` / `quick_stop` requests zero the command and stand the
  watchdog down.
- Bad configuration (unknown backend, node id out of 1..127, parameter out of range, a drive
  that does not come up): message naming the cause on stderr, exit 2, the drive closed
  (disabled), nothing left running.

Composition: DriverNode(cycle_hook=f) with f(MotorState) -> float | None steps a controller in
the loop thread after each published state; its command is applied at the next cycle (topic
commands are then ignored) and published on CURRENT_COMMAND for the recorder.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from evrr_control.platform_params import MODEL_PARAM_SPECS, build_platform, model_help_section
from evrr_control.recording.recorder import CdrTemplate, serialize_for_bag
from evrr_msgs_py.drive import (
    ContractError,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveState,
    DriveStatus,
    MotorState,
)
from evrr_msgs_py.lockstep import CLOCK_CHOICES, LockstepPermit
from evrr_msgs_py.node_help import ParamSection, help_requested, print_node_help, summary_of
from evrr_msgs_py.overrides import pre_node_value
from evrr_msgs_py.params import ParameterConfigError, ParamSpec, declare_parameters
from evrr_msgs_py.runtime import (
    EXIT_CONFIG_ERROR,
    EXIT_RUNTIME_ERROR,
    ConfigurationError,
    EvrrNode,
    run_node,
)
from evrr_msgs_py.sim import SimTruth
from evrr_msgs_py.stamps import time_from_ns
from rclpy.duration import Duration
from rclpy.parameter import Parameter

from evrr_msgs_py import qos, topics

from .canopen_backend.config import CANOPEN_PARAM_SPECS, LOCKSTEP_REPLY_KEY, MAX_CURRENT_KEY
from .cia402 import _ENABLED, _FAULTED
from .command_slot import (
    _LATE_APPLIED,
    _NON_FINITE,
    _NONE,
    _ON_TIME,
    MAX_AGE_LIMIT,
    CommandSelector,
    CommandSlot,
)
from .drive import BACKENDS, Drive, DriveConfigError, DriveError, DriveFeedback, make_drive
from .lockstep_clock import LockstepGate, LockstepLoop, LostParticipant
from .loop_stats import CommandStats, LoopStats
from .rt_loop import PeriodicLoop, RtSettings, RtSetupError, parse_affinity
from .watchdog import Watchdog, WatchdogState

NODE_NAME = "driver_node"
CycleHook = Callable[[MotorState], "float | None"]

RPM = 2.0 * math.pi / 60.0
NO_AFFINITY = [-1]  # ROS 2 parameters cannot carry a typed empty list
# Statusword bits that may change every cycle (warning, target reached, internal limit):
# a change of only these does not republish DriveStatus.
_PER_CYCLE_STATUS_BITS = 0x0080 | 0x0400 | 0x0800
# The enum members the cycle compares with every period (_ENABLED, _NONE, ...) are module
# globals of cia402 / command_slot: `DriveState.X` is slow on CPython 3.11.
CLAMP_WARN_PERIOD_NS = 1_000_000_000
# No torque possible: what close() must leave the drive in.
_DISABLED_STATES = (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.SWITCH_ON_DISABLED,
                    DriveState.READY_TO_SWITCH_ON, DriveState.FAULT)
CLOSE_ACK_TIMEOUT_S = 1.0  # the last drive status reaching its readers at shutdown
DIAGNOSTICS_PERIOD_S = 1.0
LOOP_DIAG_NAME = "evrr/driver_loop"
WATCHDOG_DIAG_NAME = "evrr/driver_watchdog"

# The motor model's peak current (config/platform_1dof.yaml): the highest current limit a
# driver may be given (the drive's own peak, 0x6073, is checked by the canopen backend).
MOTOR_PEAK_PARAM = "model.motor.iq_peak"


@dataclass(frozen=True)
class BoundedParamSpec(ParamSpec):
    """A parameter whose upper bound is another parameter's value (the table shows its name;
    DriverConfig.from_values checks it once both values are known)."""

    bound: str = ""

    def allowed_text(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        return f"[{lo}, {self.bound}]" + (f" {self.unit}" if self.unit else "")


DRIVER_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("backend", "sim", "drive backend", choices=BACKENDS),
    ParamSpec("control_rate_hz", 1000, "control loop rate (the plant and drive period)", "Hz",
              min=100, max=2000),
    ParamSpec("watchdog_ms", 5.0,
              "no fresh command for this long (stream started, drive enabled) -> safe stop", "ms",
              min=1.0, max=100.0),
    BoundedParamSpec("iq_limit_a", 92.0,
                     "current limit: commands beyond +-iq_limit_a are clamped (counted, "
                     "warned); at most the motor's peak current", "A",
                     min=0.1, bound=MOTOR_PEAK_PARAM),
    ParamSpec("command_nan_policy", "safe_stop",
              "NaN/inf command: safe_stop (zero current, quick stop) | reject (drop, count)",
              choices=("safe_stop", "reject")),
    ParamSpec("command_max_age_cycles", 1,
              "oldest state a command may answer and still be applied (1: only the previous "
              "cycle's state; older commands are counted late and dropped)", "cycles",
              min=1, max=MAX_AGE_LIMIT),
    ParamSpec("sched_priority", 50,
              "SCHED_FIFO priority of the loop thread (0: don't ask; warns if not permitted)",
              min=0, max=99),
    ParamSpec("executor_sched_priority", 40,
              "SCHED_FIFO priority of the process's other threads (executor, middleware), "
              "below sched_priority: a GIL holder preempted by other programs stalls the loop "
              "(0 or sched_priority 0: leave them alone)", min=0, max=98),
    ParamSpec("cpu_affinity", list(NO_AFFINITY),
              "CPUs the loop thread may run on ([-1]: no pinning; warns if not permitted)"),
    ParamSpec("lock_memory", True, "mlockall the process (warns if not permitted)"),
    ParamSpec("spin_us", 0,
              "wake this early and busy-wait to the deadline (trades CPU for wake-up jitter)",
              "us", min=0, max=200),
    ParamSpec("executor", "single", "rclpy executor serving subscriptions and timers",
              choices=("single", "events")),
    ParamSpec("clock", "realtime",
              "realtime: the 1 kHz loop on the machine's clock (hardware); lockstep: simulated "
              "backends only, the driver owns simulation time (/clock) and advances one period "
              "when every participant lets it (evrr_msgs_py.lockstep)", choices=CLOCK_CHOICES),
    ParamSpec("lockstep.participants", ["monitor"],
              "lockstep: nodes whose permits on /evrr/lockstep the clock waits for (a paused "
              "start until each has sent one); [''] = none"),
    ParamSpec("lockstep.command_source", "",
              "lockstep: the participant that answers every motor state with a current "
              "command (a separate-process controller); the clock waits for each answer. "
              "'' = none (composed: the controller is stepped inside the cycle)"),
    ParamSpec("lockstep.timeout_ms", 5000.0,
              "lockstep: a participant holding the clock and silent this long (its permits "
              "repeat every 0.25 s while it lives), or a command source's answer missing this "
              "long, in wall-clock time: lost, fault, safe stop, the clock goes on without it",
              "ms", min=1000.0, max=3_600_000.0),
    ParamSpec("lockstep.real_time_factor", 0.0,
              "lockstep: simulation time per wall-clock time at most (0: as fast as the "
              "participants allow)", min=0.0, max=1000.0),
]

# The simulated Elmo's settings (evrr_drivers.sim.SimElmoConfig), 'sim.' + field name.
# 0.0 for peak_current / overcurrent_trip / bus_voltage means "derive from the motor model".
_DERIVED_WHEN_ZERO = ("peak_current", "overcurrent_trip", "bus_voltage")
SIM_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("sim.q2_0", -2.27, "initial knee angle of the simulated platform", "rad",
              min=-math.pi, max=0.0),
    ParamSpec("sim.q2_dot_0", 0.0, "initial knee speed", "rad/s", min=-1e3, max=1e3),
    ParamSpec("sim.current_loop_tau", 3e-4, "current-loop time constant (first-order lag)", "s",
              min=1e-6, max=1e-2),
    ParamSpec("sim.rated_current", 30.0, "motor rated current 0x6075 (per-mille base)", "A",
              min=0.001, max=1000.0),
    ParamSpec("sim.encoder_bits", 18, "encoder resolution", "bit", min=8, max=30),
    ParamSpec("sim.peak_current", 0.0, "current-loop clamp (0: the motor's iq_peak)", "A",
              min=0.0, max=1000.0),
    ParamSpec("sim.overcurrent_trip", 0.0, "|Iq command| tripping 0x2310 (0: 1.25 x peak)", "A",
              min=0.0, max=1000.0),
    ParamSpec("sim.overspeed_limit", 6000.0 * RPM, "|omega_m| tripping 0x8400", "rad/s",
              min=1e-3, max=1e5),
    ParamSpec("sim.undervoltage_limit", 40.0, "bus voltage tripping 0x3220", "V",
              min=0.0, max=1e4),
    ParamSpec("sim.bus_voltage", 0.0, "DC bus voltage (0: the motor's)", "V", min=0.0, max=1e4),
    ParamSpec("sim.quick_stop_time", 0.01, "peak current to zero in quick stop", "s",
              min=1e-6, max=10.0),
    ParamSpec("sim.quick_stop_option_code", 2, "0x605A quick stop option code", min=0, max=8),
    ParamSpec("sim.encoder_offset", 0.0, "encoder reading at theta_m = 0", "rad",
              min=-1e6, max=1e6),
    ParamSpec("sim.velocity_source", "encoder",
              "velocity feedback: encoder (position differences) | plant", choices=("encoder", "plant")),
    ParamSpec("sim.sample_at_sync", True,
              "feedback latched at the period's start (the SYNC), before this period's command "
              "acts, as a real drive reports it (one period of loop delay); false: at its end "
              "(no delay)"),
]

# Read at start-up only, hence read-only: `ros2 param set` is refused instead of ignored.
DRIVER_PARAM_SPECS = [dataclasses.replace(p, read_only=True) for p in DRIVER_PARAM_SPECS]
SIM_PARAM_SPECS = [dataclasses.replace(p, read_only=True) for p in SIM_PARAM_SPECS]
NODE_PARAM_SPECS: list[ParamSpec] = (
    DRIVER_PARAM_SPECS + SIM_PARAM_SPECS + list(CANOPEN_PARAM_SPECS)
)
ALL_PARAM_SPECS: list[ParamSpec] = NODE_PARAM_SPECS + list(MODEL_PARAM_SPECS)
_SPEC_BY_NAME = {s.name: s for s in ALL_PARAM_SPECS}


# ------------------------------------------------------------------------------ configuration
@dataclass(frozen=True)
class DriverConfig:
    backend: str
    period_ns: int
    watchdog_ns: int
    iq_limit_a: float
    nan_policy: str
    max_age_cycles: int
    rt: RtSettings
    executor: str
    clock: str = "realtime"
    lockstep_participants: tuple[str, ...] = ()
    lockstep_command_source: str = ""
    lockstep_timeout_ns: int = 5_000_000_000
    lockstep_real_time_factor: float = 0.0

    @property
    def lockstep(self) -> bool:
        return self.clock == "lockstep"

    @property
    def period_s(self) -> float:
        return self.period_ns / 1e9

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> DriverConfig:
        rate = int(values["control_rate_hz"])
        period_ns = round(1e9 / rate)
        try:
            rt = RtSettings(
                period_ns=period_ns,
                sched_priority=int(values["sched_priority"]),
                cpu_affinity=parse_affinity(values["cpu_affinity"]),
                lock_memory=bool(values["lock_memory"]),
                spin_ns=int(values["spin_us"]) * 1000,
                executor_sched_priority=int(values["executor_sched_priority"]),
            )
        except RtSetupError as exc:
            raise ParameterConfigError(f"node '{NODE_NAME}': {exc}") from exc
        watchdog_ns = round(float(values["watchdog_ms"]) * 1e6)
        if watchdog_ns < period_ns:
            raise ParameterConfigError(
                f"node '{NODE_NAME}': watchdog_ms = {values['watchdog_ms']} is shorter than one "
                f"control period ({period_ns / 1e6:g} ms at control_rate_hz = {rate})"
            )
        iq_limit = float(values["iq_limit_a"])
        peak = float(values.get(MOTOR_PEAK_PARAM, _SPEC_BY_NAME[MOTOR_PEAK_PARAM].default))
        if iq_limit > peak:
            spec = _SPEC_BY_NAME["iq_limit_a"]
            raise ParameterConfigError(
                f"node '{NODE_NAME}': parameter 'iq_limit_a' = {iq_limit:g} A is outside "
                f"[{spec.min:g}, {peak:g}] A: at most the motor's peak current "
                f"'{MOTOR_PEAK_PARAM}' = {peak:g} A (config/platform_1dof.yaml)")
        clock = str(values["clock"])
        backend = str(values["backend"])
        if clock == "lockstep" and not _simulated(backend, values):
            raise ParameterConfigError(
                f"node '{NODE_NAME}': parameter 'clock' = 'lockstep' needs a simulated drive, "
                f"but backend '{backend}' without canopen.emulate drives real hardware "
                "(use clock: realtime, or canopen.emulate: true)")
        participants = tuple(str(p) for p in values["lockstep.participants"] if str(p))
        source = str(values["lockstep.command_source"])
        if len(set(participants)) != len(participants):
            raise ParameterConfigError(
                f"node '{NODE_NAME}': parameter 'lockstep.participants' names a node twice: "
                f"{list(participants)}")
        if source and source not in participants:
            raise ParameterConfigError(
                f"node '{NODE_NAME}': parameter 'lockstep.command_source' = {source!r} must be "
                f"one of lockstep.participants {list(participants)}")
        return cls(
            backend=backend,
            period_ns=period_ns,
            watchdog_ns=watchdog_ns,
            iq_limit_a=float(values["iq_limit_a"]),
            nan_policy=str(values["command_nan_policy"]),
            max_age_cycles=int(values["command_max_age_cycles"]),
            rt=rt,
            executor=str(values["executor"]),
            clock=clock,
            lockstep_participants=participants,
            lockstep_command_source=source,
            lockstep_timeout_ns=round(float(values["lockstep.timeout_ms"]) * 1e6),
            lockstep_real_time_factor=float(values["lockstep.real_time_factor"]),
        )


def _simulated(backend: str, values: Mapping[str, Any]) -> bool:
    """Whether the backend drives simulated hardware only (lockstep is allowed)."""
    return backend == "sim" or (backend == "canopen" and bool(values.get("canopen.emulate")))


def drive_config(backend: str, values: Mapping[str, Any], platform: Any, period_s: float,
                 lockstep_reply_timeout_s: float = 0.0) -> dict[str, Any]:
    """The mapping make_drive() gets: the backend's own keys, the control period, the model."""
    if backend == "sim":
        cfg: dict[str, Any] = {"control_period": period_s, "platform": platform}
        for spec in SIM_PARAM_SPECS:
            key = spec.name.removeprefix("sim.")
            value = values[spec.name]
            if key in _DERIVED_WHEN_ZERO and value == 0.0:
                continue  # None in SimElmoConfig: derived from the motor model
            cfg[key] = value
        return cfg
    # canopen: its own keys plus the control period and, for canopen.emulate, the emulated
    # drive's settings (the sim keys and the platform).
    cfg = drive_config("sim", values, platform, period_s)
    cfg.update({k: v for k, v in values.items() if k.startswith("canopen.")})
    cfg[MAX_CURRENT_KEY] = float(values["iq_limit_a"])  # the drive enforces it too (0x6073)
    if lockstep_reply_timeout_s > 0.0:
        # Lockstep: the emulated slave's answer is waited for, not timed (its thread may be
        # descheduled for longer than a period on a loaded host; nothing real waits meanwhile).
        cfg[LOCKSTEP_REPLY_KEY] = lockstep_reply_timeout_s
    return cfg


def executor_choice(argv: Sequence[str]) -> str:
    spec = _SPEC_BY_NAME["executor"]
    value = pre_node_value(argv, NODE_NAME, "executor", spec.default)
    spec.check_value(value, f"node '{NODE_NAME}'")
    return str(value)


# ------------------------------------------------------------------------------ message bytes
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
    ) -> None:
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
        while self.requests:
            self._apply_request(self.requests.popleft())
        iq = self._command_for_this_cycle(deadline_ns)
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
        if self.cycle_hook is not None:
            self._step_hook(stamp_ns, fb)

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


# ------------------------------------------------------------------------------ diagnostics
def _kv(key: str, value: Any) -> KeyValue:
    if isinstance(value, float):
        text = f"{value:.3f}"
    elif isinstance(value, bool):
        text = str(value).lower()
    else:
        text = str(value)
    return KeyValue(key=key, value=text)


def diagnostics_array(
    stamp_ns: int, stats: LoopStats, last_cycles: int, cycle: DriverCycle, node_name: str,
    prev_overruns: int,
) -> DiagnosticArray:
    """/diagnostics: loop timing and commands, the drive status, the watchdog."""
    s = stats.summary(last_cycles)
    c = cycle.command_stats
    loop = DiagnosticStatus(
        level=DiagnosticStatus.WARN if s.overruns > prev_overruns else DiagnosticStatus.OK,
        name=LOOP_DIAG_NAME, hardware_id=node_name,
        message=(f"{s.window_cycles} cycles, lateness p99 {s.lateness_p99_us:.0f} us, "
                 f"{s.overruns} overruns"),
        values=[
            _kv("period_target_us", stats.period_ns / 1e3),
            _kv("cycles_total", s.cycles_total), _kv("window_cycles", s.window_cycles),
            _kv("period_mean_us", s.period_mean_us), _kv("period_std_us", s.period_std_us),
            _kv("period_min_us", s.period_min_us), _kv("period_max_us", s.period_max_us),
            _kv("lateness_p50_us", s.lateness_p50_us), _kv("lateness_p99_us", s.lateness_p99_us),
            _kv("lateness_p999_us", s.lateness_p999_us), _kv("lateness_max_us", s.lateness_max_us),
            _kv("lateness_max_total_us", s.lateness_max_total_us),
            _kv("work_p50_us", s.work_p50_us), _kv("work_max_us", s.work_max_us),
            _kv("overruns", s.overruns), _kv("skipped_cycles", s.skipped_cycles),
            _kv("long_periods", s.long_periods),
            _kv("gc_collections", s.gc_collections), _kv("gc_pause_max_us", s.gc_pause_max_us),
            _kv("commands_on_time", c.on_time), _kv("commands_late", c.late),
            _kv("commands_late_applied", c.late_applied),
            _kv("commands_late_dropped", c.late_dropped), _kv("commands_missing", c.missing),
            _kv("commands_clamped", c.clamped), _kv("commands_non_finite", c.non_finite),
            _kv("commands_rejected", cycle.rejected_commands),
            _kv("commands_superseded", c.superseded),
            _kv("commands_ignored_safe_stop", c.ignored_safe_stop),
            _kv("command_source", "cycle_hook" if cycle.cycle_hook is not None else "topic"),
        ],
    )
    wd = cycle.watchdog
    watchdog = DiagnosticStatus(
        level=DiagnosticStatus.ERROR if wd.state is WatchdogState.TRIPPED
        else DiagnosticStatus.OK,
        name=WATCHDOG_DIAG_NAME, hardware_id=node_name,
        message=wd.state.value,
        values=[
            _kv("state", wd.state.value), _kv("timeout_ms", wd.timeout_ns / 1e6),
            _kv("trips", wd.trips), _kv("safe_stop", cycle.safe_stop_active),
            _kv("safe_stop_reason", cycle.safe_stop_reason), _kv("safe_stops", cycle.safe_stops),
        ],
    )
    statuses = [loop]
    if cycle.status is not None:
        statuses.append(cycle.status.to_msg())
    statuses.append(watchdog)
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = time_from_ns(stamp_ns)
    return msg


# ------------------------------------------------------------------------------ the node
def _normalise_affinity_override(node: EvrrNode) -> None:
    """`cpu_affinity: []` in a params file arrives untyped; read it as 'no pinning'."""
    overrides = node._parameter_overrides  # rclpy has no public getter (as evrr_msgs_py.params)
    p = overrides.get("cpu_affinity")
    if p is not None and p.type_ in (Parameter.Type.NOT_SET, Parameter.Type.BYTE_ARRAY) \
            and not p.value:
        overrides["cpu_affinity"] = Parameter("cpu_affinity", value=list(NO_AFFINITY))


class DriverNode(EvrrNode):
    """The driver node; construction either finishes with the loop running or raises with
    nothing left behind (drive closed, node destroyed)."""

    def __init__(self, cycle_hook: CycleHook | None = None,
                 bind_cycle: Callable[[DriverCycle], None] | None = None,
                 **node_kwargs: Any) -> None:
        """bind_cycle(cycle), when given, is called with the DriverCycle before its loop
        starts (the composed controller reads the drive status and hands its drive requests
        to the cycle directly)."""
        super().__init__(NODE_NAME, **node_kwargs)
        self.drive: Drive | None = None
        self.loop: PeriodicLoop | LockstepLoop | None = None
        self.cycle: DriverCycle | None = None
        self.gate: LockstepGate | None = None
        try:
            self._start(cycle_hook, bind_cycle)
        except BaseException:
            self._teardown()
            self.destroy_node()
            raise

    def _start(self, cycle_hook: CycleHook | None,
               bind_cycle: Callable[[DriverCycle], None] | None) -> None:
        _normalise_affinity_override(self)
        values = declare_parameters(self, ALL_PARAM_SPECS)
        self.values = values
        config = DriverConfig.from_values(values)
        self.config = config
        platform = build_platform(values)
        try:
            drive = make_drive(config.backend, drive_config(
                config.backend, values, platform, config.period_s,
                config.lockstep_timeout_ns / 1e9 if config.lockstep else 0.0))
            self.drive = drive
            drive.open()
            # The canopen backend reads its units (0x6075) from the drive in open().
            if config.iq_limit_a > drive.units.max_current_a:
                raise DriveConfigError(
                    "iq_limit_a", config.iq_limit_a,
                    f"<= {drive.units.max_current_a:g} A (32767 per-mille of the rated current)")
        except DriveConfigError as exc:
            raise ConfigurationError(f"node '{NODE_NAME}' ({config.backend} backend): {exc}"
                                     ) from exc
        except DriveError as exc:
            raise ConfigurationError(
                f"node '{NODE_NAME}': the {config.backend} drive did not come up: {exc}"
            ) from exc

        lockstep = config.lockstep
        self._pub_state = self.create_publisher(
            topics.MOTOR_STATE.msg_type, topics.MOTOR_STATE.name,
            topics.stream_qos(topics.MOTOR_STATE, lockstep))
        # Lockstep: a writer history of one sample makes Fast DDS piggyback a heartbeat on
        # every status, so its acknowledgements come within a round trip (with the contract's
        # 10 they wait for the periodic heartbeat, 3 s). Every status is acknowledged before
        # the next, so none is overwritten unsent.
        self._pub_status = self.create_publisher(
            topics.DRIVE_STATUS.msg_type, topics.DRIVE_STATUS.name,
            qos.ACKED_LATCHED if config.lockstep else topics.DRIVE_STATUS.qos)
        self._pub_command = self.create_publisher(
            topics.CURRENT_COMMAND.msg_type, topics.CURRENT_COMMAND.name,
            topics.stream_qos(topics.CURRENT_COMMAND, lockstep))
        self._pub_truth = None
        if drive.sim_truth() is not None:
            self._pub_truth = self.create_publisher(
                topics.SIM_TRUTH.msg_type, topics.SIM_TRUTH.name,
                topics.stream_qos(topics.SIM_TRUTH, lockstep))
        self._pub_diag = self.create_publisher(
            topics.DIAGNOSTICS.msg_type, topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.qos)

        logger = self.get_logger()
        self.cycle = DriverCycle(
            drive, config,
            publish_state=raw_publish(self._pub_state),
            publish_status=self._publish_status_acked if config.lockstep
            else self._pub_status.publish,
            publish_truth=raw_publish(self._pub_truth) if self._pub_truth is not None else None,
            publish_command=raw_publish(self._pub_command),
            log=self._log,
            cycle_hook=cycle_hook,
            epoch_offset_ns=0 if config.lockstep else None,  # lockstep: stamps are sim time
        )
        if bind_cycle is not None:
            bind_cycle(self.cycle)
        self._malformed = 0
        self._other_driver_seen = False
        # Subscriptions in this order: the executor serves ready ones in creation order, so a
        # drive request sent before a command (or before a permit) is handled before it.
        self.create_subscription(
            topics.DRIVE_REQUEST.msg_type, topics.DRIVE_REQUEST.name, self._on_request,
            topics.DRIVE_REQUEST.qos)
        if config.lockstep:
            self.gate = LockstepGate(config.lockstep_participants,
                                     config.lockstep_command_source, config.lockstep_timeout_ns)
            self._pub_clock = self.create_publisher(
                topics.CLOCK.msg_type, topics.CLOCK.name, topics.CLOCK.qos)
            self._clock_msg = topics.CLOCK.msg_type()
            self._own_clock_source = self._take_own_clock()
            self.create_subscription(topics.LOCKSTEP.msg_type, topics.LOCKSTEP.name,
                                     self._on_permit, topics.LOCKSTEP.qos)
        if cycle_hook is None:
            # With a hook the commands come from it (and we would only hear our own).
            self.create_subscription(
                topics.CURRENT_COMMAND.msg_type, topics.CURRENT_COMMAND.name, self._on_command,
                qos.COMMAND_INTAKE)
        self.stats = LoopStats(config.period_ns)
        self._diag_cycles = 0
        self._diag_overruns = 0
        # On simulation time in lockstep (use_sim_time): a second of the simulated run.
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)

        if config.lockstep:
            self.loop = LockstepLoop(
                self.cycle.step, config.period_ns, self.gate, self._publish_clock,
                self._on_lockstep_lost, self.stats, config.lockstep_real_time_factor,
                name="evrr_driver_lockstep", on_error=self._on_loop_error,
                on_waiting=self._log_paused)
            self.loop.start()
            logger.info(
                f"lockstep clock: {1e9 / config.period_ns:g} Hz of simulation time, backend "
                f"{config.backend}, participants {list(config.lockstep_participants)}, "
                f"command source {config.lockstep_command_source or 'none'}, real-time factor "
                f"{config.lockstep_real_time_factor or 'unlimited'}, timeout "
                f"{config.lockstep_timeout_ns / 1e6:g} ms; clock paused until every "
                f"participant has sent a permit; drive disabled until an 'enable' request")
            return
        self.loop = PeriodicLoop(self.cycle.step, config.rt, self.stats,
                                 name="evrr_driver_loop", on_error=self._on_loop_error)
        report = self.loop.start()
        if self.loop.error is not None:
            raise ConfigurationError(f"node '{NODE_NAME}': loop set-up failed: {self.loop.error}")
        for warning in report.warnings:
            logger.warning(warning)
        logger.info(
            f"loop running: {1e9 / config.period_ns:g} Hz, backend {config.backend}, "
            f"SCHED_FIFO {config.rt.sched_priority if report.sched_fifo else 'off'} "
            f"(other threads: {report.others_fifo} at {config.rt.executor_sched_priority}), "
            f"affinity {list(report.affinity) or 'none'}, memory locked "
            f"{str(report.memory_locked).lower()}, watchdog {config.watchdog_ns / 1e6:g} ms, "
            f"iq_limit {config.iq_limit_a:g} A; drive disabled until an 'enable' request"
        )

    # -- lockstep ---------------------------------------------------------------------------
    def _take_own_clock(self):
        """The driver is the clock: its node's ROS clock (use_sim_time) is set from the loop
        directly instead of through a subscription to its own /clock, a 1 kHz callback that
        would contend with the loop for the GIL. Returns the clock callback to call per cycle
        (rclpy's TimeSource, the same code the subscription runs), or None without sim time."""
        source = self._time_source  # rclpy has no public handle on the node's TimeSource
        if not source.ros_time_is_active:
            return None
        if source._clock_sub is not None:
            self.destroy_subscription(source._clock_sub)
            source._clock_sub = None
        return source.clock_callback

    def _publish_clock(self, t_ns: int) -> None:
        stamp = self._clock_msg.clock
        stamp.sec, stamp.nanosec = divmod(t_ns, 1_000_000_000)
        self._pub_clock.publish(self._clock_msg)
        if self._own_clock_source is not None:
            self._own_clock_source(self._clock_msg)

    def _publish_status_acked(self, msg: Any) -> None:
        """Lockstep: the status reaches every reader before the state that follows it."""
        self._pub_status.publish(msg)
        limit = Duration(nanoseconds=self.config.lockstep_timeout_ns)
        if not self._pub_status.wait_for_all_acked(limit):
            self.get_logger().warning("lockstep: drive status not acknowledged by every "
                                      "reader within lockstep.timeout_ms")

    def _on_permit(self, msg: Any) -> None:
        try:
            permit = LockstepPermit.from_msg(msg)
        except ContractError as exc:
            self.get_logger().warning(f"malformed lockstep permit ignored: {exc}")
            return
        if not self.gate.permit(permit.participant, permit.until_ns) \
                and self.gate.unknown_permits == 1:
            self.get_logger().warning(
                f"lockstep permit from '{permit.participant}', not one of "
                f"lockstep.participants {self.gate.participants}: ignored")

    def _on_lockstep_lost(self, lost: LostParticipant) -> None:
        """Loop thread: a participant stopped answering; the drive goes to a safe stop."""
        self.cycle.request_safe_stop(lost.reason)

    def _log_paused(self, missing: list[str]) -> None:
        self.get_logger().info(f"lockstep clock paused at t = 0: waiting for a permit on "
                               f"{topics.LOCKSTEP.name} from {missing}")

    def _log(self, level: str, text: str) -> None:
        # rclpy keys its loggers on the call site and refuses one site with two severities.
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warn":
            logger.warning(text)
        else:
            logger.info(text)

    # -- executor-thread callbacks ----------------------------------------------------------
    def _on_command(self, msg: Any) -> None:
        try:
            cmd = CurrentCommand.from_msg(msg)
        except ContractError as exc:
            self._malformed += 1
            self.get_logger().warning(f"malformed current command ignored: {exc}",
                                      throttle_duration_sec=1.0)
            return
        self.cycle.submit_command(cmd.answers_stamp_ns, cmd.iq_command)
        if self.gate is not None:
            self.gate.answered(cmd.answers_stamp_ns)

    def _on_request(self, msg: Any) -> None:
        try:
            request = DriveRequest.from_msg(msg)
        except ContractError as exc:
            self.get_logger().warning(str(exc))
            return
        self.cycle.submit_request(request.kind)

    def _check_single_driver(self) -> None:
        """A second /evrr/motor_state publisher on this domain is a second pipeline (or a
        replay) whose controller's commands this driver would take: stop, say so."""
        if self._other_driver_seen:
            return
        writers = self.count_publishers(topics.MOTOR_STATE.name)
        if writers > 1:
            self._other_driver_seen = True
            reason = (f"another publisher of {topics.MOTOR_STATE.name} on ROS domain "
                      f"{self.context.get_domain_id()} ({writers} in all): a second pipeline or a "
                      "replay, whose commands could reach this drive; run each pipeline on "
                      "its own domain (evrr_jump does by default)")
            self.get_logger().error(f"safe stop: {reason}")
            self.cycle.request_safe_stop(reason)

    def _publish_diagnostics(self) -> None:
        self._check_single_driver()
        cycles = self.stats.cycles
        stamp_ns = (self.cycle.last_stamp_ns if self.config.lockstep
                    else self.cycle.epoch_offset_ns + time.monotonic_ns())
        msg = diagnostics_array(
            stamp_ns, self.stats,
            cycles - self._diag_cycles, self.cycle, self.get_fully_qualified_name(),
            self._diag_overruns,
        )
        msg.status[0].values.append(_kv("commands_malformed", self._malformed))
        msg.status[0].values.append(_kv("clock", self.config.clock))
        if self.gate is not None:
            msg.status[0].values += [
                _kv("sim_time_s", self.cycle.last_stamp_ns / 1e9),
                _kv("lockstep_waiting_for", ",".join(self.gate.missing())),
                _kv("lockstep_lost", ",".join(p.participant for p in self.gate.lost)),
            ]
        self._diag_cycles = cycles
        self._diag_overruns = self.stats.overruns
        self._pub_diag.publish(msg)

    def _on_loop_error(self, exc: BaseException) -> None:
        """Loop thread: the cycle raised (drive/bus failure). Stop the drive, end the process."""
        self.get_logger().error(f"control loop stopped: {type(exc).__name__}: {exc}")
        try:
            if self.drive is not None:
                self.drive.safe_stop(f"control loop failed: {exc}")
        except Exception as stop_exc:  # the bus may be gone; close() still tries
            self.get_logger().error(f"safe stop after loop failure failed: {stop_exc}")
        self.request_exit(EXIT_RUNTIME_ERROR)

    # -- shutdown ---------------------------------------------------------------------------
    def _teardown(self) -> None:
        if self.loop is not None:
            self.loop.stop()
            self.loop = None
        if self.drive is not None:
            drive, self.drive = self.drive, None
            try:
                drive.close()
            finally:
                self._report_closed(drive)

    def _report_closed(self, drive: Drive) -> None:
        """The state close() left the drive in: logged, and published as the last drive
        status (acknowledged, bounded) so the recording ends with it."""
        state = getattr(drive, "state", None)
        if not isinstance(state, DriveState) or self.cycle is None:
            return
        disabled = state in _DISABLED_STATES
        (self.get_logger().info if disabled else self.get_logger().error)(
            f"shutdown: zero current, drive {state.value}"
            + ("" if disabled else " (NOT disabled: check the drive)"))
        status = self.cycle.closed_status(state, int(getattr(drive, "statusword", 0)))
        if status is None:
            return
        try:
            self._pub_status.publish(serialize_for_bag(status.to_msg()))
            self._pub_status.wait_for_all_acked(Duration(seconds=CLOSE_ACK_TIMEOUT_S))
        except Exception as exc:  # rclpy already shutting down: the log line stands
            self.get_logger().warning(f"final drive status not published: {exc}")

    def close(self) -> None:
        self._teardown()


def run_with_executor(runner: Callable[[list[str], str], int],
                      argv: Sequence[str] | None = None) -> int:
    """Resolve the 'executor' parameter before any node exists, then run."""
    args = list(sys.argv if argv is None else argv)
    try:
        executor = executor_choice(args)
    except ParameterConfigError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return EXIT_CONFIG_ERROR
    return runner(args, executor)


def driver_help_section() -> ParamSection:
    return ParamSection("parameters of driver_node (config/driver.yaml; the README's "
                        "\"driver_node\" table)", NODE_PARAM_SPECS)


HELP_SUMMARY = (
    f"{summary_of(__doc__)}\n\nPublishes /evrr/motor_state every cycle, /evrr/drive_status, "
    "/diagnostics and (simulated drives) /evrr/sim_truth; takes /evrr/current_command and "
    "/evrr/drive_request. The drive starts disabled: only an explicit 'enable' on "
    "/evrr/drive_request powers it; watchdog, NaN and fault reactions: README \"Safety "
    "behaviour (driver_node)\".")
HELP_EXAMPLE = ("{prog} --ros-args --params-file config/platform_1dof.yaml --params-file "
                "config/driver.yaml{more} -p driver_node:watchdog_ms:=10")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    if help_requested(args):  # before anything touches ROS: --help never starts the loop
        return print_node_help(NODE_NAME, HELP_SUMMARY,
                               [driver_help_section(), model_help_section()],
                               example=HELP_EXAMPLE.format(prog=NODE_NAME, more=""))
    return run_with_executor(lambda args, ex: run_node(DriverNode, args, executor=ex), args)


if __name__ == "__main__":
    raise SystemExit(main())
