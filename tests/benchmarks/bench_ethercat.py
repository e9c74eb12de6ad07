"""EtherCAT benchmark: the exchange per 1 kHz cycle and the loop's lateness, ethercat (emulated
slaves on the veth link, real frames) vs canopen (emulated Elmo, virtual CAN) vs sim, for 1 and
14 axes.

python -m tests.benchmarks.bench_ethercat [--backends sim,canopen,ethercat] [--axes 1,14]
    [--seconds 5] [--rate 1000] [--warmup-cycles 200] [--sched-priority 50]
    [--emulator-rt-priority 49] [--out results/bench_ethercat.json]

Each variant is built as driver_node builds its axes (DriverConfig + axes_config + make_axes,
the shipped defaults, <bus>.emulate for the bus backends), opened and enabled, then runs in
evrr_drivers.rt_loop.PeriodicLoop with the driver's real-time settings (absolute deadlines,
SCHED_FIFO if permitted): per period ONE exchange() of every axis (1 A on each), timed. After
--warmup-cycles (the enable sequence) exactly seconds x rate cycles are measured. Reported per
variant: exchange time p50/p99/p99.9/max [us], loop lateness p50/p99/max [us], overruns, and
for ethercat the master's frame counters (cycles, bad frames; ethercat.measure_exchanges is 0
here: the loop's own exchanges are the measurement).
Needs root for the ethercat variants (raw sockets, network namespaces); without it they are
reported as not run, with the reason. Bad options: exit 2 naming the option (cli_types).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.benchmarks.cli_types import int_list, int_range, positive_float, sched_priority  # noqa: E402

BACKENDS = ("sim", "canopen", "ethercat")
DEFAULT_AXES = (1, 14)
MAX_AXES = 14
IQ_COMMAND_A = 1.0


def _choices(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    if not names or any(n not in BACKENDS for n in names) or len(set(names)) < len(names):
        raise argparse.ArgumentTypeError(f"allowed comma-separated names of {', '.join(BACKENDS)}"
                                         f", no repeats (got {text!r})")
    return names


_choices.__name__ = "backend_list"


def _percentiles(ns: np.ndarray) -> dict[str, float | None]:
    if ns.size == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None}
    us = ns / 1e3
    return {"n": int(us.size), "p50": float(np.percentile(us, 50)),
            "p99": float(np.percentile(us, 99)), "p999": float(np.percentile(us, 99.9)),
            "max": float(us.max())}


def build_axes(backend: str, n: int, rate: int, priority: int,
               emulator_priority: int = 49) -> tuple[Any, Any]:
    """(the axes as driver_node builds them, DriverConfig)."""
    from evrr_control.platform_params import build_platform
    from evrr_drivers.backends import make_axes
    from evrr_drivers.driver.config import ALL_PARAM_SPECS, DriverConfig, axes_config

    values: dict[str, Any] = {s.name: s.default for s in ALL_PARAM_SPECS}
    names = ["knee", *(f"axis{i}" for i in range(2, n + 1))]
    values.update({"backend": backend, "axes": names, "control_rate_hz": rate,
                   "sched_priority": priority, "executor_sched_priority": 0})
    if backend == "canopen":
        values.update({"canopen.emulate": True, "canopen.node_ids": list(range(1, n + 1))})
    if backend == "ethercat":
        # The loop's own exchanges are what is measured (and reported): no refusal at
        # configure on a loaded host.
        values.update({"ethercat.emulate": True, "ethercat.measure_exchanges": 0,
                       "ethercat.emulator_rt_priority": emulator_priority})
    config = DriverConfig.from_values(values)
    return make_axes(backend, axes_config(values, build_platform(values), config)), config


def run_variant(backend: str, n: int, seconds: float, rate: int, warmup: int,
                priority: int, emulator_priority: int = 49) -> dict[str, Any]:
    from evrr_drivers.rt_loop import PeriodicLoop
    from evrr_msgs_py.drive import DriveRequestKind

    result: dict[str, Any] = {"backend": backend, "axes": n, "ok": False}
    try:
        axes, config = build_axes(backend, n, rate, priority, emulator_priority)
        axes.open()
    except Exception as exc:  # a variant that cannot run here says why; the others go on
        result["error"] = f"{type(exc).__name__}: {exc}"
        return result
    measured = round(seconds * rate)
    times = np.zeros(warmup + measured, dtype=np.int64)
    targets = [IQ_COMMAND_A] * n
    k = 0
    try:
        axes.request(DriveRequestKind.ENABLE)

        def step(_deadline_ns: int, _wake_ns: int) -> None:
            nonlocal k
            t0 = time.perf_counter_ns()
            axes.exchange(targets)
            times[k] = time.perf_counter_ns() - t0
            k += 1

        loop = PeriodicLoop(step, config.rt, name="bench_ethercat",
                            max_cycles=warmup + measured)
        report = loop.start()
        loop.join()  # max_cycles ends it
        loop.stop()
        if loop.error is not None:
            raise loop.error
        summary = loop.stats.summary(measured)
        result.update({
            "ok": True, "cycles": measured, "warmup_cycles": warmup,
            "sched_fifo": report.sched_fifo,
            "exchange_us": _percentiles(times[warmup:k]),
            "lateness_us": {"p50": summary.lateness_p50_us, "p99": summary.lateness_p99_us,
                            "p999": summary.lateness_p999_us, "max": summary.lateness_max_us},
            "overruns": summary.overruns, "skipped_cycles": summary.skipped_cycles,
            "states": sorted({s.name for s in axes.states}),
        })
        stats = getattr(axes, "stats", None)
        if stats is not None:
            result["bus"] = dict(stats)
    except Exception as exc:
        result["ok"] = False
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        axes.close()
    return result


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="bench_ethercat", description=__doc__.split("\n")[0])
    parser.add_argument("--backends", type=_choices, default=BACKENDS,
                        help=f"comma-separated, of {', '.join(BACKENDS)} (default: all)")
    parser.add_argument("--axes", type=int_list(1, MAX_AXES), default=DEFAULT_AXES,
                        help="comma-separated axis counts (default 1,14)")
    parser.add_argument("--seconds", type=positive_float(3600.0), default=5.0,
                        help="measured seconds per variant (default 5)")
    parser.add_argument("--rate", type=int_range(100, 2000), default=1000,
                        help="loop rate [Hz] (default 1000)")
    parser.add_argument("--warmup-cycles", type=int_range(0, 100_000), default=200,
                        help="cycles before the measured ones (enable sequence; default 200)")
    parser.add_argument("--sched-priority", type=sched_priority(), default=50,
                        help="SCHED_FIFO priority of the loop thread (0: none; default 50)")
    parser.add_argument("--emulator-rt-priority", type=sched_priority(), default=49,
                        help="ethercat.emulator_rt_priority: SCHED_FIFO of the emulated slaves' "
                             "process (default 49, the driver's; 0: normal scheduling)")
    parser.add_argument("--out", type=Path, default=Path("results/bench_ethercat.json"))
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    load_before = os.getloadavg()
    results = []
    for n in args.axes:
        for backend in args.backends:
            r = run_variant(backend, n, args.seconds, args.rate, args.warmup_cycles,
                            args.sched_priority, args.emulator_rt_priority)
            results.append(r)
            if r["ok"]:
                ex, late = r["exchange_us"], r["lateness_us"]
                print(f"[bench_ethercat] {backend:<8} {n:>2} axes: exchange p50 "
                      f"{ex['p50']:.0f} us p99 {ex['p99']:.0f} us, lateness p50 "
                      f"{late['p50']:.0f} us p99 {late['p99']:.0f} us, overruns "
                      f"{r['overruns']}" + (f", bad frames {r['bus']['bad_frames']}"
                                            if "bus" in r else ""), flush=True)
            else:
                print(f"[bench_ethercat] {backend:<8} {n:>2} axes: not run: {r['error']}",
                      flush=True)
    doc = {
        "benchmark": "bench_ethercat",
        "host": {"node": platform.node(), "cpus": os.cpu_count(),
                 "python": platform.python_version(), "root": os.geteuid() == 0,
                 "load_before": load_before, "load_after": os.getloadavg()},
        "settings": {"backends": list(args.backends), "axes": list(args.axes),
                     "seconds": args.seconds, "rate_hz": args.rate,
                     "warmup_cycles": args.warmup_cycles,
                     "sched_priority": args.sched_priority,
                     "emulator_rt_priority": args.emulator_rt_priority,
                     "iq_command_a": IQ_COMMAND_A},
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"[bench_ethercat] wrote {args.out}")
    # Not run for want of root is a result (reported); any other failure is not.
    failed = [r for r in results if not r["ok"] and not (os.geteuid() != 0
                                                         and r["backend"] == "ethercat")]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
