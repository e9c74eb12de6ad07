"""driver_node's parameters (the README's driver_node table), DriverConfig (validated
values) and the mapping each backend is built from."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from evrr_control.platform_params import MODEL_PARAM_SPECS
from evrr_msgs_py.lockstep import CLOCK_CHOICES
from evrr_msgs_py.params import ParameterConfigError, ParamSpec

from ..backends import AXES_KEY, NAME_KEY
from ..canopen_backend.config import (
    CANOPEN_PARAM_SPECS,
    LOCKSTEP_REPLY_KEY,
    MAX_CURRENT_KEY,
    NODE_ID_KEY,
    NODE_ID_RANGE,
    NODE_IDS_PARAM,
)
from ..command_slot import (
    MAX_AGE_LIMIT,
)
from ..drive import BACKENDS
from ..ethercat_backend.config import ETHERCAT_PARAM_SPECS
from ..rt_loop import RtSettings, RtSetupError, parse_affinity

NODE_NAME = "driver_node"
RPM = 2.0 * math.pi / 60.0
NO_AFFINITY = [-1]  # ROS 2 parameters cannot carry a typed empty list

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


@dataclass(frozen=True)
class PerAxisSpec(BoundedParamSpec):
    """A list with one value per axis (in `axes` order) for a scalar parameter: an element
    UNSET (0) takes the scalar's value, and the default [0] is the scalar for every axis.
    Elements are checked against [min, max] (or [min, bound]) by DriverConfig.from_values."""

    scalar: str = ""

    def allowed_text(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = self.bound or ("inf" if self.max is None else f"{self.max:g}")
        unit = f" {self.unit}" if self.unit else ""
        return f"one per axis in [{lo}, {hi}]{unit}, 0 = {self.scalar}"


@dataclass(frozen=True)
class NamesSpec(ParamSpec):
    """A list of names whose rule the table states (DriverConfig.from_values checks it)."""

    rule: str = ""

    def allowed_text(self) -> str:
        return self.rule


PER_AXIS_UNSET = 0.0
AXES_PARAM = "axes"
AXIS_IQ_LIMIT_PARAM = "axes.iq_limit_a"
AXIS_Q2_0_PARAM = "axes.sim.q2_0"
# An axis name makes the joint '<axis>_motor' and the status 'evrr/<axis>_drive'.
AXIS_NAME = re.compile(r"[a-z][a-z0-9_]*\Z")

AUTOSTART_PARAM = "autostart"
# Backends that drive only simulated hardware (lockstep allowed), with the sim.* settings.
SIMULATED_BACKENDS = ("sim", "mujoco")
# Bus backends and the parameter that puts the emulated Elmo behind them (lockstep allowed).
EMULATE_PARAMS = {"canopen": "canopen.emulate", "ethercat": "ethercat.emulate"}
AUTOSTART_CHOICES = ("unconfigured", "inactive", "active")

DRIVER_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec(AUTOSTART_PARAM, "active",
              "lifecycle state the node takes by itself at start (a spawner's job): "
              "unconfigured (a lifecycle manager configures it), inactive (configured: loop "
              "running, commands refused), active (commands taken; a configure failure then "
              "exits 2)", choices=AUTOSTART_CHOICES),
    ParamSpec("backend", "sim", "drive backend", choices=BACKENDS),
    NamesSpec(AXES_PARAM, ["knee"],
              "the backend's axes (drives on one bus, one SYNC per period), in bus and message "
              "order: joint '<axis>_motor' on motor_state / current_command, drive status "
              "'evrr/<axis>_drive'; the composed controller drives the first (keep 'knee' "
              "first), the others only by current_command",
              rule="at least one name, each [a-z][a-z0-9_]* and once"),
    PerAxisSpec(AXIS_IQ_LIMIT_PARAM, [PER_AXIS_UNSET],
                "current limit of each axis, in axes order (clamp, and 0x6073 on canopen); "
                "0 = iq_limit_a; [0.0] = iq_limit_a for every axis", "A",
                min=0.1, bound=MOTOR_PEAK_PARAM, scalar="iq_limit_a"),
    PerAxisSpec(AXIS_Q2_0_PARAM, [PER_AXIS_UNSET],
                "sim (and emulated canopen): initial knee angle of each axis's plant, in axes "
                "order; 0 = sim.q2_0; [0.0] = sim.q2_0 for every axis", "rad",
                min=-math.pi, max=0.0, scalar="sim.q2_0"),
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
    ParamSpec("executor", "events",
              "rclpy executor serving subscriptions, services and timers (events: rclpy's "
              "EventsExecutor, a third of the single executor's CPU per message)",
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

# Read at configure: `ros2 param set` is taken while unconfigured and refused once the drive
# is open (DriverNode._refuse_while_configured), never silently ignored.
NODE_PARAM_SPECS: list[ParamSpec] = (
    DRIVER_PARAM_SPECS + SIM_PARAM_SPECS + list(CANOPEN_PARAM_SPECS)
    + list(ETHERCAT_PARAM_SPECS)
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
    axes: tuple[str, ...] = ("knee",)
    # Per axis, resolved (a per-axis 0 replaced by the scalar): empty = the scalar for all.
    axis_iq_limits: tuple[float, ...] = ()
    axis_q2_0: tuple[float, ...] = ()
    node_ids: tuple[int, ...] = (1,)  # canopen

    @property
    def lockstep(self) -> bool:
        return self.clock == "lockstep"

    @property
    def iq_limits(self) -> tuple[float, ...]:
        """The current limit of each axis [A]."""
        return self.axis_iq_limits or (self.iq_limit_a,) * len(self.axes)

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
        axes = _axis_names(values.get(AXES_PARAM, ["knee"]))
        iq_limits = _per_axis(values, AXIS_IQ_LIMIT_PARAM, axes, iq_limit, hi=peak)
        q2_0s = _per_axis(values, AXIS_Q2_0_PARAM, axes, float(values["sim.q2_0"]))
        node_ids = _node_ids(values, axes) if str(values["backend"]) == "canopen" else (1,)
        clock = str(values["clock"])
        backend = str(values["backend"])
        if clock == "lockstep" and not _simulated(backend, values):
            emulate = EMULATE_PARAMS.get(backend, "canopen.emulate")
            raise ParameterConfigError(
                f"node '{NODE_NAME}': parameter 'clock' = 'lockstep' needs a simulated drive, "
                f"but backend '{backend}' without {emulate} drives real hardware "
                f"(use clock: realtime, or {emulate}: true)")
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
            axes=axes,
            axis_iq_limits=iq_limits,
            axis_q2_0=q2_0s,
            node_ids=node_ids,
        )


def _refuse(text: str) -> ParameterConfigError:
    return ParameterConfigError(f"node '{NODE_NAME}': {text}")


def _axis_names(raw: Any) -> tuple[str, ...]:
    names = tuple(str(a) for a in raw) if isinstance(raw, list | tuple) else ()
    if names in ((), ("",)):  # [''] is how an empty list reaches a node (rclpy)
        raise _refuse(f"parameter '{AXES_PARAM}' names no axis ({list(names)}): at least one "
                      "(the default is ['knee'])")
    for name in names:
        if not AXIS_NAME.match(name):
            raise _refuse(f"parameter '{AXES_PARAM}': {name!r} is not an axis name "
                          "([a-z][a-z0-9_]*: it makes the joint '<axis>_motor' and the drive "
                          "status 'evrr/<axis>_drive')")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise _refuse(f"parameter '{AXES_PARAM}' names an axis twice ({', '.join(twice)}): "
                      f"{list(names)}")
    return names


def _per_axis(values: Mapping[str, Any], name: str, axes: tuple[str, ...], scalar: float,
              hi: float | None = None) -> tuple[float, ...]:
    """A PerAxisSpec list resolved to one value per axis; () when it is the default [0]."""
    spec = _SPEC_BY_NAME[name]
    raw = [float(v) for v in values.get(name, spec.default)]
    if raw == [PER_AXIS_UNSET]:
        return ()
    if len(raw) != len(axes):
        raise _refuse(f"parameter '{name}' has {len(raw)} value(s) for {len(axes)} axes "
                      f"{list(axes)}: one per axis, or [0.0] for '{spec.scalar}' on every axis")
    lo = spec.min
    top = spec.max if hi is None else hi
    out = []
    for axis, v in zip(axes, raw, strict=True):
        if v == PER_AXIS_UNSET:
            out.append(scalar)
            continue
        if not math.isfinite(v) or (lo is not None and v < lo) or (top is not None and v > top):
            bound = f"'{spec.bound}' = {top:g}" if spec.bound else f"{top:g}"
            raise _refuse(f"parameter '{name}': axis '{axis}' = {v:g} {spec.unit} is outside "
                          f"[{lo:g}, {bound}] {spec.unit} (0 = {spec.scalar})")
        out.append(v)
    resolved = tuple(out)
    return () if resolved == (scalar,) * len(axes) else resolved


def _node_ids(values: Mapping[str, Any], axes: tuple[str, ...]) -> tuple[int, ...]:
    raw = values.get(NODE_IDS_PARAM, [1])
    ids = tuple(int(v) for v in raw) if isinstance(raw, list | tuple) else ()
    if len(ids) != len(axes):
        raise _refuse(f"parameter '{NODE_IDS_PARAM}' = {list(ids)} has {len(ids)} node id(s) for "
                      f"{len(axes)} axes {list(axes)}: one per axis, in axes order")
    lo, hi = NODE_ID_RANGE
    for axis, nid in zip(axes, ids, strict=True):
        if not lo <= nid <= hi:
            raise _refuse(f"parameter '{NODE_IDS_PARAM}': axis '{axis}' node id {nid} is outside "
                          f"[{lo}, {hi}]")
    twice = sorted({n for n in ids if ids.count(n) > 1})
    if twice:
        raise _refuse(f"parameter '{NODE_IDS_PARAM}' gives node id {twice[0]} to more than one "
                      f"axis: {list(ids)} for {list(axes)} (one node id per drive)")
    return ids


def _simulated(backend: str, values: Mapping[str, Any]) -> bool:
    """Whether the backend drives simulated hardware only (lockstep is allowed)."""
    emulate = EMULATE_PARAMS.get(backend)
    return backend in SIMULATED_BACKENDS or (emulate is not None
                                             and bool(values.get(emulate)))


def drive_config(backend: str, values: Mapping[str, Any], platform: Any, period_s: float,
                 lockstep_reply_timeout_s: float = 0.0) -> dict[str, Any]:
    """The mapping make_drive() gets: the backend's own keys, the control period, the model."""
    if backend in SIMULATED_BACKENDS:  # the simulated Elmo's settings, whatever its physics
        cfg: dict[str, Any] = {"control_period": period_s, "platform": platform}
        for spec in SIM_PARAM_SPECS:
            key = spec.name.removeprefix("sim.")
            value = values[spec.name]
            if key in _DERIVED_WHEN_ZERO and value == 0.0:
                continue  # None in SimElmoConfig: derived from the motor model
            cfg[key] = value
        return cfg
    # canopen / ethercat: its own keys plus the control period and, for <bus>.emulate, the
    # emulated drive's settings (the sim keys and the platform).
    cfg = drive_config("sim", values, platform, period_s)
    if backend == "ethercat":
        cfg.update({k: v for k, v in values.items() if k.startswith("ethercat.")})
        cfg[MAX_CURRENT_KEY] = float(values["iq_limit_a"])  # written to 0x6073, read back
        cfg["loop_sched_priority"] = int(values["sched_priority"])  # for the configure timing
        if lockstep_reply_timeout_s > 0.0:  # the emulated slaves' frame is waited for
            cfg[LOCKSTEP_REPLY_KEY] = lockstep_reply_timeout_s
        return cfg
    # canopen: one drive: the first axis's node id.
    cfg.update({k: v for k, v in values.items()
                if k.startswith("canopen.") and k != NODE_IDS_PARAM})
    cfg[NODE_ID_KEY] = int(values.get(NODE_IDS_PARAM, [1])[0])
    cfg[MAX_CURRENT_KEY] = float(values["iq_limit_a"])  # the drive enforces it too (0x6073)
    if lockstep_reply_timeout_s > 0.0:
        # Lockstep: the emulated slave's answer is waited for, not timed (its thread may be
        # descheduled for longer than a period on a loaded host; nothing real waits meanwhile).
        cfg[LOCKSTEP_REPLY_KEY] = lockstep_reply_timeout_s
    return cfg


def axes_config(values: Mapping[str, Any], platform: Any, config: DriverConfig,
                lockstep_reply_timeout_s: float = 0.0) -> dict[str, Any]:
    """The mapping make_axes() gets: drive_config()'s (shared by every axis) and one entry per
    axis with its own values (evrr_drivers.backends: {'name', 'q2_0', on canopen
    'canopen.node_id', and on canopen and ethercat 'max_current_a'}; on ethercat axis i is
    slave i in line order)."""
    backend = config.backend
    cfg = drive_config(backend, values, platform, config.period_s, lockstep_reply_timeout_s)
    q2_0s = config.axis_q2_0 or (float(values["sim.q2_0"]),) * len(config.axes)
    axes = []
    for i, name in enumerate(config.axes):
        axis: dict[str, Any] = {NAME_KEY: name, "q2_0": q2_0s[i]}
        if backend == "canopen":
            axis[NODE_ID_KEY] = config.node_ids[i]
        if backend in EMULATE_PARAMS:  # each drive enforces its own limit (0x6073)
            axis[MAX_CURRENT_KEY] = config.iq_limits[i]
        axes.append(axis)
    cfg[AXES_KEY] = axes
    return cfg


