"""evrr_launch: start the jump pipeline's nodes as processes with the same parameters files
as launch/jump.launch.py, for machines without the `launch` package (PyPI has none).

Every child gets the network rule (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set).
If a node exits unexpectedly, the others are stopped and the exit code is non-zero.
Stop order on Ctrl-C/SIGTERM: controller, driver (zero current, disable), then the monitor so
the bag holds the safe stop.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from evrr_msgs_py.ros_env import RosEnvironmentError, child_environment
from evrr_msgs_py.runtime import EXIT_CONFIG_ERROR, EXIT_RUNTIME_ERROR, EXIT_WITH_PARENT_VAR

from .bringup import (
    CLOCKS,
    OVERRIDE_NODES,
    PIPELINE_FORMS,
    NodeSpec,
    config_dir,
    jump_pipeline,
    parse_overrides,
    resolve_executable,
)

STOP_ORDER = ("jump_controller", "driver_node", "jump_pipeline", "monitor")


@dataclass
class RunningNode:
    spec: NodeSpec
    process: subprocess.Popen
    log_path: Path | None


def failure_exit_code(node: RunningNode) -> int:
    """The exit code for a run a node ended: 2 (bad input) when it refused its configuration,
    else 1."""
    return EXIT_CONFIG_ERROR if node.process.returncode == EXIT_CONFIG_ERROR else EXIT_RUNTIME_ERROR


class Launcher:
    def __init__(self, specs: Sequence[NodeSpec], log_dir: Path | None = None,
                 domain_id: int | None = None, echo: bool = True) -> None:
        self.specs = list(specs)
        self.log_dir = log_dir
        self.env = child_environment(domain_id=domain_id)
        self.env[EXIT_WITH_PARENT_VAR] = "1"  # no node outlives a killed launcher
        self.echo = echo
        self.nodes: list[RunningNode] = []
        self._logs: list[IO[bytes]] = []

    def start(self) -> None:
        for spec in self.specs:
            cmd = [resolve_executable(spec.package, spec.executable), *spec.ros_args()]
            log_path = None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                log_path = self.log_dir / f"{spec.name}.log"
                out: IO[bytes] | int = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
                self._logs.append(out)  # type: ignore[arg-type]
            else:
                out = subprocess.DEVNULL if not self.echo else None  # type: ignore[assignment]
            proc = subprocess.Popen(cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT
                                    if out is not None else None)
            self.nodes.append(RunningNode(spec, proc, log_path))

    def failed(self) -> RunningNode | None:
        """The first node that exited on its own, if any."""
        for node in self.nodes:
            if node.process.poll() is not None:
                return node
        return None

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        by_name = {n.spec.name: n for n in self.nodes}
        order = [by_name[n] for n in STOP_ORDER if n in by_name]
        order += [n for n in self.nodes if n not in order]
        codes: dict[str, int] = {}
        for node in order:
            if node.process.poll() is None:
                node.process.send_signal(signal.SIGINT)
                try:
                    node.process.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    node.process.terminate()
                    try:
                        node.process.wait(timeout=3.0)
                    except subprocess.TimeoutExpired:
                        node.process.kill()
                        node.process.wait()
            codes[node.spec.name] = node.process.returncode
        for f in self._logs:
            f.close()
        return codes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="evrr_launch",
        description="Start driver_node, jump_controller and monitor as processes "
        "(the same nodes and parameters files as jump.launch.py).",
    )
    parser.add_argument("--backend", choices=("sim", "canopen"), default="sim")
    parser.add_argument("--pipeline", choices=PIPELINE_FORMS, default="composed",
                        help="controller composed into the driver process, or separate processes")
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="realtime (default) or lockstep: simulation time owned by the "
                        "driver (simulated backends), every node on use_sim_time; the clock "
                        "starts once the monitor (and a separate controller) are up")
    parser.add_argument("--config-dir", type=Path, default=None, help="params files directory")
    parser.add_argument("--bag-dir", type=Path, default=None, help="where the monitor records")
    parser.add_argument("--log-dir", type=Path, default=None, help="per-node log files")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="NODE:PARAM=VALUE",
                        help="parameter override on top of the params files (NODE: "
                             f"{', '.join(OVERRIDE_NODES)})")
    args = parser.parse_args(argv)
    try:
        extra = parse_overrides(args.overrides)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        specs = jump_pipeline(args.config_dir or config_dir(), args.backend, args.bag_dir,
                              extra, form=args.pipeline, clock=args.clock)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        launcher = Launcher(specs, log_dir=args.log_dir)
        launcher.start()
    except (RosEnvironmentError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.clock == "lockstep":
        print("[evrr_launch] lockstep clock: simulation time starts once every participant "
              "has sent its permit (the driver's log names any it still waits for)",
              file=sys.stderr, flush=True)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    failed = None
    while not stop.is_set():
        failed = launcher.failed()
        if failed is not None:
            break
        time.sleep(0.1)
    codes = launcher.stop()
    if failed is not None:
        print(f"error: node '{failed.spec.name}' exited with {failed.process.returncode}; "
              "stopped the others", file=sys.stderr)
        return failure_exit_code(failed)
    return 0 if all(c in (0, -signal.SIGINT) for c in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
