"""Where one driver cycle's time goes: DriverCycle on the sim backend, stepped back to back.

python -m tests.benchmarks.profile_driver_cycle [--cycles 5000] [--out profile.txt]
    [--domain 36] [--axes 1]

The same cycle as bench_driver_loop's driver variant (the simulated Elmo drive enabled and
commanded by an in-process hook at 1 A, MotorState / SimTruth / CurrentCommand published with
rclpy publishers), but stepped in a plain loop with no deadlines: first timed without a
profiler (the cycle's cost, us per cycle), then under cProfile. The report lists the functions
by their own time and by cumulative time, both in us per cycle (cProfile's overhead inflates
functions with many small calls; the unprofiled total is the true one). A profiling tool, not a
benchmark with targets: it guides where to look.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.benchmarks.cli_types import domain_id, positive_int  # noqa: E402

DEFAULT_DOMAIN = 36
PERIOD_NS = 1_000_000


def _cycle(node, axes: int):
    from evrr_control.platform_params import build_platform
    from evrr_drivers.backends import make_axes
    from evrr_drivers.driver.config import ALL_PARAM_SPECS, DriverConfig, axes_config
    from evrr_drivers.driver.cycle import DriverCycle, raw_publish
    from evrr_msgs_py.drive import DriveRequestKind

    from evrr_msgs_py import topics

    values = {s.name: s.default for s in ALL_PARAM_SPECS}
    values["control_rate_hz"] = round(1e9 / PERIOD_NS)
    if axes > 1:
        values["axes"] = ["knee"] + [f"axis{i}" for i in range(1, axes)]  # as bench_axes
    config = DriverConfig.from_values(values)
    drive = make_axes("sim", axes_config(values, build_platform(values), config))
    drive.open()

    def pub(spec):
        return node.create_publisher(spec.msg_type, spec.name, spec.qos)

    cycle = DriverCycle(
        drive, config, publish_state=raw_publish(pub(topics.MOTOR_STATE)),
        publish_status=pub(topics.DRIVE_STATUS).publish,
        publish_truth=raw_publish(pub(topics.SIM_TRUTH)),
        publish_command=raw_publish(pub(topics.CURRENT_COMMAND)), cycle_hook=lambda state: 1.0,
    )
    cycle.submit_request(DriveRequestKind.ENABLE)
    return cycle, drive


def _run(step, cycles: int, t0_ns: int) -> None:
    for i in range(cycles):
        t = t0_ns + i * PERIOD_NS
        step(t + PERIOD_NS, t)


def profile(cycles: int, axes: int) -> str:
    import rclpy

    rclpy.init()
    node = rclpy.create_node("profile_driver_cycle")
    try:
        cycle, drive = _cycle(node, axes)
        step = cycle.step
        _run(step, 200, 0)  # enabled, warmed up
        t0 = time.perf_counter_ns()
        _run(step, cycles, 200 * PERIOD_NS)
        plain_us = (time.perf_counter_ns() - t0) / cycles / 1e3
        # The plant alone, the same number of steps at the torque it sees (1 A).
        plant = drive.drives[0].device.plant
        tau = plant.motor.kt * 1.0
        t0 = time.perf_counter_ns()
        for _ in range(cycles):
            plant.step(tau)
        plant_us = (time.perf_counter_ns() - t0) / cycles / 1e3
        prof = cProfile.Profile()
        prof.enable()
        _run(step, cycles, (200 + cycles) * PERIOD_NS)
        prof.disable()
        state = f"drive {cycle.drive_state.value}, safe stops {cycle.safe_stops}"
        drive.close()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    stats = pstats.Stats(prof)
    total_s = stats.total_tt
    lines = [
        f"DriverCycle.step, sim backend, {axes} axis(es), hook 1 A, rclpy publishers; "
        f"{cycles} cycles back to back ({state})",
        f"unprofiled: {plain_us:.1f} us per cycle; PlatformPlant.step alone "
        f"{plant_us:.1f} us per step",
        f"under cProfile: {total_s / cycles * 1e6:.1f} us per cycle (profiler overhead "
        "included)",
        "",
    ]
    for key, title in (("tottime", "own time"), ("cumtime", "cumulative time")):
        rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2 if key == "tottime" else 3],
                      reverse=True)[:25]
        lines.append(f"-- by {title}, us per cycle (calls per cycle) --")
        lines.append(f"{'own':>8} {'cum':>8} {'calls':>7}  function")
        for (file, line, name), (_cc, nc, tt, ct, _callers) in rows:
            where = f"{Path(file).name}:{line}" if line else file
            lines.append(f"{tt / cycles * 1e6:8.2f} {ct / cycles * 1e6:8.2f} "
                         f"{nc / cycles:7.2f}  {name} ({where})")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=positive_int(10**7), default=5000,
                        help="cycles per measurement (default 5000)")
    parser.add_argument("--axes", type=positive_int(64), default=1,
                        help="simulated axes in the cycle (default 1)")
    parser.add_argument("--out", type=Path, default=None, help="write the report here too")
    parser.add_argument("--domain", type=domain_id(), default=DEFAULT_DOMAIN,
                        help=f"ROS_DOMAIN_ID for this run (default {DEFAULT_DOMAIN})")
    args = parser.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    report = profile(args.cycles, args.axes)
    print(report)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
