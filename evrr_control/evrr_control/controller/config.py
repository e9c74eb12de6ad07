"""The jump controller's parameters: one declarative table (CONTROLLER_PARAM_SPECS), the typed
JumpConfig built from it, and the cross-field checks the table alone cannot express.

Every check runs before the node creates a publisher, so a bad configuration never enables
the drive. Errors are ParameterConfigError naming the parameter(s) and the allowed range.
SI units: rad, rad/s, A, N m, s (stale_state_ms is the one millisecond parameter).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from evrr_msgs_py.params import ParameterConfigError, ParamSpec

if TYPE_CHECKING:
    from ..platform_params import Platform

NODE_NAME = "jump_controller"
PI = math.pi
RPM = 2.0 * math.pi / 60.0

# name, default, unit, min, max, description. The order is the README's order.
_ROWS: tuple[tuple[str, Any, str, float | None, float | None, str], ...] = (
    # --- start
    ("auto_start", False, "", None, None,
     "position at the first motor state and fire the burst auto_start_delay after READY"),
    ("auto_start_delay", 1.0, "s", 0.0, 60.0, "time held in READY before an automatic start"),
    # --- angles
    ("q2_0", -2.27, "rad", -PI, 0.0, "initial jump angle (130 deg flexion)"),
    ("q2_takeoff_detect", -0.65, "rad", -PI, 0.0,
     "take-off detection angle: the burst ends on the first sample with q2 >= this"),
    ("q2_flight", -1.0, "rad", -PI, 0.0, "flight set angle"),
    ("q2_landing", -1.0, "rad", -PI, 0.0, "landing set angle (held through touchdown)"),
    ("q2_limit_min", -2.9, "rad", -PI, 0.0, "joint range: fault below (deep flexion)"),
    ("q2_limit_max", -0.02, "rad", -PI, 0.0, "joint range: fault above (straight leg)"),
    # --- current and speed limits
    ("iq_limit_a", 92.0, "A", 0.0, 1000.0,
     "the drive's current limit: every command is clipped to +-iq_limit_a"),
    ("iq_peak", 92.0, "A", 0.0, 1000.0, "burst current, open loop"),
    ("positioning_iq_max", 92.0, "A", 0.0, 1000.0,
     "current clip while positioning, READY and DONE"),
    ("motor_speed_limit", 4300.0 * RPM, "rad/s", 0.0, 2000.0, "fault above this |motor speed|"),
    ("k_min", 0.5, "", 1e-6, 100.0,
     "floor of the reduction ratio k(q2) in omega_J = omega_m/k and Iq = tau_J/(k K_T)"),
    # --- gains (joint space)
    ("positioning_kp", 600.0, "N m/rad", 0.0, 1e5, "positioning and READY stiffness"),
    ("positioning_kd", 40.0, "N m s/rad", 0.0, 1e4, "positioning and READY damping"),
    ("flight_kp", 150.0, "N m/rad", 0.0, 1e5, "flight stiffness"),
    ("flight_kd", 6.0, "N m s/rad", 0.0, 1e4, "flight damping"),
    ("landing_kp", 400.0, "N m/rad", 0.0, 1e5, "landing and DONE stiffness"),
    ("landing_kd", 30.0, "N m s/rad", 0.0, 1e4, "landing and DONE damping"),
    ("gravity_compensation", 1.0, "", 0.0, 2.0,
     "gain on the static load torque M g J(q2) fed forward in stance (0 = off)"),
    # --- positioning
    ("positioning_speed", 0.5, "rad/s", 1e-3, 10.0, "set-point ramp rate towards q2_0"),
    ("settle_angle_tol", 0.02, "rad", 1e-6, 1.0, "settled: |q2 - q2_0| below this"),
    ("settle_speed_tol", 0.1, "rad/s", 1e-6, 10.0, "settled: |omega_J| below this"),
    ("settle_time", 0.3, "s", 0.0, 10.0, "settled: both criteria held this long"),
    ("positioning_timeout", 15.0, "s", 0.01, 600.0, "fault if not settled (from 'position')"),
    ("enable_timeout", 2.0, "s", 0.001, 60.0, "fault if the drive is not OPERATION_ENABLED"),
    # --- burst, flight
    ("burst_timeout", 0.5, "s", 0.001, 5.0, "fault if the take-off angle is not reached"),
    ("flight_arrive_tol", 0.05, "rad", 1e-6, 1.0,
     "flight -> landing once |q2 - q2_flight| is below this ..."),
    ("flight_arrive_speed", 1.0, "rad/s", 1e-6, 100.0, "... and |omega_J| below this"),
    ("flight_timeout", 0.5, "s", 0.001, 10.0, "flight -> landing at the latest after this"),
    # --- landing
    ("touchdown_angle_error", 0.08, "rad", 1e-6, 1.0,
     "touchdown: the knee is pushed into flexion by more than this below q2_landing ..."),
    ("touchdown_speed", 2.0, "rad/s", 1e-6, 100.0,
     "... or flexes faster than this (omega_J < -touchdown_speed)"),
    ("landing_settle_tol", 0.05, "rad", 1e-6, 1.0, "landed: |q2 - q2_landing| below this"),
    ("landing_settle_time", 0.3, "s", 0.0, 10.0,
     "landed: tolerance and settle_speed_tol held this long"),
    ("landing_timeout", 3.0, "s", 0.01, 60.0, "fault if not landed and settled after this"),
    # --- watchdog
    # 50 ms: the driver's own 5 ms command watchdog guards the current; this one guards the
    # state stream and must tolerate a CPython loop stall on a loaded host without faulting.
    ("stale_state_ms", 50.0, "ms", 0.1, 10000.0,
     "fault when no motor state came for this long (or two stamps are further apart)"),
)

CONTROLLER_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec(name, default, description, unit=unit, min=lo, max=hi)
    for name, default, unit, lo, hi, description in _ROWS
]
EXECUTOR_PARAM = "executor"  # declared only when the controller runs as its own process
AXIS_PARAM = "axis"
# The node's process rather than the jump (no JumpConfig field; evrr_msgs_py.sched says why).
PROCESS_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("executor_sched_priority", 40,
              "SCHED_FIFO priority of the controller process's threads when it runs on its own "
              "(below the driver loop's 50): a preempted GIL holder delays every answer; 0: "
              "leave them alone. Composed into the driver, the driver's setting applies",
              min=0, max=98),
    # EventsExecutor: lower overhead than the SingleThreadedExecutor (a test node's round trip
    # state -> command, median 0.6-1.0 ms vs 1.0-1.1 ms on this machine; p99 ~5 ms for both).
    # One driver serves N axes and publishes one /evrr/drive_status per axis: the controller
    # keeps its own axis's (a fault of another axis reaches it as the safe stop the driver
    # then makes of every axis). Default: evrr_msgs_py.drive.DEFAULT_AXIS.
    ParamSpec(AXIS_PARAM, "knee",
              "the driver axis this controller jumps: it reacts only to the /evrr/drive_status "
              "whose axis is this one (the driver's 'axes' name it); composed into the "
              "driver it must be the driver's first axis (the one its cycle steps it with)"),
    # The choices are evrr_msgs_py.runtime.EXECUTORS, spelled out: this module stays rclpy-free.
    ParamSpec(EXECUTOR_PARAM, "events",
              "rclpy executor of the controller process (events: rclpy's EventsExecutor, the "
              "lowest state -> command latency). Composed into the driver (jump_pipeline) the "
              "controller does not declare it: the driver's executor runs the process",
              choices=("single", "multi", "events")),
]
_SPEC_BY_NAME = {s.name: s for s in CONTROLLER_PARAM_SPECS}
# The dataclass defaults are the table's: one source.
_DEFAULTS = {s.name: s.default for s in CONTROLLER_PARAM_SPECS}


@dataclass(frozen=True, slots=True)
class JumpConfig:
    """The controller's parameters, SI. Field names and defaults are the table's."""

    auto_start: bool = _DEFAULTS["auto_start"]
    auto_start_delay: float = _DEFAULTS["auto_start_delay"]
    q2_0: float = _DEFAULTS["q2_0"]
    q2_takeoff_detect: float = _DEFAULTS["q2_takeoff_detect"]
    q2_flight: float = _DEFAULTS["q2_flight"]
    q2_landing: float = _DEFAULTS["q2_landing"]
    q2_limit_min: float = _DEFAULTS["q2_limit_min"]
    q2_limit_max: float = _DEFAULTS["q2_limit_max"]
    iq_limit_a: float = _DEFAULTS["iq_limit_a"]
    iq_peak: float = _DEFAULTS["iq_peak"]
    positioning_iq_max: float = _DEFAULTS["positioning_iq_max"]
    motor_speed_limit: float = _DEFAULTS["motor_speed_limit"]
    k_min: float = _DEFAULTS["k_min"]
    positioning_kp: float = _DEFAULTS["positioning_kp"]
    positioning_kd: float = _DEFAULTS["positioning_kd"]
    flight_kp: float = _DEFAULTS["flight_kp"]
    flight_kd: float = _DEFAULTS["flight_kd"]
    landing_kp: float = _DEFAULTS["landing_kp"]
    landing_kd: float = _DEFAULTS["landing_kd"]
    gravity_compensation: float = _DEFAULTS["gravity_compensation"]
    positioning_speed: float = _DEFAULTS["positioning_speed"]
    settle_angle_tol: float = _DEFAULTS["settle_angle_tol"]
    settle_speed_tol: float = _DEFAULTS["settle_speed_tol"]
    settle_time: float = _DEFAULTS["settle_time"]
    positioning_timeout: float = _DEFAULTS["positioning_timeout"]
    enable_timeout: float = _DEFAULTS["enable_timeout"]
    burst_timeout: float = _DEFAULTS["burst_timeout"]
    flight_arrive_tol: float = _DEFAULTS["flight_arrive_tol"]
    flight_arrive_speed: float = _DEFAULTS["flight_arrive_speed"]
    flight_timeout: float = _DEFAULTS["flight_timeout"]
    touchdown_angle_error: float = _DEFAULTS["touchdown_angle_error"]
    touchdown_speed: float = _DEFAULTS["touchdown_speed"]
    landing_settle_tol: float = _DEFAULTS["landing_settle_tol"]
    landing_settle_time: float = _DEFAULTS["landing_settle_time"]
    landing_timeout: float = _DEFAULTS["landing_timeout"]
    stale_state_ms: float = _DEFAULTS["stale_state_ms"]

    @classmethod
    def from_values(cls, values: Mapping[str, Any], where: str = NODE_NAME) -> JumpConfig:
        """Build from parameter values (declared ones or a params-file section).

        Keys not in the table are ignored here (the 'model.*' keys travel in the same
        mapping); missing -> default. Only types are checked here (all wrong ones reported
        at once); ranges and cross-field rules are validate_config's.
        """
        kwargs: dict[str, Any] = {}
        problems: list[str] = []
        for f in dataclasses.fields(cls):
            if f.name not in values:
                continue
            spec, value = _SPEC_BY_NAME[f.name], values[f.name]
            default = spec.default
            if isinstance(default, float) and isinstance(value, int) and \
                    not isinstance(value, bool):
                value = float(value)
            if type(value) is not type(default):
                problems.append(f"parameter '{f.name}' must be {spec.type_name}, "
                                f"got {type(value).__name__} {value!r}")
                continue
            kwargs[f.name] = value
        if problems:
            raise ParameterConfigError(f"{where}: " + "; ".join(problems))
        return cls(**kwargs)

    def as_values(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @property
    def stale_state_s(self) -> float:
        return self.stale_state_ms * 1e-3


def validate_config(cfg: JumpConfig, platform: Platform | None = None,
                    where: str = NODE_NAME) -> None:
    """Cross-field checks (and, given the platform, checks against the knee model).

    Raises one ParameterConfigError listing every problem, each naming its parameter(s).
    """
    problems: list[str] = []

    # Each field against its own table row (a JumpConfig may be built directly in code).
    for f in dataclasses.fields(cfg):
        try:
            _SPEC_BY_NAME[f.name].check_value(getattr(cfg, f.name), where)
        except ParameterConfigError as exc:
            problems.append(str(exc).removeprefix(f"{where}: "))

    def need(ok: bool, text: str) -> None:
        if not ok:
            problems.append(text)

    lo, hi = cfg.q2_limit_min, cfg.q2_limit_max
    need(lo > -PI, f"'q2_limit_min' ({lo:g} rad) must be above -pi (the folded, singular leg)")
    need(lo < hi, f"'q2_limit_min' ({lo:g}) must be below 'q2_limit_max' ({hi:g}) rad")
    need(cfg.q2_takeoff_detect > cfg.q2_0,
         f"'q2_takeoff_detect' ({cfg.q2_takeoff_detect:g} rad) must be after (greater than) the "
         f"initial angle 'q2_0' ({cfg.q2_0:g} rad): the burst extends the knee")
    for name in ("q2_0", "q2_takeoff_detect", "q2_flight", "q2_landing"):
        v = getattr(cfg, name)
        need(lo < v < hi, f"'{name}' ({v:g} rad) must lie inside the joint range "
                          f"('q2_limit_min', 'q2_limit_max') = ({lo:g}, {hi:g}) rad")
    for name in ("iq_peak", "positioning_iq_max"):
        v = getattr(cfg, name)
        need(v <= cfg.iq_limit_a,
             f"'{name}' ({v:g} A) must not exceed the drive's current limit "
             f"'iq_limit_a' ({cfg.iq_limit_a:g} A)")
    need(cfg.iq_peak > 0.0, f"'iq_peak' ({cfg.iq_peak:g} A) must be > 0 A")
    need(cfg.positioning_iq_max > 0.0,
         f"'positioning_iq_max' ({cfg.positioning_iq_max:g} A) must be > 0 A")
    need(cfg.motor_speed_limit > 0.0,
         f"'motor_speed_limit' ({cfg.motor_speed_limit:g} rad/s) must be > 0 rad/s")
    for name in ("positioning_kp", "positioning_kd", "flight_kp", "flight_kd",
                 "landing_kp", "landing_kd", "gravity_compensation"):
        v = getattr(cfg, name)
        need(v >= 0.0, f"gain '{name}' ({v:g}) must be >= 0")
    need(cfg.positioning_kp > 0.0, "'positioning_kp' must be > 0: positioning needs stiffness")

    if platform is not None:
        _check_against_platform(cfg, platform, need)

    if len(problems) == 1:  # on one line: a reader of only the first line gets the reason
        raise ParameterConfigError(f"{where}: invalid jump controller parameter: {problems[0]}")
    if problems:
        raise ParameterConfigError(
            f"{where}: invalid jump controller parameters ({len(problems)} problems):\n  - "
            + "\n  - ".join(problems)
        )


def _check_against_platform(cfg: JumpConfig, platform: Platform, need) -> None:
    stop_lo, stop_hi = platform.plant_params.q2_min, platform.plant_params.q2_max
    for name in ("q2_0", "q2_takeoff_detect", "q2_flight", "q2_landing"):
        v = getattr(cfg, name)
        need(stop_lo < v < stop_hi,
             f"'{name}' ({v:g} rad) must lie between the joint hard stops "
             f"'model.plant.q2_min' .. 'model.plant.q2_max' = ({stop_lo:g}, {stop_hi:g}) rad")
    # Static load current at the initial angle: positioning must be able to hold it, the burst
    # must exceed it (otherwise the knee cannot even start extending).
    k0 = float(platform.transmission.ratio(cfg.q2_0))
    if k0 <= 0.0:
        need(False, f"'q2_0' ({cfg.q2_0:g} rad): the transmission's ratio k(q2_0) = {k0:g} "
                    "is not positive there")
        return
    tau_hold = platform.total_mass * platform.plant_params.g * float(
        platform.leg.com_jacobian(cfg.q2_0))
    iq_hold = tau_hold / (k0 * platform.kt)
    need(cfg.positioning_iq_max > iq_hold,
         f"'positioning_iq_max' ({cfg.positioning_iq_max:g} A) cannot hold the load at 'q2_0' "
         f"({cfg.q2_0:g} rad), which needs {iq_hold:.1f} A")
    need(cfg.iq_peak > iq_hold,
         f"'iq_peak' ({cfg.iq_peak:g} A) is below the {iq_hold:.1f} A needed just to hold the "
         f"load at 'q2_0' ({cfg.q2_0:g} rad): no jump")


def load_config(values: Mapping[str, Any], platform: Platform | None = None,
                where: str = NODE_NAME) -> JumpConfig:
    """Parameter values -> validated JumpConfig (ParameterConfigError on any problem)."""
    cfg = JumpConfig.from_values(values, where)
    validate_config(cfg, platform, where)
    return cfg


__all__ = [
    "CONTROLLER_PARAM_SPECS",
    "NODE_NAME",
    "PROCESS_PARAM_SPECS",
    "JumpConfig",
    "load_config",
    "validate_config",
]
