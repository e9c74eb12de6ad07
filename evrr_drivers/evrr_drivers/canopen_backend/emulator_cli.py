"""elmo_emulator: the emulated Elmo CANopen slave as its own program, for a user without a drive.

    elmo_emulator --interface socketcan --channel vcan0 --node-id 1
    elmo_emulator --node-id 1 --node-id 2 --demo 2   # two drives on one bus, one SYNC a period
    elmo_emulator --demo 2            # in-process master on the virtual bus: enable, 2 s, report

The slave answers NMT, SDO and SYNC-driven PDOs like the knee's Elmo, with the simulated drive
and the platform's plant behind it (the sim backend's device). python-can's 'virtual' interface
only connects buses inside one process: to reach the emulator from another process use a
socketcan vcan interface (ip link add dev vcan0 type vcan) or real CAN hardware, or use --demo.
Stops cleanly on SIGINT/SIGTERM. Exit codes: 0 ok, 1 run-time failure, 2 bad arguments/config.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import yaml
from evrr_msgs_py.drive import DriveRequestKind
from evrr_msgs_py.runtime import StopRequest

from ..units import DriveConfigError, DriveError
from .config import ALLOWED_INTERFACES

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2


def _parse_settings(pairs: Sequence[str]) -> dict[str, Any]:
    """--set key=value (YAML value) for the simulated drive (SimElmoConfig keys)."""
    settings: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise DriveConfigError("--set", pair, "key=value, e.g. q2_0=-2.0")
        settings[key.strip()] = yaml.safe_load(text)
    return settings


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="elmo_emulator", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    p.add_argument("--interface", default="virtual", choices=ALLOWED_INTERFACES,
                   help="python-can interface (default: virtual)")
    p.add_argument("--channel", default="evrr", help="python-can channel (default: evrr)")
    p.add_argument("--bitrate", type=int, default=1_000_000, help="bit/s (default 1000000)")
    p.add_argument("--node-id", type=int, action="append", dest="node_ids", metavar="NODE_ID",
                   help="CANopen node id, 1..127 (default 1); repeat for several drives on the "
                        "bus, each with its own simulated drive and plant")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="simulated drive setting (SimElmoConfig key), e.g. --set q2_0=-2.0")
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop after this many seconds (default 0: until SIGINT/SIGTERM)")
    p.add_argument("--demo", type=float, default=0.0, metavar="SECONDS",
                   help="run an in-process CanopenDrive master against the slave for SECONDS: "
                        "enable, a small current, report, exit")
    return p


def _check_args(args: argparse.Namespace) -> None:
    args.node_ids = args.node_ids or [1]
    for node_id in args.node_ids:
        if not 1 <= node_id <= 127:
            raise DriveConfigError("--node-id", node_id, "an integer in [1, 127]")
    if len(set(args.node_ids)) != len(args.node_ids):
        raise DriveConfigError("--node-id", args.node_ids, "each node id once")
    if not 10_000 <= args.bitrate <= 1_000_000:
        raise DriveConfigError("--bitrate", args.bitrate, "an integer in [10000, 1000000] bit/s")
    for name in ("duration", "demo"):
        value = getattr(args, name)
        if not math.isfinite(value) or value < 0.0:
            raise DriveConfigError(f"--{name}", value, "a finite number >= 0 s")


def _build_slaves(args: argparse.Namespace, settings: dict[str, Any]):
    """(the simulated drives, the bus, the EmulatedBus with one slave per node id; not started)."""
    import can

    from ..sim.backend import SimDrive
    from .emulated_slave import EmulatedBus

    sims = [SimDrive(settings) for _ in args.node_ids]
    for sim in sims:
        sim.open()
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, bitrate=args.bitrate)
    except Exception as exc:  # adapters fail with OSError, CanError, NameError, ...
        raise DriveConfigError("--interface/--channel", f"{args.interface}:{args.channel}",
                               f"a CAN interface that exists here ({type(exc).__name__}: "
                               f"{exc})") from exc
    return sims, bus, EmulatedBus(interface=args.interface, channel=args.channel,
                                  bitrate=args.bitrate, bus=bus)


def _run_demo(args: argparse.Namespace, settings: dict[str, Any], stop: StopRequest) -> int:
    from .backend import CanopenAxes

    config: dict[str, Any] = {"canopen.interface": args.interface,
                              "canopen.channel": args.channel,
                              "canopen.bitrate": args.bitrate}
    if "control_period" in settings:
        config["control_period"] = settings["control_period"]
    axes = CanopenAxes([{**config, "canopen.node_id": n} for n in args.node_ids],
                       [f"node{n}" for n in args.node_ids])
    axes.open()
    try:
        axes.request(DriveRequestKind.ENABLE)
        period = axes.control_period
        cycles = round(args.demo / period)
        next_t = time.perf_counter()
        fbs = None
        for k in range(cycles):
            if stop.is_set():
                break
            fbs = axes.exchange([2.0 if k > 10 else 0.0] * len(args.node_ids))
            next_t += period
            rest = next_t - time.perf_counter()
            if rest > 0:
                time.sleep(rest)
        axes.request(DriveRequestKind.DISABLE)
        for axis, fb in zip(axes.axes, fbs or (), strict=False):
            stats = axis.stats
            node = "" if len(axes.axes) == 1 else f"node {axis.node_id}: "
            print(f"demo: {node}{stats.cycles} cycles, {stats.complete} complete, "
                  f"{stats.missing_cycles} with a TPDO past the deadline, late frames "
                  f"{stats.late_frames}; last: {fb.state}, Iq {fb.iq_actual:.2f} A, "
                  f"theta_m {fb.motor_angle:.4f} rad")
    finally:
        axes.close()
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _check_args(args)
        settings = _parse_settings(args.set)
        sims, bus, slaves = _build_slaves(args, settings)
    except DriveConfigError as exc:
        print(f"elmo_emulator: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stop = StopRequest().install()  # a flag, not an Event: a second signal cannot block
    sys.setswitchinterval(1e-4)  # the slave's notifier thread must not wait 5 ms for the GIL
    try:
        slaves.start()
        for sim, node_id in zip(sims, args.node_ids, strict=True):
            slave = slaves.add(sim.device, node_id)
            print(f"elmo_emulator: node {node_id} on {args.interface}:{args.channel} "
                  f"({args.bitrate} bit/s), NMT {slave.nmt_state}", flush=True)
        if args.interface == "virtual" and not args.demo:
            print("elmo_emulator: note: the virtual interface is in-process only; another "
                  "process cannot reach it (use socketcan vcan0 or --demo)", flush=True)
        if args.demo:
            return _run_demo(args, settings, stop)
        end = time.monotonic() + args.duration if args.duration > 0 else math.inf
        while not stop.is_set() and time.monotonic() < end:
            time.sleep(0.05)
        return EXIT_OK
    except DriveConfigError as exc:
        print(f"elmo_emulator: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except DriveError as exc:
        print(f"elmo_emulator: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        counters = [(s.node_id, s.counters) for s in slaves.slaves]
        slaves.stop()
        bus.shutdown()
        for node_id, c in counters:
            node = "" if len(counters) == 1 else f"node {node_id}: "
            print(f"elmo_emulator: {node}stopped after {c.syncs} SYNCs, {c.rpdos} RPDOs, "
                  f"{c.tpdos_sent} TPDOs", flush=True)
        for sim in sims:
            sim.close()
        stop.ignore_further()


if __name__ == "__main__":
    sys.exit(main())
