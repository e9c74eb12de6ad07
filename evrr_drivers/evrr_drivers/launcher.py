"""evrr_launch: start the jump pipeline's nodes as processes with the same parameters files
as launch/jump.launch.py, for machines without the `launch` package (PyPI has none).

Every child gets the network rule (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set).
If a node exits unexpectedly, the others are stopped and the exit code is non-zero.
Managed nodes (NodeSpec.lifecycle_goal: driver_node as its own process) start unconfigured
and are taken to their goal through the lifecycle services, as a controller spawner does
(evrr_drivers.lifecycle_spawner; --driver-state names the goal); a configure the node refuses
stops the run with the node's reason, exit 2, nothing enabled.
Stop order on Ctrl-C/SIGTERM: controller, driver (zero current, disable), then the monitor so
the bag holds the safe stop.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from evrr_msgs_py.ros_env import RosEnvironmentError, child_environment
from evrr_msgs_py.runtime import (
    EXIT_CONFIG_ERROR,
    EXIT_RUNTIME_ERROR,
    EXIT_WITH_PARENT_VAR,
    StopRequest,
)

from .bringup import (
    BACKEND_CHOICES,
    BACKEND_HELP,
    CLOCKS,
    CONFIG_DIR_HELP,
    DRIVER_STATES,
    OVERRIDE_NODES,
    PIPELINE_FORMS,
    NodeSpec,
    backend_refusal,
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


MAX_REPORTED_ERRORS = 3


def node_errors(text: str) -> list[str]:
    """The error messages in a node's output, whole: each 'error:' line with the indented
    lines that continue it (a refusal lists its problems as '  - ...' lines below its first)."""
    blocks: list[list[str]] = []
    open_block = False
    for line in text.splitlines():
        if line.startswith("error:"):
            blocks.append([line.rstrip()])
            open_block = True
        elif open_block and line[:1] in (" ", "\t") and line.strip():
            blocks[-1].append(line.rstrip())
        else:
            open_block = False
    return ["\n".join(b) for b in blocks]


def failure_report(node: RunningNode, note: str = "") -> str:
    """What to tell the user of a node that ended the run: how it exited, where its output is,
    and its own error messages in full (the last few), quoted from its log."""
    code = node.process.returncode
    how = f"exited with {code}"
    if code is not None and code < 0:  # Popen: -N = ended by signal N
        names = {s.value: s.name for s in signal.Signals}
        how = f"was killed by {names.get(-code, f'signal {-code}')}"
    lines: list[str] = []
    if node.log_path is None:
        where = "its output is above"
    else:
        where = f"log {node.log_path}"
        try:
            text = node.log_path.read_text(errors="replace")
        except OSError:
            text = ""
        said = node_errors(text)[-MAX_REPORTED_ERRORS:] or text.splitlines()[-1:]
        lines = ["  " + ln for block in said for ln in block.splitlines()]
    head = f"error: node '{node.spec.name}' {how}{note} ({where})"
    return "\n".join([head + (":" if lines else ""), *lines])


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
        self._domain_id = domain_id
        self.spawner = None  # a LifecycleSpawner while managed nodes run

    def start(self) -> None:
        managed = [s for s in self.specs if s.lifecycle_goal is not None]
        if managed:
            # Its clients before the servers' processes (lifecycle_spawner says why).
            from .lifecycle_spawner import LifecycleSpawner

            self.spawner = LifecycleSpawner([s.fqn for s in managed], self._domain_id)
        try:
            self._start_processes()
        except BaseException:
            if self.spawner is not None:
                self.spawner.close()
                self.spawner = None
            raise

    def _start_processes(self) -> None:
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
            # Its own process group: a terminal's Ctrl-C (or `timeout`, which signals a
            # group) reaches only us, and stop() takes the nodes down in STOP_ORDER; a node
            # hit directly could close the bag before the driver's safe stop is in it.
            # EXIT_WITH_PARENT ends a node whose launcher is killed outright.
            proc = subprocess.Popen(cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT
                                    if out is not None else None, process_group=0)
            self.nodes.append(RunningNode(spec, proc, log_path))

    def bring_up(self, stop_requested: Callable[[], bool]) -> tuple[int, str] | None:
        """Take each managed node to its lifecycle goal, in start order; (exit code, what to
        tell the user) when one fails (its process ended: failure_report), None when all are
        there or a stop was requested."""
        if self.spawner is None:
            return None
        for node in self.nodes:
            goal = node.spec.lifecycle_goal
            if goal is None:
                continue

            def keep_waiting() -> bool:  # while every node lives and no stop is asked
                return self.failed() is None and not stop_requested()

            failure = self.spawner.bring_to(node.spec.fqn, goal, keep_waiting)
            ended = self.failed()
            if ended is not None:
                return failure_exit_code(ended), failure_report(ended, "; stopped the others")
            if failure is not None:
                return failure.code, failure.message
            if stop_requested():
                return None
        return None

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
        if self.spawner is not None:
            self.spawner.close()
            self.spawner = None
        return codes


LAUNCH_EPILOG = """\
a jump: the controller waits in IDLE for commands on /evrr/jump_command (std_msgs/String):
  'position' enables the drive and moves the knee to q2_0, 'start' fires the burst once READY
  ('abort', 'reset' too). Without a ros2 CLI, let the controller do it by itself:
    evrr_launch --set jump_controller:auto_start=true
  (positions at the first motor state, jumps auto_start_delay = 1 s after READY). With ROS 2:
    ros2 topic pub --once -w 2 /evrr/jump_command std_msgs/msg/String "{data: position}"
    ros2 topic pub --once -w 2 /evrr/jump_command std_msgs/msg/String "{data: start}"
  evrr_jump does all of this in one command and prints the jump report.

exit codes:
  0  stopped by Ctrl-C/SIGTERM, every node ended cleanly
  1  a node failed at run time (its error is shown), or a node did not stop cleanly
  2  bad input, before anything is enabled: an option, a --set override, the params files
     or the environment, or a node refusing its configuration (its own error message is
     shown; with --pipeline processes also driver_node refusing the 'configure' this
     launcher asks of it)
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="evrr_launch",
        description="Start the jump pipeline with the same nodes and params files as "
        "jump.launch.py: the monitor\n(recording a bag) and jump_pipeline (driver_node and "
        "jump_controller composed in one process),\nor with --pipeline processes the monitor, "
        "driver_node and jump_controller as three processes.\nRuns until Ctrl-C/SIGTERM or "
        "until a node exits; the drive stays disabled until a jump is\ncommanded (below).",
        epilog=LAUNCH_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--backend", choices=BACKEND_CHOICES, default="sim", help=BACKEND_HELP)
    parser.add_argument("--pipeline", choices=PIPELINE_FORMS, default="composed",
                        help="composed: jump_controller stepped inside driver_node's 1 kHz "
                        "cycle, one process (jump_pipeline); processes: driver_node and "
                        "jump_controller as separate processes (default: %(default)s)")
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="realtime: the 1 kHz loop on the machine's clock; lockstep: "
                        "simulation time owned by the driver (simulated backends), every node "
                        "on use_sim_time; the clock starts once the monitor (and a separate "
                        "controller) are up (default: %(default)s)")
    parser.add_argument("--driver-state", choices=DRIVER_STATES, default="active",
                        help="lifecycle state to leave driver_node in: active; inactive "
                        "(configured, loop running, commands refused) or unconfigured, for a "
                        "lifecycle manager or the user (/driver_node/change_state) to take "
                        "on. --pipeline processes: the driver starts unconfigured and this "
                        "launcher configures (and activates) it through its lifecycle "
                        "services, as a controller spawner does; composed: the driver goes "
                        "there by itself (its autostart) (default: %(default)s)")
    parser.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                        help=CONFIG_DIR_HELP)
    parser.add_argument("--bag-dir", type=Path, default=None, metavar="DIR",
                        help="where the monitor records its bag; must not exist or be empty "
                        "(default: the monitor's bag_dir, '' in config/monitor.yaml: "
                        "runs/<UTC time>/bag under the current directory)")
    parser.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                        help="write each node's output to DIR/<node>.log (default: none, the "
                        "nodes print to this terminal)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="NODE:PARAM=VALUE",
                        help="parameter override on top of the params files, e.g. "
                             "jump_controller:auto_start=true (NODE: "
                             f"{', '.join(OVERRIDE_NODES)}); repeatable (default: none)")
    args = parser.parse_args(argv)
    try:
        extra = parse_overrides(args.overrides)
    except ValueError as exc:
        parser.error(str(exc))
    refusal = backend_refusal(args.backend, extra)
    if refusal:  # before any process starts: nothing has been enabled
        print(f"error: {refusal}", file=sys.stderr)
        return 2
    try:
        specs = jump_pipeline(args.config_dir or config_dir(), args.backend, args.bag_dir,
                              extra, form=args.pipeline, clock=args.clock,
                              driver_state=args.driver_state)
    except ValueError as exc:
        parser.error(str(exc))
    stop = StopRequest().install()  # a signal from here on: stop the nodes in order
    try:
        launcher = Launcher(specs, log_dir=args.log_dir)
        launcher.start()
    except (RosEnvironmentError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    brought = launcher.bring_up(stop.is_set)
    if brought is not None:  # a managed node refused its goal (or ended): nothing enabled
        launcher.stop()
        stop.ignore_further()
        print(brought[1], file=sys.stderr)
        return brought[0]
    if args.clock == "lockstep":
        print("[evrr_launch] lockstep clock: simulation time starts once every participant "
              "has sent its permit (the driver's log names any it still waits for)",
              file=sys.stderr, flush=True)
    failed = None
    while not stop.is_set():
        failed = launcher.failed()
        if failed is not None:
            break
        time.sleep(0.1)
    codes = launcher.stop()
    stop.ignore_further()
    if failed is not None:
        print(failure_report(failed, "; stopped the others"), file=sys.stderr)
        return failure_exit_code(failed)
    return 0 if all(c in (0, -signal.SIGINT) for c in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
