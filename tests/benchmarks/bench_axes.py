"""Axes benchmark: N simulated axes in one 1 kHz cycle, against a bare loop in the same run.

python -m tests.benchmarks.bench_axes [--axes 1,4,14] [--seconds 10] [--chunk-s 1]
    [--rate 1000] [--cycle driver|direct] [--out results/bench_axes.json]
    [--sched-priority 50] [--executor-sched-priority 40] [--no-lock-memory] [--no-subscriber]
    [--domain 37]

One sim drive (and so one plant) per axis, opened and enabled. --cycle says what a period is
(the JSON's "cycle" records it):
- driver (the default where evrr_drivers has it): the driver's own N-axis DriverCycle on
  make_axes("sim", axes_config(...)), built as driver_node builds N axes, composed: the
  in-process hook commands the first axis (1 A), the others are enabled at zero current; per
  period every axis's exchange(), ONE MotorState naming every axis, statuses on change, the
  first axis's SimTruth, the hook's CurrentCommand, on real rclpy publishers;
- direct (before the N-axis cycle): N drives from make_drive("sim", ...), each exchange()d
  (1 A) and its own MotorState packed as the cycle packs it and published raw on
  /bench_axes/axis_<i>/motor_state.
A subscriber process takes the state topic(s) by default, so the messages really leave.

The loop is evrr_drivers.rt_loop.PeriodicLoop with the driver's settings (absolute deadlines,
SCHED_FIFO if permitted, locked memory, gc out of the cycle) in a process that also spins an
rclpy executor. The variants (bare, then each N) alternate in chunks of --chunk-s, the order
rotated every round, --seconds of cycles each: every variant runs exactly seconds x rate cycles
(a cycle that overruns delays the next, it is not dropped from the count), and all see the same
machine load. Reported per variant: work p50/p99/p99.9/max, lateness, period, overruns, skipped
cycles, loop-thread CPU; where a cycle's work goes (every exchange(), the state publish, the
rest); per axis: CPU in % of one core at the nominal rate ((loop CPU per cycle - the bare
loop's) x rate / N); ratios against the bare loop. Goal: N = 14 with work p99 < 500 us.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.benchmarks.bench_driver_loop import Variant  # noqa: E402
from tests.benchmarks.cli_types import (  # noqa: E402
    domain_id,
    int_list,
    int_range,
    positive_float,
    sched_priority,
)
from tests.benchmarks.spun_node import SpunNode  # noqa: E402

DEFAULT_AXES = (1, 4, 14)
MAX_AXES = 64
DEFAULT_DOMAIN = 37
GOAL_AXES = 14
GOAL_WORK_P99_US = 500.0
IQ_COMMAND_A = 1.0  # as bench_driver_loop's hook: the current loop and plant do real work
TOPIC = "/bench_axes/axis_{}/motor_state"
# What a variant's period does, per --cycle (the JSON's "cycle").
CYCLE_FORMS = {
    "driver": {
        "form": "DriverCycle",
        "built": "make_axes('sim', axes_config(...)) as driver_node builds N axes: one sim drive "
                 "(make_drive's SimDrive) and plant per axis",
        "per_cycle": f"DriverCycle.step: every axis's exchange() (one SYNC), one MotorState "
                     f"naming every axis, drive statuses on change, SimTruth of the first axis, "
                     f"the in-process hook's {IQ_COMMAND_A:g} A for the first axis and its "
                     f"CurrentCommand; the other axes enabled at zero current (no topic command)",
    },
    "direct": {
        "form": "direct",
        "built": "make_drive('sim') per axis: one sim drive and plant each",
        "per_cycle": f"per axis: exchange({IQ_COMMAND_A:g} A) and its own MotorState (packed as "
                     f"DriverCycle packs it, raw publish on /bench_axes/axis_<i>/motor_state); "
                     f"no SimTruth, no status, no command logic",
    },
}

SUBSCRIBER = """
import signal, sys, rclpy
from rclpy.executors import SingleThreadedExecutor
from evrr_msgs_py import topics
topic_names = sys.argv[1:]
rclpy.init()
node = rclpy.create_node("bench_axes_subscriber")
count = [0]
def on_raw(data):
    count[0] += 1
spec = topics.MOTOR_STATE
for name in topic_names:  # raw: the count is what matters, not the message objects
    node.create_subscription(spec.msg_type, name, on_raw, spec.qos, raw=True)
stop = [False]
signal.signal(signal.SIGTERM, lambda *a: stop.__setitem__(0, True))
executor = SingleThreadedExecutor()
executor.add_node(node)
print("ready", flush=True)
while not stop[0]:
    executor.spin_once(timeout_sec=0.05)
print(count[0], flush=True)
"""


@dataclass
class Axes:
    """One variant: its N axes, its step, and what the step accumulates (ns, counts)."""

    n: int
    form: str
    messages_per_cycle: int
    step: Any = None
    states: Callable[[], list[str]] = list
    close: Callable[[], None] = lambda: None
    exchange_ns: int = 0
    publish_ns: int = 0
    published: int = 0
    states_at_end: dict[str, int] = field(default_factory=dict)
    variant: Variant = field(init=False)

    def __post_init__(self) -> None:
        self.variant = Variant(f"axes_{self.n}")


def driver_cycle_takes_axes() -> bool:
    """Whether evrr_drivers has the N-axis cycle (DriverConfig.axes, make_axes, axes_config)."""
    try:
        from evrr_drivers.driver import config

        from evrr_drivers import backends
    except ImportError:
        return False
    return (hasattr(backends, "make_axes") and hasattr(config, "axes_config")
            and "axes" in getattr(config.DriverConfig, "__dataclass_fields__", {}))


def axis_names(n: int) -> list[str]:
    return ["knee"] + [f"axis{i}" for i in range(1, n)]  # the composed controller's axis first


def _values(rate_hz: int, n: int | None = None) -> dict[str, Any]:
    """driver_node's parameter defaults at this rate (and these axes)."""
    from evrr_drivers.driver.config import ALL_PARAM_SPECS

    values = {s.name: s.default for s in ALL_PARAM_SPECS}
    values["control_rate_hz"] = rate_hz
    if n is not None:
        values["axes"] = axis_names(n)
    return values


def _timed(fn: Callable, axes: Axes, attr: str, count: bool = False) -> Callable:
    """fn, its time added to axes.<attr> (and its calls to axes.published)."""
    now = time.monotonic_ns

    def timed(arg: Any) -> Any:
        t0 = now()
        out = fn(arg)
        setattr(axes, attr, getattr(axes, attr) + now() - t0)
        if count:
            axes.published += 1
        return out

    return timed


def build_driver_axes(n: int, pubs: dict[str, Any], rate_hz: int,
                      epoch_offset_ns: int) -> Axes:
    """DriverCycle on N sim axes (make_axes, as driver_node builds them), composed: the in-process
    hook commands the first axis; the others are enabled, topic-commanded, and get no command
    (zero current), as in driver_node with N axes and nothing sending current_command."""
    from evrr_control.platform_params import build_platform
    from evrr_drivers.backends import make_axes
    from evrr_drivers.driver.config import DriverConfig, axes_config
    from evrr_drivers.driver.cycle import DriverCycle
    from evrr_msgs_py.drive import DriveRequestKind

    values = _values(rate_hz, n)
    config = DriverConfig.from_values(values)
    drive = make_axes("sim", axes_config(values, build_platform(values), config))
    drive.open()
    axes = Axes(n, "DriverCycle", 1, close=drive.close,
                states=lambda: [s.value for s in drive.states])
    # Read by DriverCycle when it is built (below): its N-axis path calls exchange(), its
    # one-axis path exchange_one() (where the backend offers it); both are timed.
    drive.exchange = _timed(drive.exchange, axes, "exchange_ns")
    if hasattr(drive, "exchange_one"):
        drive.exchange_one = _timed(drive.exchange_one, axes, "exchange_ns")
    cycle = DriverCycle(drive, config,
                        publish_state=_timed(pubs["state"], axes, "publish_ns", count=True),
                        publish_status=pubs["status"], publish_truth=pubs["truth"],
                        publish_command=pubs["command"], cycle_hook=lambda state: IQ_COMMAND_A,
                        epoch_offset_ns=epoch_offset_ns)
    cycle.submit_request(DriveRequestKind.ENABLE)
    axes.step = cycle.step
    return axes


def build_direct_axes(n: int, publishers: list[Any], rate_hz: int,
                      epoch_offset_ns: int) -> Axes:
    """N sim drives (make_drive, one plant each), each exchanged and its own MotorState published
    every period, without DriverCycle (which took one drive before the N-axis cycle)."""
    from evrr_control.platform_params import build_platform
    from evrr_drivers.backends import make_drive
    from evrr_drivers.driver.config import DriverConfig, drive_config
    from evrr_msgs_py.drive import DriveRequestKind

    values = _values(rate_hz)
    config = DriverConfig.from_values(values)
    drives = []
    for _ in range(n):
        drive = make_drive("sim", drive_config("sim", values, build_platform(values),
                                               config.period_s))
        drive.open()
        drive.request(DriveRequestKind.ENABLE)
        drives.append(drive)

    def close() -> None:
        for d in drives:
            d.close()

    axes = Axes(n, "direct", n, close=close, states=lambda: [d.state.value for d in drives])
    axes.step = make_direct_step(axes, drives, publishers[:n], epoch_offset_ns)
    return axes


def _state_cdr():
    """MotorState as exact CDR bytes, as the one-axis DriverCycle packs it every cycle."""
    from evrr_control.recording.recorder import CdrTemplate
    from evrr_msgs_py.drive import MotorState

    return CdrTemplate(lambda st, v: MotorState(st, *v).to_msg(), 3)


def make_direct_step(axes: Axes, drives: list[Any], publishers: list[Any],
                     epoch_offset_ns: int) -> Callable[[int, int], None]:
    """The period of N axes: exchange and state message per axis, timed per part."""
    pack = _state_cdr()
    pairs = [(d.exchange, p) for d, p in zip(drives, publishers, strict=True)]
    now = time.monotonic_ns
    n = axes.n

    def step(deadline_ns: int, wake_ns: int) -> None:
        stamp_ns = wake_ns + epoch_offset_ns
        t = wake_ns
        ex = pub = 0
        for exchange, publish in pairs:
            fb = exchange(IQ_COMMAND_A)
            t1 = now()
            publish(pack(stamp_ns, (fb.motor_angle, fb.motor_speed, fb.iq_actual)))
            t2 = now()
            ex += t1 - t
            pub += t2 - t1
            t = t2
        axes.exchange_ns += ex
        axes.publish_ns += pub
        axes.published += n

    return step


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def axes_result(axes: Axes, bare: dict[str, Any], bare_cpu_per_cycle_ns: float,
                rate_hz: int) -> dict[str, Any]:
    import numpy as np

    r = axes.variant.result()
    cycles = max(1, r["cycles"])
    cpu_per_cycle = axes.variant.thread_cpu_ns / cycles
    n = axes.n
    work_mean_us = float(np.concatenate(axes.variant.work).mean()) / 1e3
    exchange_us, publish_us = axes.exchange_ns / 1e3 / cycles, axes.publish_ns / 1e3 / cycles
    r["axes"] = n
    r["messages_per_cycle"] = axes.messages_per_cycle
    r["messages_published"] = axes.published
    r["drive_states_at_end"] = axes.states_at_end
    r["loop_thread_cpu_ns_per_cycle"] = cpu_per_cycle
    # where a cycle's work goes (means): every axis's exchange(), the state publish(es), the
    # rest (the cycle's own logic: commands, watchdog, statuses, truth, the hook)
    r["cycle_us_mean"] = {"work": work_mean_us, "exchange": exchange_us,
                          "state_publish": publish_us,
                          "other": work_mean_us - exchange_us - publish_us}
    r["per_axis"] = {
        # what one axis costs at the nominal rate, whether or not the loop kept up with it
        "cpu_percent_of_one_core": 100.0 * (cpu_per_cycle - bare_cpu_per_cycle_ns)
        * rate_hz / 1e9 / n,
        "exchange_us_mean": exchange_us / n,
        "publish_us_mean": publish_us / n,
        "work_us_mean": work_mean_us / n,
    }
    r["vs_bare"] = {
        "lateness_p99_ratio": _ratio(r["lateness_us"]["p99"], bare["lateness_us"]["p99"]),
        "lateness_p99_delta_us": r["lateness_us"]["p99"] - bare["lateness_us"]["p99"],
        "overrun_ratio": _ratio(r["overruns"], bare["overruns"]),
        "overruns_over_bare": r["overruns"] - bare["overruns"],
        "work_p50_ratio": _ratio(r["work_us"]["p50"], bare["work_us"]["p50"]),
        "work_p99_ratio": _ratio(r["work_us"]["p99"], bare["work_us"]["p99"]),
        "loop_cpu_per_cycle_ratio": _ratio(cpu_per_cycle, bare_cpu_per_cycle_ns),
    }
    return r


def _start_subscriber(topic_names: list[str]) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, *topic_names],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    proc.stdout.readline()  # "ready"
    return proc


def _stop_subscriber(proc: subprocess.Popen) -> int | None:
    """Its count of received messages (None if it did not say)."""
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return None
    lines = out.split()
    return int(lines[-1]) if lines and lines[-1].isdigit() else None


def run(args: argparse.Namespace) -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    from evrr_drivers.driver.cycle import raw_publish
    from evrr_drivers.loop_stats import LoopStats
    from evrr_drivers.rt_loop import PeriodicLoop, RtSettings

    from evrr_msgs_py import topics

    period_ns = round(1e9 / args.rate)
    settings = RtSettings(period_ns=period_ns, sched_priority=args.sched_priority,
                          lock_memory=args.lock_memory,
                          executor_sched_priority=args.executor_sched_priority)
    n_max = max(args.axes)
    driver_form = args.cycle == "driver"
    # the N-axis cycle's one motor state naming every axis, or one topic per axis
    names = [topics.MOTOR_STATE.name] if driver_form else [TOPIC.format(i) for i in range(n_max)]
    subscriber = _start_subscriber(names) if args.subscriber else None
    received: int | None = None
    ros = SpunNode("bench_axes")
    node = ros.node
    def pub(spec, name: str | None = None):
        return node.create_publisher(spec.msg_type, name or spec.name, spec.qos)

    epoch_offset_ns = time.time_ns() - time.monotonic_ns()
    if driver_form:  # the streams as driver_node publishes them (raw), the rare status not
        pubs = {"state": raw_publish(pub(topics.MOTOR_STATE)),
                "status": pub(topics.DRIVE_STATUS).publish,
                "truth": raw_publish(pub(topics.SIM_TRUTH)),
                "command": raw_publish(pub(topics.CURRENT_COMMAND))}
        variants = [build_driver_axes(n, pubs, args.rate, epoch_offset_ns) for n in args.axes]
    else:
        publishers = [raw_publish(pub(topics.MOTOR_STATE, name)) for name in names]
        variants = [build_direct_axes(n, publishers, args.rate, epoch_offset_ns)
                    for n in args.axes]
    bare = Variant("bare")
    steps: list[tuple[Variant, Any]] = [(bare, lambda deadline, wake: None)]
    steps += [(a.variant, a.step) for a in variants]
    if subscriber is not None:  # every axis's topic matched before measuring
        deadline = time.monotonic() + 10.0
        while (any(node.count_subscribers(name) == 0 for name in names)
               and time.monotonic() < deadline):
            time.sleep(0.05)
    chunk_cycles = max(10, round(args.chunk_s * args.rate))
    total_cycles = max(1, round(args.seconds * args.rate))
    load_before = os.getloadavg()
    t0 = time.monotonic()
    try:
        done, rnd = 0, 0
        while done < total_cycles:
            n = min(chunk_cycles, total_cycles - done)
            k = rnd % len(steps)
            for variant, step in steps[k:] + steps[:k]:  # rotated: no variant always first
                loop = PeriodicLoop(step, settings, LoopStats(period_ns, n + 8),
                                    name=f"bench_{variant.name}", max_cycles=n)
                cpu0 = time.process_time()
                loop.start()
                loop.join()
                if loop.error is not None:
                    raise RuntimeError(f"{variant.name} loop failed: {loop.error!r}") \
                        from loop.error
                variant.add(loop, time.process_time() - cpu0)
            done += n
            rnd += 1
            print(f"  {done / args.rate:.1f}/{total_cycles / args.rate:.1f} s per variant",
                  file=sys.stderr, flush=True)
    finally:
        ros.stop_spinning()
        for a in variants:
            for state in a.states():
                a.states_at_end[state] = a.states_at_end.get(state, 0) + 1
            a.close()
        if subscriber is not None:
            received = _stop_subscriber(subscriber)
        ros.close()
    bare_r = bare.result()
    bare_cpu = bare.thread_cpu_ns / max(1, bare_r["cycles"])
    results = [axes_result(a, bare_r, bare_cpu, args.rate) for a in variants]
    goal_row = next((r for r in results if r["axes"] == GOAL_AXES), None)
    return {
        "benchmark": "bench_axes",
        "description": "N simulated axes (one sim drive and plant each) in one 1 kHz "
                       "PeriodicLoop cycle vs a bare loop, alternating chunks in one run",
        "axes": list(args.axes),
        "rate_hz": args.rate,
        "seconds_per_variant": args.seconds,
        "cycles_per_variant": total_cycles,
        "chunk_s": args.chunk_s,
        "cycle": CYCLE_FORMS[args.cycle],
        "settings": {"period_us": period_ns / 1e3, "sched_priority": args.sched_priority,
                     "executor_sched_priority": args.executor_sched_priority,
                     "lock_memory": args.lock_memory, "subscriber_process": args.subscriber,
                     "switch_interval_s": settings.switch_interval_s},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "loadavg_before": load_before,
                    "loadavg_after": os.getloadavg(), "wall_s": time.monotonic() - t0},
        "bare": bare_r,
        "variants": results,
        "subscriber": {"topics": len(names) if args.subscriber else 0,
                       "messages_received": received},
        "goal": {"axes": GOAL_AXES, "work_p99_us_below": GOAL_WORK_P99_US,
                 "work_p99_us": goal_row["work_us"]["p99"] if goal_row else None,
                 "met": (goal_row["work_us"]["p99"] < GOAL_WORK_P99_US) if goal_row else None},
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--axes", type=int_list(1, MAX_AXES), default=DEFAULT_AXES,
                   help="axis counts to measure, comma-separated (default 1,4,14)")
    p.add_argument("--seconds", type=positive_float(3600.0), default=10.0,
                   help="seconds of cycles per variant, at the nominal rate (default 10)")
    p.add_argument("--chunk-s", type=positive_float(3600.0), default=1.0,
                   help="alternate the variants every this many seconds of cycles (default 1)")
    p.add_argument("--rate", type=int_range(100, 2000), default=1000,
                   help="loop rate in Hz, as driver_node's control_rate_hz (default 1000)")
    p.add_argument("--cycle", choices=tuple(CYCLE_FORMS), default=None,
                   help="driver: evrr_drivers' N-axis DriverCycle (the default where it "
                        "exists); direct: N drives stepped by this benchmark, a state message "
                        "each")
    p.add_argument("--out", type=Path, default=REPO / "results" / "bench_axes.json")
    p.add_argument("--sched-priority", type=sched_priority(), default=50,
                   help="SCHED_FIFO priority of the loop thread (0: normal)")
    p.add_argument("--executor-sched-priority", type=sched_priority(), default=40,
                   help="SCHED_FIFO priority of the process's other threads (0: normal)")
    p.add_argument("--no-lock-memory", dest="lock_memory", action="store_false")
    p.add_argument("--no-subscriber", dest="subscriber", action="store_false",
                   help="no subscriber process on the axes' topics")
    p.add_argument("--domain", type=domain_id(), default=DEFAULT_DOMAIN,
                   help=f"ROS_DOMAIN_ID for this run (default {DEFAULT_DOMAIN})")
    args = p.parse_args(argv)
    if args.executor_sched_priority and args.executor_sched_priority \
            >= max(args.sched_priority, 1):
        p.error(f"--executor-sched-priority {args.executor_sched_priority}: allowed 0 or "
                f"1..{max(args.sched_priority - 1, 0)} (below --sched-priority)")
    has_axes = driver_cycle_takes_axes()
    if args.cycle is None:
        args.cycle = "driver" if has_axes else "direct"
    elif args.cycle == "driver" and not has_axes:
        p.error("--cycle driver: allowed only where evrr_drivers' DriverCycle takes several "
                "axes (DriverConfig.axes, make_axes); use --cycle direct")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    doc = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    b = doc["bare"]
    print(f"bare:     work p50 {b['work_us']['p50']:7.1f} p99 {b['work_us']['p99']:7.1f} us, "
          f"lateness p99 {b['lateness_us']['p99']:.1f} us, overruns {b['overruns']}")
    print(f"cycle: {doc['cycle']['form']}")
    for r in doc["variants"]:
        a, c = r["per_axis"], r["cycle_us_mean"]
        print(f"{r['axes']:>2} axes:  work p50 {r['work_us']['p50']:7.1f} p99 "
              f"{r['work_us']['p99']:7.1f} max {r['work_us']['max']:7.1f} us, CPU per axis "
              f"{a['cpu_percent_of_one_core']:.1f} %; per cycle exchange {c['exchange']:.0f} + "
              f"state publish {c['state_publish']:.0f} + other {c['other']:.0f} us; lateness "
              f"p99 {r['lateness_us']['p99']:.1f} us, overruns {r['overruns']}, skipped "
              f"{r['skipped_cycles']}")
    g = doc["goal"]
    if g["work_p99_us"] is not None:
        print(f"goal: {g['axes']} axes work p99 {g['work_p99_us']:.0f} us < "
              f"{g['work_p99_us_below']:g} us: {'met' if g['met'] else 'NOT met'}")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
