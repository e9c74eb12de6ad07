"""driver_node's /diagnostics: loop timing, commands, each axis's drive status, the watchdog."""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from evrr_msgs_py.stamps import time_from_ns

from ..loop_stats import LoopStats
from ..watchdog import WatchdogState
from .cycle import DriverCycle

DIAGNOSTICS_PERIOD_S = 1.0
LOOP_DIAG_NAME = "evrr/driver_loop"
WATCHDOG_DIAG_NAME = "evrr/driver_watchdog"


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
    several = len(cycle.axes) > 1
    if several:  # (one axis: the values as they always were)
        loop.values.append(_kv("axes", ",".join(cycle.axes)))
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
    if several and cycle.cycle_hook is not None:  # the topic's stream beside the hook's
        topic = cycle.topic_watchdog
        watchdog.values += [_kv("topic_state", topic.state.value), _kv("topic_trips", topic.trips)]
        if topic.state is WatchdogState.TRIPPED:
            watchdog.level = DiagnosticStatus.ERROR
    statuses = [loop]
    statuses += [s.to_msg() for s in cycle.statuses if s is not None]  # one per axis
    statuses.append(watchdog)
    bus = getattr(cycle.drive, "bus_diagnostics", None)
    if bus is not None:  # a fieldbus master's own counters (ethercat: frames, working counter)
        name, ok, message, values = bus()
        statuses.append(DiagnosticStatus(
            level=DiagnosticStatus.OK if ok else DiagnosticStatus.ERROR, name=name,
            hardware_id=node_name, message=message,
            values=[_kv(k, v) for k, v in values.items()]))
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = time_from_ns(stamp_ns)
    return msg

