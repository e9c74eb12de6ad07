"""Driver loop benchmark: the 1 kHz driver cycle on the sim backend vs a bare loop, same run.

python -m tests.benchmarks.bench_driver_loop [--seconds 30] [--out results/bench_driver_loop.json]
    [--chunk-s 2] [--sched-priority 50] [--executor-sched-priority 40] [--no-lock-memory]
    [--no-subscriber] [--domain 36]

Both variants run evrr_drivers.rt_loop.PeriodicLoop with the same settings (absolute
deadlines, SCHED_FIFO if permitted, locked memory, timer slack, gc kept out of the cycle,
switch interval 0.5 ms) in a process that also spins an rclpy executor, as driver_node does:
- bare: the same absolute-deadline sleep with no work, this machine's limit;
- driver: the full DriverCycle each period: the simulated Elmo drive (CiA 402, current loop,
  plant) enabled and commanded by an in-process cycle hook (1 A), MotorState / SimTruth /
  CurrentCommand published with real rclpy publishers (a subscriber process on MOTOR_STATE by
  default, so messages really leave the process), drive status, watchdog.
The two alternate in chunks of --chunk-s seconds (--seconds each in total), so both see the
same machine load (this machine is shared: absolute numbers are noisy, the ratios are the
point). Reported per variant: lateness p50/p99/p99.9/max, period mean/std/min/max, overruns,
skipped cycles, work per cycle, CPU of the loop thread and of the process.
Targets (issue 4): driver p99 lateness within 100 us of the bare loop's p99; driver overruns
at most 2x the bare loop's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.benchmarks.cli_types import domain_id, positive_float, sched_priority  # noqa: E402
from tests.benchmarks.spun_node import SpunNode  # noqa: E402

TARGET_P99_DELTA_US = 100.0
TARGET_OVERRUN_RATIO = 2.0
DEFAULT_DOMAIN = 36

SUBSCRIBER = """
import sys, rclpy
from evrr_msgs_py import topics
rclpy.init()
node = rclpy.create_node("bench_driver_loop_subscriber")
count = [0]
node.create_subscription(topics.MOTOR_STATE.msg_type, topics.MOTOR_STATE.name,
                         lambda m: count.__setitem__(0, count[0] + 1), topics.MOTOR_STATE.qos)
print("ready", flush=True)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


def _percentiles_us(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return {"p50": float(p50) / 1e3, "p99": float(p99) / 1e3, "p999": float(p999) / 1e3,
            "max": float(a.max()) / 1e3}


class Variant:
    """Samples of one variant, merged over its chunks."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.lateness: list[np.ndarray] = []
        self.period: list[np.ndarray] = []
        self.work: list[np.ndarray] = []
        self.overruns = 0
        self.skipped = 0
        self.gc_collections = 0
        self.gc_pause_max_ns = 0
        self.thread_cpu_ns = 0
        self.process_cpu_s = 0.0
        self.wall_ns = 0
        self.warnings: set[str] = set()
        self.sched_fifo = False
        self.memory_locked = False

    def add(self, loop, process_cpu_s: float) -> None:
        stats = loop.stats
        lateness, period, work = stats.window()
        self.lateness.append(lateness)
        self.period.append(period[1:])  # the first has no predecessor in this chunk
        self.work.append(work)
        self.overruns += stats.overruns
        self.skipped += stats.skipped_cycles
        self.gc_collections += stats.gc_collections
        self.gc_pause_max_ns = max(self.gc_pause_max_ns, stats.gc_pause_max_ns)
        self.thread_cpu_ns += loop.thread_cpu_ns
        self.process_cpu_s += process_cpu_s
        self.wall_ns += loop.wall_ns
        self.warnings.update(loop.report.warnings)
        self.sched_fifo = loop.report.sched_fifo
        self.memory_locked = loop.report.memory_locked

    def result(self) -> dict:
        lateness = np.concatenate(self.lateness)
        period = np.concatenate(self.period)
        work = np.concatenate(self.work)
        wall_s = self.wall_ns / 1e9
        return {
            "cycles": int(lateness.size),
            "wall_s": wall_s,
            "lateness_us": _percentiles_us(lateness),
            "period_us": {"mean": float(period.mean()) / 1e3, "std": float(period.std()) / 1e3,
                          "min": float(period.min()) / 1e3, "max": float(period.max()) / 1e3},
            "work_us": _percentiles_us(work),
            "overruns": self.overruns,
            "skipped_cycles": self.skipped,
            "gc_collections": self.gc_collections,
            "gc_pause_max_us": self.gc_pause_max_ns / 1e3,
            "loop_thread_cpu_percent": 100.0 * self.thread_cpu_ns / self.wall_ns,
            "process_cpu_percent": 100.0 * self.process_cpu_s / wall_s,
            "sched_fifo": self.sched_fifo,
            "memory_locked": self.memory_locked,
            "warnings": sorted(self.warnings),
        }


def _driver_cycle(node, period_ns: int):
    """A DriverCycle on an enabled sim drive, commanded by an in-process hook, publishing on
    real rclpy publishers (the composed form, without a controller's own cost)."""
    from evrr_control.platform_params import build_platform
    from evrr_drivers.drive import make_drive
    from evrr_drivers.driver.config import ALL_PARAM_SPECS, DriverConfig, drive_config
    from evrr_drivers.driver.cycle import DriverCycle, raw_publish
    from evrr_msgs_py.drive import DriveRequestKind

    from evrr_msgs_py import topics

    values = {s.name: s.default for s in ALL_PARAM_SPECS}
    values["control_rate_hz"] = round(1e9 / period_ns)
    config = DriverConfig.from_values(values)
    drive = make_drive("sim", drive_config("sim", values, build_platform(values),
                                           config.period_s))
    drive.open()

    def pub(spec):
        return node.create_publisher(spec.msg_type, spec.name, spec.qos)

    # The streams as driver_node publishes them (raw_publish), the rare status via publish().
    cycle = DriverCycle(
        drive, config, publish_state=raw_publish(pub(topics.MOTOR_STATE)),
        publish_status=pub(topics.DRIVE_STATUS).publish,
        publish_truth=raw_publish(pub(topics.SIM_TRUTH)),
        publish_command=raw_publish(pub(topics.CURRENT_COMMAND)), cycle_hook=lambda state: 1.0,
    )
    cycle.submit_request(DriveRequestKind.ENABLE)
    return cycle, drive


def run(args: argparse.Namespace) -> dict:
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from evrr_drivers.loop_stats import LoopStats
    from evrr_drivers.rt_loop import PeriodicLoop, RtSettings

    period_ns = 1_000_000
    settings = RtSettings(period_ns=period_ns, sched_priority=args.sched_priority,
                          lock_memory=args.lock_memory,
                          executor_sched_priority=args.executor_sched_priority)
    subscriber = None
    if args.subscriber:
        subscriber = subprocess.Popen([sys.executable, "-c", SUBSCRIBER],
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                      text=True)
        subscriber.stdout.readline()  # "ready"
    ros = SpunNode("bench_driver_loop")
    node = ros.node
    cycle, drive = _driver_cycle(node, period_ns)
    if subscriber is not None:  # let the subscriber match before measuring
        deadline = time.monotonic() + 10.0
        while node.count_subscribers("/evrr/motor_state") == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
    variants = {"bare": Variant("bare"), "driver": Variant("driver")}
    steps = {"bare": lambda deadline, wake: None, "driver": cycle.step}
    chunk_cycles = max(100, round(args.chunk_s * 1e9 / period_ns))
    total_cycles = round(args.seconds * 1e9 / period_ns)
    load_before = os.getloadavg()
    t0 = time.monotonic()
    try:
        done = 0
        while done < total_cycles:
            n = min(chunk_cycles, total_cycles - done)
            for name in ("bare", "driver"):
                loop = PeriodicLoop(steps[name], settings, LoopStats(period_ns, n + 8),
                                    name=f"bench_{name}", max_cycles=n)
                cpu0 = time.process_time()
                loop.start()
                loop.join()
                if loop.error is not None:
                    raise RuntimeError(f"{name} loop failed: {loop.error!r}") from loop.error
                variants[name].add(loop, time.process_time() - cpu0)
            done += n
            print(f"  {done / 1000:.0f}/{total_cycles / 1000:.0f} s", file=sys.stderr, flush=True)
    finally:
        ros.stop_spinning()
        drive.close()
        ros.close()
        if subscriber is not None:
            subscriber.terminate()
            subscriber.wait(timeout=10.0)
    bare, driver = variants["bare"].result(), variants["driver"].result()
    p99_delta = driver["lateness_us"]["p99"] - bare["lateness_us"]["p99"]
    overrun_limit = TARGET_OVERRUN_RATIO * bare["overruns"]
    return {
        "benchmark": "bench_driver_loop",
        "description": "driver cycle (sim backend, rclpy publishers) vs bare absolute-deadline "
                       "loop at 1 kHz, alternating chunks in one run",
        "seconds_per_variant": args.seconds,
        "chunk_s": args.chunk_s,
        "settings": {"period_us": period_ns / 1e3, "sched_priority": args.sched_priority,
                     "executor_sched_priority": args.executor_sched_priority,
                     "lock_memory": args.lock_memory, "subscriber_process": args.subscriber,
                     "switch_interval_s": settings.switch_interval_s},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "loadavg_before": load_before,
                    "loadavg_after": os.getloadavg(), "wall_s": time.monotonic() - t0},
        "bare": bare,
        "driver": driver,
        "comparison": {
            "p99_lateness_delta_us": p99_delta,
            "p99_lateness_ratio": driver["lateness_us"]["p99"] / max(bare["lateness_us"]["p99"],
                                                                     1e-9),
            "overrun_ratio": driver["overruns"] / bare["overruns"] if bare["overruns"] else None,
            "work_p50_us": driver["work_us"]["p50"],
        },
        "targets": {
            "p99_within_100us_of_bare": p99_delta <= TARGET_P99_DELTA_US,
            "overruns_at_most_2x_bare": driver["overruns"] <= overrun_limit,
        },
        "drive": {"commands_on_time": cycle.command_stats.on_time,
                  "commands_late": cycle.command_stats.late,
                  "safe_stops": cycle.safe_stops, "drive_state": cycle.drive_state.value},
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=positive_float(3600.0), default=30.0,
                        help="measured seconds per variant (default 30)")
    parser.add_argument("--chunk-s", type=positive_float(3600.0), default=2.0,
                        help="alternate the variants every this many seconds (default 2)")
    parser.add_argument("--out", type=Path, default=REPO / "results" / "bench_driver_loop.json")
    parser.add_argument("--sched-priority", type=sched_priority(), default=50,
                        help="SCHED_FIFO priority of the loop thread (0: normal)")
    parser.add_argument("--executor-sched-priority", type=sched_priority(), default=40,
                        help="SCHED_FIFO priority of the process's other threads, as "
                             "driver_node's executor_sched_priority (0: normal)")
    parser.add_argument("--no-lock-memory", dest="lock_memory", action="store_false")
    parser.add_argument("--no-subscriber", dest="subscriber", action="store_false",
                        help="no subscriber process on MOTOR_STATE")
    parser.add_argument("--domain", type=domain_id(), default=DEFAULT_DOMAIN,
                        help=f"ROS_DOMAIN_ID for this run (default {DEFAULT_DOMAIN})")
    args = parser.parse_args(argv)
    if args.executor_sched_priority and args.executor_sched_priority \
            >= max(args.sched_priority, 1):
        parser.error(f"--executor-sched-priority {args.executor_sched_priority}: allowed 0 or "
                     f"1..{max(args.sched_priority - 1, 0)} (below --sched-priority)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    result = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    b, d, c = result["bare"], result["driver"], result["comparison"]
    print(f"bare:   lateness p50 {b['lateness_us']['p50']:.1f} p99 {b['lateness_us']['p99']:.1f} "
          f"p99.9 {b['lateness_us']['p999']:.1f} max {b['lateness_us']['max']:.1f} us, "
          f"overruns {b['overruns']}, loop CPU {b['loop_thread_cpu_percent']:.1f} %")
    print(f"driver: lateness p50 {d['lateness_us']['p50']:.1f} p99 {d['lateness_us']['p99']:.1f} "
          f"p99.9 {d['lateness_us']['p999']:.1f} max {d['lateness_us']['max']:.1f} us, "
          f"overruns {d['overruns']}, loop CPU {d['loop_thread_cpu_percent']:.1f} %, "
          f"work p50 {d['work_us']['p50']:.0f} us")
    print(f"p99 delta {c['p99_lateness_delta_us']:+.1f} us, targets {result['targets']}; "
          f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
