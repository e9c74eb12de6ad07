"""Pipeline benchmark: the whole jump pipeline at 1 kHz on the sim backend, composed vs.
separate processes, measured in the same run.

python -m tests.benchmarks.bench_pipeline [--seconds 10] [--out results/bench_pipeline.json]
    [--forms composed,processes] [--repeats 1] [--no-jump] [--domain N]
    [--set NODE:PARAM=VALUE ...] [--rt-threads PRIO] [--keep-work DIR]

Forms (evrr_drivers.bringup.jump_pipeline, the parameters files in config/ as shipped unless
--set): composed = `jump_pipeline` (driver_node + jump_controller stepped in the driver's
cycle) + `monitor`; processes = `driver_node` + `jump_controller` + `monitor`.
One form after the other (alternating order over --repeats), each: start the nodes, wait
until commands flow (the controller answers every state, 0 A when idle), the latched phase
and the monitor are up; then the measurement window: 'position' and the steady positioning
hold in READY (PD + gravity compensation at q2_0) until --seconds have passed, then 'start'
(the jump: burst, flight, landing, done) unless --no-jump, then 1.2 s of the landed hold so
every node publishes its /diagnostics once more. A fault in the window is recorded (with its
reason), reset and re-positioned; the window goes on (the time in each phase is reported).
At the end SIGINT to every node (controller, driver, monitor), SIGKILL of the process group
after 10 s; always, also on error, Ctrl-C or SIGTERM. A form whose nodes do not come up (or
die) is started again up to --attempts times.

Measured per form over the window (JSON: forms.<form>.*):
- latency_us: a probe node in this process subscribes /evrr/current_command raw with the
  middleware's message info; each command carries the stamp of the state it answers (the
  driver's cycle wake-up, system clock). command_publish = source timestamp - stamp (composed:
  the driver publishes the hook's command right after computing it in the cycle);
  command_arrival = the probe's receive timestamp - stamp (one DDS hop from the publisher, as
  the driver is in the processes form; includes the probe's own scheduling);
  state_to_command, the headline = when the command is at the driver: composed ->
  command_publish, processes -> command_arrival. n/median/p90/p99/p999/max/mean in us, also
  split by_segment before_jump / jump (burst..done).
- commands: the driver's /diagnostics counters differenced between its first and last
  status inside the window: cycles, on_time, late_applied, late_dropped, missing, superseded,
  ignored_safe_stop; missed = late + missing, missed_fraction = missed / cycles. probe: the
  stamp relation (fraction published / arrived within one period of their state) and the
  probe's coverage (commands received per driver cycle; it loses some when starved).
- loop: the driver's lateness p99 (median of its per-second values), lateness/work/period
  max, work p50, overruns, skipped cycles, safe stops in the window.
- recorder: messages_per_s from the monitor's bag_written counter over the window (or, when
  its diagnostics did not bound the window, over the whole closed bag: messages_per_s_source),
  dropped; bag: the closed bag's metadata.yaml (message count, duration, rate, per-topic
  counts).
- cpu: utime + stime (/proc/<pid>/stat) over the window per node process, in percent of one
  core, with its SCHED_FIFO thread count; the probe; the machine's busy share (/proc/stat)
  and what is left of it for other programs (the load from elsewhere).
- sequence: window, hold and jump seconds, jump_completed, faults (+ per minute),
  recoveries, phase_time_s, the phase transitions.
comparison: processes / composed ratios (latency median/p99, command publish median/p99,
pipeline CPU, recorder rate, loop lateness p99), missed fractions and fault rates side by
side. recommendation: fewer missed commands (to 0.1 %), then the lower state_to_command p99.

--rt-threads PRIO is an experiment: every SCHED_OTHER thread of the driver and controller
processes gets SCHED_FIFO PRIO (the driver's loop thread has its own priority, 50), to see
whether the loop's stalls under load come from a GIL holder preempted by other programs. The
driver now does this for its own process (driver_node executor_sched_priority, 40 as shipped;
compare with --set driver_node:executor_sched_priority=0); the flag still reaches the
separate-process controller.

Network rule: every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the benchmark's
own ROS_DOMAIN_ID (--domain, default $EVRR_BENCH_DOMAIN_ID or 180).
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import math
import os
import platform
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from evrr_drivers.launcher import STOP_ORDER
from evrr_msgs_py.stamps import header_stamp_ns

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tests.benchmarks.cli_types import (  # noqa: E402
    domain_id,
    float_range,
    int_range,
    positive_float,
    sched_priority,
)
from tests.support.ros_processes import NodeProcess, ros_env  # noqa: E402

FORMS = ("composed", "processes")
BASELINE_FORM = "composed"
DEFAULT_DOMAIN = 180
PERIOD_NS = 1_000_000  # the driver's control_rate_hz in config/driver.yaml
TAIL_S = 1.2  # after the jump: one more /diagnostics from every node
DIAG_WAIT_S = 5.0  # longest extension of the window until two statuses of each node are in
RT_PATH_NODES = ("jump_pipeline", "driver_node", "jump_controller")  # --rt-threads targets
DRIVER_LOOP_DIAG = "evrr/driver_loop"
DRIVER_WATCHDOG_DIAG = "evrr/driver_watchdog"
MONITOR_DIAG = "evrr/monitor"
DRIVER_COUNTERS = ("cycles_total", "commands_on_time", "commands_late", "commands_late_applied",
                   "commands_late_dropped", "commands_missing", "commands_superseded",
                   "commands_ignored_safe_stop", "overruns", "skipped_cycles")
MONITOR_COUNTERS = ("bag_written", "bag_received", "bag_dropped")
_CLK_TCK = os.sysconf("SC_CLK_TCK")


class BenchError(RuntimeError):
    """A form could not be measured (nodes did not come up, positioning failed, ...)."""


# --------------------------------------------------------------------------- /proc readers
def process_cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads) in seconds; None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # fields from 3 (state) on
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14, 15


def fifo_threads(pid: int) -> int:
    """Threads of the process running SCHED_FIFO (policy field 41 == 1)."""
    count = 0
    with contextlib.suppress(OSError):
        for task in Path(f"/proc/{pid}/task").iterdir():
            with contextlib.suppress(OSError, IndexError, ValueError):
                text = (task / "stat").read_text()
                if int(text[text.rindex(")") + 2:].split()[38]) == 1:
                    count += 1
    return count


def system_cpu() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs from /proc/stat."""
    parts = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = parts[3] + (parts[4] if len(parts) > 4 else 0)
    total = sum(parts[:8])
    return float(total - idle), float(total)


# --------------------------------------------------------------------------- the probe node
@dataclass
class DiagSample:
    recv_ns: int
    stamp_ns: int
    values: dict[str, str]


class Probe:
    """rclpy on its own Context in this process: sends jump commands, records the state and
    command streams (stamp, source timestamp, receive timestamp), the phases and the nodes'
    /diagnostics."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from evrr_msgs_py import topics

        self.topics = topics
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("bench_pipeline_probe", context=self.context)
        self.commands: list[tuple[int, int, int]] = []  # (stamp, source ts, receive ts)
        self.phases: list[tuple[int, Any]] = []  # (time.time_ns(), PhaseTransition)
        self.diags: dict[str, list[DiagSample]] = {DRIVER_LOOP_DIAG: [], MONITOR_DIAG: [],
                                                   DRIVER_WATCHDOG_DIAG: []}
        self.cond = threading.Condition()
        n = self.node
        t = topics
        n.create_subscription(t.CURRENT_COMMAND.msg_type, t.CURRENT_COMMAND.name,
                              self._stream_cb(self.commands), t.CURRENT_COMMAND.qos, raw=True)
        n.create_subscription(t.JUMP_PHASE.msg_type, t.JUMP_PHASE.name, self._on_phase,
                              t.JUMP_PHASE.qos)
        n.create_subscription(t.DIAGNOSTICS.msg_type, t.DIAGNOSTICS.name, self._on_diag,
                              t.DIAGNOSTICS.qos)
        self.cmd_pub = n.create_publisher(t.JUMP_COMMAND.msg_type, t.JUMP_COMMAND.name,
                                          t.JUMP_COMMAND.qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self._spinner = threading.Thread(target=self._spin, name="probe-spin", daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        with contextlib.suppress(Exception):  # context shut down under us at close()
            self.executor.spin()

    @staticmethod
    def _stream_cb(store: list) -> Callable[[bytes, dict], None]:
        append = store.append

        def on_raw(data: bytes, info: dict) -> None:  # (bytes, rmw message info)
            append((header_stamp_ns(data), int(info["source_timestamp"]),
                    int(info["received_timestamp"])))
        return on_raw

    def _on_phase(self, msg) -> None:
        from evrr_msgs_py import PhaseTransition

        with self.cond:
            self.phases.append((time.time_ns(), PhaseTransition.from_msg(msg)))
            self.cond.notify_all()

    def _on_diag(self, msg) -> None:
        now = time.time_ns()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.cond:
            for status in msg.status:
                store = self.diags.get(status.name)
                if store is not None:
                    store.append(DiagSample(now, stamp, {kv.key: kv.value for kv in status.values}))
            self.cond.notify_all()

    @property
    def phase(self):
        return self.phases[-1][1].phase if self.phases else None

    def send(self, kind) -> None:
        from evrr_msgs_py import JumpCommand

        self.cmd_pub.publish(JumpCommand(kind).to_msg())

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float,
                 alive: Callable[[], bool] = lambda: True) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or not alive():
                    return predicate()
                self.cond.wait(min(left, 0.05))
        return True

    def counts(self, topic: str) -> tuple[int, int]:
        return self.node.count_publishers(topic), self.node.count_subscribers(topic)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self._spinner.join(timeout=5.0)
        self.node.destroy_node()
        self.context.try_shutdown()


# --------------------------------------------------------------------------- the nodes
class Pipeline:
    """The form's node processes (own session each), stopped in the launcher's order."""

    def __init__(self, form: str, domain_id: int, work: Path,
                 extra: dict[str, dict[str, str]] | None = None) -> None:
        from evrr_drivers.bringup import config_dir, jump_pipeline, resolve_executable

        self.form = form
        self.bag_dir = work / "bag"
        self.specs = jump_pipeline(config_dir(), "sim", self.bag_dir, extra=extra,
                                   form=form)
        self.env = ros_env(domain_id)
        self.procs: dict[str, NodeProcess] = {}
        self._resolve = resolve_executable
        self.work = work
        self.domain_id = domain_id

    def start(self) -> None:
        # A managed driver (form processes) starts unconfigured: configure and activate it as
        # the launchers do (clients first, then the processes, then the calls).
        managed = [s for s in self.specs if s.lifecycle_goal is not None]
        spawner = None
        if managed:
            from evrr_drivers.lifecycle_spawner import LifecycleSpawner

            spawner = LifecycleSpawner([s.fqn for s in managed], self.domain_id)
        try:
            for spec in self.specs:
                argv = [self._resolve(spec.package, spec.executable), *spec.ros_args()]
                proc = NodeProcess(argv, None, self.work / "logs" / f"{spec.name}.log",
                                   env=self.env, cwd=self.work)
                self.procs[spec.name] = proc
                _LIVE.add(proc)
                proc.start()
            for spec in managed:
                failure = spawner.bring_to(spec.fqn, spec.lifecycle_goal,
                                           lambda: self.failed() is None)
                if failure is not None:
                    raise RuntimeError(failure.message)
        finally:
            if spawner is not None:
                spawner.close()

    def failed(self) -> str | None:
        for name, proc in self.procs.items():
            if proc.proc is not None and proc.proc.poll() is not None:
                return f"{name} exited with {proc.proc.returncode}"
        return None

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self.procs.items()}

    def stop(self) -> dict[str, int | None]:
        order = [n for n in STOP_ORDER if n in self.procs]
        order += [n for n in self.procs if n not in order]
        codes: dict[str, int | None] = {}
        for name in order:
            proc = self.procs[name]
            if proc.proc is None:
                continue
            try:
                codes[name] = proc.stop(signal.SIGINT, timeout=10.0)
            finally:
                _kill_group(proc)
                _LIVE.discard(proc)
        return codes

    def log_tail(self, lines: int = 8) -> dict[str, str]:
        return {n: "\n".join(p.output().splitlines()[-lines:]) for n, p in self.procs.items()}


_LIVE: set[NodeProcess] = set()


def _kill_group(proc: NodeProcess) -> None:
    """SIGKILL whatever is left of the process group we started (its own session)."""
    if proc.proc is None:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.proc.pid, signal.SIGKILL)
    with contextlib.suppress(Exception):
        proc.proc.wait(timeout=5.0)


@atexit.register
def _kill_leftovers() -> None:
    for proc in list(_LIVE):
        _kill_group(proc)
        _LIVE.discard(proc)


# --------------------------------------------------------------------------- one form, one run
@dataclass
class RunData:
    form: str
    ok: bool = False
    error: str | None = None
    profile: str = ""
    rt_threads_set: dict[str, int] = field(default_factory=dict)
    failed_attempts: list[str] = field(default_factory=list)  # earlier runs' errors
    window_wall_ns: tuple[int, int] = (0, 0)
    hold_s: float = 0.0
    jump_s: float | None = None
    jump_completed: bool = False
    faults: list[str] = field(default_factory=list)
    recoveries: int = 0
    phases: list[str] = field(default_factory=list)
    transitions: list[tuple[int, str]] = field(default_factory=list)  # (stamp, new phase)
    burst_stamp_ns: int | None = None
    end_stamp_ns: int | None = None
    commands: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))
    driver_diags: list[DiagSample] = field(default_factory=list)
    watchdog_diags: list[DiagSample] = field(default_factory=list)
    monitor_diags: list[DiagSample] = field(default_factory=list)
    cpu_s: dict[str, float] = field(default_factory=dict)
    fifo_threads: dict[str, int] = field(default_factory=dict)
    probe_cpu_s: float = 0.0
    system_busy: float = 0.0
    system_total: float = 0.0
    window_s: float = 0.0
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    bag: dict[str, Any] | None = None
    bag_state_stamps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    logs: dict[str, str] = field(default_factory=dict)


def run_form(form: str, args: argparse.Namespace, work: Path,
             extra: dict[str, dict[str, str]]) -> RunData:
    from evrr_msgs_py import JumpCommandKind, JumpPhase

    data = RunData(form)
    pipeline = Pipeline(form, args.domain, work, extra)
    probe: Probe | None = None
    try:
        probe = Probe(args.domain)
        pipeline.start()

        def alive() -> bool:
            return pipeline.failed() is None

        # Up: the state stream flows and is answered (the controller answers every state,
        # 0 A while idle), the controller latched its phase, the monitor publishes, and every
        # subscriber of the state (the monitor, the controller as a process) matched.
        t = probe.topics
        state_subs = 2 if form == "processes" else 1

        def up() -> bool:
            return (len(probe.commands) > 0 and probe.counts(t.MOTOR_STATE.name)[0] > 0
                    and probe.phase is not None
                    and probe.counts(t.KNEE_STATE.name)[0] > 0
                    and probe.counts(t.MOTOR_STATE.name)[1] >= state_subs)

        if not probe.wait_for(up, args.startup_timeout, alive):
            why = pipeline.failed() or (f"commands {len(probe.commands)}, "
                                        f"phase {probe.phase}")
            raise BenchError(f"pipeline did not come up in {args.startup_timeout:g} s ({why})")
        time.sleep(0.5)  # endpoint matching settles after discovery
        if args.rt_threads:
            # What driver_node's executor_sched_priority does for its own process, applied
            # from outside to every SCHED_OTHER thread of the driver and controller processes.
            from evrr_msgs_py.sched import raise_threads

            pids = pipeline.pids()
            data.rt_threads_set = {n: len(raise_threads(args.rt_threads, pids[n])[0])
                                   for n in RT_PATH_NODES if n in pids}

        # ---- the window: 'position', hold in READY; a fault is recorded, reset, re-positioned
        cpu0 = {n: process_cpu_s(pid) for n, pid in pipeline.pids().items()}
        probe0 = _own_cpu_s()
        sys0 = system_cpu()
        t0_wall, t0 = time.time_ns(), time.monotonic()
        hold_end = t0 + args.seconds
        n_phases = len(probe.phases)
        probe.send(JumpCommandKind.POSITION)
        while time.monotonic() < hold_end:
            probe.wait_for(lambda seen=n_phases: len(probe.phases) > seen,
                           hold_end - time.monotonic(), alive)
            if not alive():
                raise BenchError(f"node died in the window: {pipeline.failed()}")
            for _, tr in probe.phases[n_phases:]:
                if tr.phase is JumpPhase.FAULT:
                    data.faults.append(f"{tr.previous.value}: {tr.reason}")
            n_phases = len(probe.phases)
            if probe.phase is JumpPhase.FAULT and hold_end - time.monotonic() > 0.5:
                data.recoveries += 1
                time.sleep(0.2)
                probe.send(JumpCommandKind.RESET)
                probe.wait_for(lambda: probe.phase is JumpPhase.IDLE,
                               max(0.0, min(2.0, hold_end - time.monotonic())), alive)
                time.sleep(0.2)  # the drive's disable / fault reset takes effect
                if probe.phase is JumpPhase.IDLE:
                    probe.send(JumpCommandKind.POSITION)
        data.hold_s = time.monotonic() - t0
        if args.jump and probe.phase is not JumpPhase.READY:
            data.faults.append(f"jump: not started, phase {probe.phase} at the end of the hold")
        if args.jump and probe.phase is JumpPhase.READY:
            t_jump = time.monotonic()
            probe.send(JumpCommandKind.START)
            probe.wait_for(lambda: probe.phase in (JumpPhase.DONE, JumpPhase.FAULT),
                           args.jump_timeout, alive)
            data.jump_s = time.monotonic() - t_jump
            data.jump_completed = probe.phase is JumpPhase.DONE
            if probe.phase is JumpPhase.FAULT:
                data.faults.append(f"jump: {probe.phases[-1][1].reason}")
            elif not data.jump_completed:
                data.faults.append(f"jump: not done after {args.jump_timeout:g} s "
                                   f"(phase {probe.phase})")
        time.sleep(TAIL_S)

        def diags_in_window() -> bool:  # two of each node's statuses bound the counters
            return all(sum(d.recv_ns >= t0_wall for d in probe.diags[name]) >= 2
                       for name in (DRIVER_LOOP_DIAG, MONITOR_DIAG))

        probe.wait_for(diags_in_window, DIAG_WAIT_S, alive)
        t1_wall = time.time_ns()
        data.window_s = time.monotonic() - t0
        cpu1 = {n: process_cpu_s(pid) for n, pid in pipeline.pids().items()}
        data.probe_cpu_s = _own_cpu_s() - probe0
        sys1 = system_cpu()
        data.fifo_threads = {n: fifo_threads(pid) for n, pid in pipeline.pids().items()}
        data.system_busy, data.system_total = sys1[0] - sys0[0], sys1[1] - sys0[1]
        for name in cpu0:
            if cpu0[name] is not None and cpu1[name] is not None:
                data.cpu_s[name] = cpu1[name] - cpu0[name]
        data.window_wall_ns = (t0_wall, t1_wall)
        with probe.cond:
            transitions = [tr for _, tr in probe.phases]
            data.phases = [f"{tr.previous.value}->{tr.phase.value}" for tr in transitions]
            data.transitions = [(tr.stamp_ns, tr.phase.value) for tr in transitions]
            burst = [tr.stamp_ns for tr in transitions if tr.phase is JumpPhase.BURST]
            ends = [tr.stamp_ns for tr in transitions
                    if tr.phase in (JumpPhase.DONE, JumpPhase.FAULT) and burst
                    and tr.stamp_ns >= burst[-1]]
            data.burst_stamp_ns = burst[-1] if burst else None
            data.end_stamp_ns = ends[0] if ends else None
            data.driver_diags = list(probe.diags[DRIVER_LOOP_DIAG])
            data.watchdog_diags = list(probe.diags[DRIVER_WATCHDOG_DIAG])
            data.monitor_diags = list(probe.diags[MONITOR_DIAG])
        data.commands = np.asarray(probe.commands, dtype=np.int64).reshape(-1, 3)
        data.ok = True
    except BenchError as exc:
        data.error = str(exc)
    finally:
        if probe is not None:
            with contextlib.suppress(Exception):
                probe.close()
        data.exit_codes = pipeline.stop()
        data.logs = pipeline.log_tail() if not data.ok else {}
    data.bag = read_bag_metadata(pipeline.bag_dir)
    data.bag_state_stamps = read_bag_stamps(pipeline.bag_dir, "/evrr/motor_state")
    return data


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def read_bag_stamps(bag_dir: Path, topic: str) -> np.ndarray:
    """header stamps of one topic's messages in the closed bag (sorted)."""
    from mcap.reader import make_reader

    stamps: list[int] = []
    for path in sorted(bag_dir.glob("*.mcap")):
        try:
            with open(path, "rb") as f:
                for _, _, message in make_reader(f).iter_messages(topics=[topic]):
                    stamps.append(header_stamp_ns(message.data))
        except Exception:  # a bag the monitor could not close: count what was readable
            continue
    return np.sort(np.asarray(stamps, dtype=np.int64))


def read_bag_metadata(bag_dir: Path) -> dict[str, Any] | None:
    meta = bag_dir / "metadata.yaml"
    if not meta.is_file():
        return None
    info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    duration_s = info["duration"]["nanoseconds"] / 1e9
    topics = {t["topic_metadata"]["name"]: int(t["message_count"])
              for t in info.get("topics_with_message_count", [])}
    count = int(info["message_count"])
    return {"message_count": count, "duration_s": duration_s,
            "messages_per_s": count / duration_s if duration_s > 0 else None, "topics": topics}


# --------------------------------------------------------------------------- summaries
def percentiles_us(values_ns: Iterable[float]) -> dict[str, float | int | None]:
    v = np.asarray(list(values_ns) if not isinstance(values_ns, np.ndarray) else values_ns,
                   dtype=float) / 1e3
    if v.size == 0:
        return {"n": 0, "median": None, "p90": None, "p99": None, "p999": None, "max": None,
                "mean": None}
    p50, p90, p99, p999 = np.percentile(v, [50, 90, 99, 99.9])
    return {"n": int(v.size), "median": float(p50), "p90": float(p90), "p99": float(p99),
            "p999": float(p999), "max": float(v.max()), "mean": float(v.mean())}


def latency_samples(run: RunData) -> dict[str, np.ndarray]:
    """Per command answering a state of the window (its stamp): latencies in ns."""
    t0, t1 = run.window_wall_ns
    c = run.commands
    c = c[(c[:, 0] >= t0) & (c[:, 0] <= t1)]
    out = {"stamp": c[:, 0], "command_publish": c[:, 1] - c[:, 0],
           "command_arrival": c[:, 2] - c[:, 0]}
    out["state_to_command"] = (out["command_publish"] if run.form == "composed"
                               else out["command_arrival"])
    return out


def _diag_window(samples: list[DiagSample], run: RunData) -> tuple[DiagSample, DiagSample] | None:
    t0, t1 = run.window_wall_ns
    inside = [d for d in samples if t0 <= d.recv_ns <= t1]
    return (inside[0], inside[-1]) if len(inside) >= 2 else None


def _num(values: dict[str, str], key: str) -> float:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return math.nan


def driver_counters(run: RunData) -> dict[str, Any] | None:
    window = _diag_window(run.driver_diags, run)
    if window is None:
        return None
    a, b = window
    d = {k: int(_num(b.values, k) - _num(a.values, k)) for k in DRIVER_COUNTERS
         if math.isfinite(_num(b.values, k) - _num(a.values, k))}
    inside = [s for s in run.driver_diags if a.recv_ns <= s.recv_ns <= b.recv_ns][1:]
    d["diag_window_s"] = (b.stamp_ns - a.stamp_ns) / 1e9
    c = run.commands[:, 0]
    d["probe_commands_in_diag_window"] = int(((c > a.stamp_ns) & (c <= b.stamp_ns)).sum())
    bag = run.bag_state_stamps
    in_window = bag[(bag > a.stamp_ns) & (bag <= b.stamp_ns)]
    d["bag_states_in_diag_window"] = int(in_window.size)
    d["bag_state_max_gap_ms"] = (float(np.diff(in_window).max()) / 1e6 if in_window.size > 1
                                 else None)
    d["lateness_p99_us_median"] = float(np.median([_num(s.values, "lateness_p99_us")
                                                   for s in inside]))
    d["lateness_max_us"] = float(max(_num(s.values, "lateness_max_us") for s in inside))
    d["work_p50_us_median"] = float(np.median([_num(s.values, "work_p50_us") for s in inside]))
    d["work_max_us"] = float(max(_num(s.values, "work_max_us") for s in inside))
    d["period_max_us"] = float(max(_num(s.values, "period_max_us") for s in inside))
    wd = [s for s in run.watchdog_diags if a.recv_ns <= s.recv_ns <= b.recv_ns]
    d["safe_stops"] = (int(_num(wd[-1].values, "safe_stops") - _num(wd[0].values, "safe_stops"))
                       if len(wd) >= 2 else 0)
    return d


def monitor_counters(run: RunData) -> dict[str, Any] | None:
    window = _diag_window(run.monitor_diags, run)
    if window is None:
        return None
    a, b = window
    dt = (b.stamp_ns - a.stamp_ns) / 1e9
    delta = {k: _num(b.values, k) - _num(a.values, k) for k in MONITOR_COUNTERS}
    return {"diag_window_s": dt,
            "bag_written_per_s": delta["bag_written"] / dt if dt > 0 else None,
            "bag_received_per_s": delta["bag_received"] / dt if dt > 0 else None,
            "bag_written": int(delta["bag_written"]), "bag_dropped": int(delta["bag_dropped"])}


def summarise_form(runs: list[RunData]) -> dict[str, Any]:
    good = [r for r in runs if r.ok]
    doc: dict[str, Any] = {"ok": bool(good) and len(good) == len(runs),
                           "errors": [r.error for r in runs if r.error],
                           "runs": len(runs),
                           "profile": [r.profile for r in runs],
                           "rt_threads_set": [r.rt_threads_set for r in runs],
                           "failed_attempts": [e for r in runs for e in r.failed_attempts]}
    if not good:
        doc["logs"] = [r.logs for r in runs]
        return doc
    lat = [latency_samples(r) for r in good]

    def pooled(key: str, mask: Callable[[dict, RunData], np.ndarray] | None = None) -> np.ndarray:
        parts = [s[key][mask(s, r)] if mask else s[key] for s, r in zip(lat, good, strict=True)]
        return np.concatenate(parts) if parts else np.zeros(0)

    def in_jump(s: dict, r: RunData) -> np.ndarray:
        lo = r.burst_stamp_ns if r.burst_stamp_ns is not None else np.iinfo(np.int64).max
        hi = r.end_stamp_ns if r.end_stamp_ns is not None else np.iinfo(np.int64).max
        return (s["stamp"] >= lo) & (s["stamp"] <= hi)

    def in_hold(s: dict, r: RunData) -> np.ndarray:
        lo = r.burst_stamp_ns if r.burst_stamp_ns is not None else np.iinfo(np.int64).max
        return s["stamp"] < lo

    kinds = ("state_to_command", "command_publish", "command_arrival")
    doc["latency_us"] = {k: percentiles_us(pooled(k)) for k in kinds}
    doc["latency_us"]["by_segment"] = {
        "before_jump": percentiles_us(pooled("state_to_command", in_hold)),
        "jump": percentiles_us(pooled("state_to_command", in_jump)),
    }
    publish, arrival = pooled("command_publish"), pooled("command_arrival")
    stamps = pooled("stamp")
    n = max(1, publish.size)
    # The stamp relation: a command answers the state whose stamp it carries and is applied
    # at the next cycle, so it must be out (composed: computed) within one period of it.
    probe_view = {
        "commands_received": int(publish.size),
        "duplicate_stamps": int(publish.size - np.unique(stamps).size),
        "published_within_one_period_fraction": float((publish < PERIOD_NS).sum() / n),
        "arrived_within_one_period_fraction": float((arrival < PERIOD_NS).sum() / n),
    }
    counters = [c for c in (driver_counters(r) for r in good) if c is not None]
    commands: dict[str, Any] = {"probe": probe_view}
    loop: dict[str, Any] = {}
    bag_cover: dict[str, Any] = {}
    if counters:
        total = {k: sum(c.get(k, 0) for c in counters) for k in DRIVER_COUNTERS}
        cycles = max(1, total["cycles_total"])
        missed = total["commands_late"] + total["commands_missing"]
        commands.update({
            "cycles": total["cycles_total"], "on_time": total["commands_on_time"],
            "late_applied": total["commands_late_applied"],
            "late_dropped": total["commands_late_dropped"], "missing": total["commands_missing"],
            "superseded": total["commands_superseded"],
            "ignored_safe_stop": total["commands_ignored_safe_stop"],
            "missed": missed, "missed_fraction": missed / cycles,
            "diag_window_s": sum(c["diag_window_s"] for c in counters),
        })
        # The probe misses commands when it is starved (reliable, keep last 100).
        probe_view["received_per_driver_cycle"] = sum(
            c["probe_commands_in_diag_window"] for c in counters) / cycles
        bag_cover = {
            "motor_states_recorded_per_driver_cycle": sum(
                c["bag_states_in_diag_window"] for c in counters) / cycles,
            "motor_state_max_gap_ms": max((c["bag_state_max_gap_ms"] for c in counters
                                           if c["bag_state_max_gap_ms"] is not None),
                                          default=None),
        }
        loop = {
            "lateness_p99_us_median": float(np.median([c["lateness_p99_us_median"]
                                                       for c in counters])),
            "lateness_max_us": max(c["lateness_max_us"] for c in counters),
            "work_p50_us_median": float(np.median([c["work_p50_us_median"] for c in counters])),
            "work_max_us": max(c["work_max_us"] for c in counters),
            "period_max_us": max(c["period_max_us"] for c in counters),
            "overruns": total["overruns"], "skipped_cycles": total["skipped_cycles"],
            "safe_stops": sum(c["safe_stops"] for c in counters),
        }
    doc["commands"] = commands
    doc["loop"] = loop
    mons = [m for m in (monitor_counters(r) for r in good) if m is not None]
    recorder: dict[str, Any] = {"messages_per_s": None}
    if mons:
        dt = sum(m["diag_window_s"] for m in mons)
        written = sum(m["bag_written"] for m in mons)
        recorder = {
            "messages_per_s": written / dt if dt > 0 else None,
            # bag_received: what came through the recorder's own subscriptions (the topics
            # the monitor does not subscribe itself), a part of messages_per_s
            "recorder_subscriptions_per_s": float(np.mean([m["bag_received_per_s"]
                                                           for m in mons])),
            "written": written, "dropped": sum(m["bag_dropped"] for m in mons),
            "diag_window_s": dt,
        }
    recorder["messages_per_s_source"] = "monitor_diagnostics"
    bags = [r.bag for r in good if r.bag]
    if bags:
        recorder["bag"] = bags[-1]  # the last run's closed bag (whole recording)
        if recorder["messages_per_s"] is None:
            # The monitor's diagnostics did not bound the window (a short one on a loaded
            # machine): the rate over the whole closed bag instead.
            recorder["messages_per_s"] = bags[-1].get("messages_per_s")
            recorder["messages_per_s_source"] = "bag"
    recorder.update(bag_cover)
    doc["recorder"] = recorder
    window_s = sum(r.window_s for r in good)
    per_node: dict[str, Any] = {}
    for name in good[0].cpu_s:
        cpu = sum(r.cpu_s.get(name, 0.0) for r in good)
        per_node[name] = {"cpu_s": cpu, "percent_of_one_core": 100.0 * cpu / window_s,
                          "sched_fifo_threads": good[-1].fifo_threads.get(name, 0)}
    busy = sum(r.system_busy for r in good)
    total_j = sum(r.system_total for r in good)
    pipeline_pct = sum(v["percent_of_one_core"] for v in per_node.values())
    probe_pct = 100.0 * sum(r.probe_cpu_s for r in good) / window_s
    machine_pct = 100.0 * (os.cpu_count() or 1) * busy / total_j if total_j else None
    doc["cpu"] = {
        "per_node": per_node,
        "pipeline_percent_of_one_core": pipeline_pct,
        "probe_percent_of_one_core": probe_pct,
        "machine_busy_percent_of_one_core": machine_pct,
        "others_percent_of_one_core": (machine_pct - pipeline_pct - probe_pct
                                       if machine_pct is not None else None),
        "cores": os.cpu_count(),
    }
    doc["sequence"] = {
        "window_s": window_s, "hold_s": sum(r.hold_s for r in good),
        "jump_s": [r.jump_s for r in good], "jump_completed": [r.jump_completed for r in good],
        "faults": [f for r in good for f in r.faults],
        "recoveries": sum(r.recoveries for r in good),
        "faults_per_minute": 60.0 * sum(len(r.faults) for r in good) / window_s,
        "phase_time_s": _sum_dicts(phase_times_s(r) for r in good),
        "phases": good[-1].phases,
    }
    doc["exit_codes"] = [r.exit_codes for r in runs]
    doc["per_repeat"] = [_headline(r, s) for r, s in zip(good, lat, strict=True)]
    return doc


def _sum_dicts(dicts: Iterable[dict[str, float]]) -> dict[str, float]:
    total: dict[str, float] = {}
    for d in dicts:
        for k, v in d.items():
            total[k] = total.get(k, 0.0) + v
    return total


def phase_times_s(run: RunData) -> dict[str, float]:
    """Seconds of the window spent in each controller phase (from the transitions' stamps)."""
    t0, t1 = run.window_wall_ns
    trs = sorted(run.transitions)
    out: dict[str, float] = {}
    current = "unknown"
    cursor = t0
    for stamp, phase in trs:
        if stamp > t0:
            end = min(stamp, t1)
            if end > cursor:
                out[current] = out.get(current, 0.0) + (end - cursor) / 1e9
                cursor = end
        current = phase
    if t1 > cursor:
        out[current] = out.get(current, 0.0) + (t1 - cursor) / 1e9
    return out


def _headline(run: RunData, lat: dict[str, np.ndarray]) -> dict[str, Any]:
    p = percentiles_us(lat["state_to_command"])
    c = driver_counters(run) or {}
    cycles = max(1, c.get("cycles_total", 0))
    return {"latency_median_us": p["median"], "latency_p99_us": p["p99"],
            "missed_fraction": (c.get("commands_late", 0) + c.get("commands_missing", 0)) / cycles
            if c else None, "faults": len(run.faults)}


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return None
    return a / b


def compare(forms: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """processes / composed ratios, and the recommended form."""
    comp, proc = forms.get("composed", {}), forms.get("processes", {})
    if not (comp.get("latency_us") and proc.get("latency_us")):
        ok = [f for f, d in forms.items() if d.get("latency_us")]
        return ({"note": "both forms are needed for ratios"},
                {"form": ok[0] if len(ok) == 1 else None,
                 "why": "only one form measured" if ok else "no form measured"})

    def get(d: dict, *path: str) -> Any:
        for p in path:
            d = d.get(p, {}) if isinstance(d, dict) else {}
        return d if not isinstance(d, dict) else None

    c_missed = get(comp, "commands", "missed_fraction")
    p_missed = get(proc, "commands", "missed_fraction")
    ratios = {
        "baseline": BASELINE_FORM,
        "definition": "processes / composed (> 1: the separate processes are worse, or use "
                      "more, by that factor)",
        "latency_median": _ratio(get(proc, "latency_us", "state_to_command", "median"),
                                 get(comp, "latency_us", "state_to_command", "median")),
        "latency_p99": _ratio(get(proc, "latency_us", "state_to_command", "p99"),
                              get(comp, "latency_us", "state_to_command", "p99")),
        # Publish side only (source timestamps, not affected by the probe's own scheduling):
        # a lower bound of the processes form's disadvantage (its second hop left out).
        "command_publish_median": _ratio(get(proc, "latency_us", "command_publish", "median"),
                                         get(comp, "latency_us", "command_publish", "median")),
        "command_publish_p99": _ratio(get(proc, "latency_us", "command_publish", "p99"),
                                      get(comp, "latency_us", "command_publish", "p99")),
        "missed_fraction": {"composed": c_missed, "processes": p_missed,
                            "ratio": _ratio(p_missed, c_missed)},
        "pipeline_cpu": _ratio(get(proc, "cpu", "pipeline_percent_of_one_core"),
                               get(comp, "cpu", "pipeline_percent_of_one_core")),
        "recorder_messages_per_s": _ratio(get(proc, "recorder", "messages_per_s"),
                                          get(comp, "recorder", "messages_per_s")),
        "faults_per_minute": {"composed": get(comp, "sequence", "faults_per_minute"),
                              "processes": get(proc, "sequence", "faults_per_minute")},
        "loop_lateness_p99": _ratio(get(proc, "loop", "lateness_p99_us_median"),
                                    get(comp, "loop", "lateness_p99_us_median")),
    }
    # Fewer missed commands first (to 0.1 %), then the lower p99 state -> command latency;
    # faults are reported beside (a stalled driver loop faults both forms alike).
    key = {f: (round(get(forms[f], "commands", "missed_fraction") or 0.0, 3),
               get(forms[f], "latency_us", "state_to_command", "p99") or math.inf,
               get(forms[f], "sequence", "faults_per_minute") or 0.0)
           for f in ("composed", "processes")}
    best = min(key, key=key.get)
    other = "processes" if best == "composed" else "composed"
    def p99(form: str) -> str:  # inf: the probe received no command of that form
        return f"{key[form][1]:.0f} us" if math.isfinite(key[form][1]) else "not measured"

    why = (f"{best} vs {other}: missed commands {100 * key[best][0]:.3g} % vs "
           f"{100 * key[other][0]:.3g} %; state->command p99 {p99(best)} vs {p99(other)}; "
           f"faults {key[best][2]:.3g} vs {key[other][2]:.3g} per minute")
    return ratios, {"form": best, "why": why}


# --------------------------------------------------------------------------- main
def _json_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return _json_safe(float(obj))
    return obj


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench_pipeline.json"))
    p.add_argument("--seconds", type=float_range(0.2, 3600.0), default=10.0,
                   help="steady positioning hold in READY before the jump (window length)")
    p.add_argument("--forms", default=",".join(FORMS),
                   help=f"comma-separated subset of {', '.join(FORMS)}")
    p.add_argument("--repeats", type=int_range(1, 20), default=1,
                   help="alternating runs per form")
    p.add_argument("--no-jump", dest="jump", action="store_false",
                   help="hold only: no 'start' at the end of the window")
    p.add_argument("--domain", type=domain_id(),
                   default=int(os.environ.get("EVRR_BENCH_DOMAIN_ID", DEFAULT_DOMAIN)))
    p.add_argument("--startup-timeout", type=positive_float(), default=30.0,
                   help=argparse.SUPPRESS)
    p.add_argument("--position-timeout", type=positive_float(), default=20.0,
                   help=argparse.SUPPRESS)
    p.add_argument("--jump-timeout", type=positive_float(), default=10.0, help=argparse.SUPPRESS)
    p.add_argument("--attempts", type=int_range(1, 10), default=2,
                   help="starts of a form whose nodes do not come up (or die) before giving up")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="NODE:PARAM=VALUE",
                   help="parameter override for both forms, e.g. driver_node:watchdog_ms=20 "
                        "(default: the parameters files as shipped)")
    p.add_argument("--rt-threads", type=sched_priority(), default=0, metavar="PRIO",
                   help="experiment: give every other thread of the driver and controller "
                        "processes SCHED_FIFO PRIO (below the loop's) once they are up; 0: off")
    p.add_argument("--keep-work", type=Path, default=None,
                   help="keep logs and bags under this directory (default: a temporary one)")
    args = p.parse_args(argv)
    args.form_list = [f.strip() for f in args.forms.split(",") if f.strip()]
    bad = [f for f in args.form_list if f not in FORMS]
    if bad or not args.form_list:
        p.error(f"--forms {args.forms!r}: allowed a comma-separated subset of {', '.join(FORMS)}")
    from evrr_drivers.bringup import parse_overrides

    try:
        args.extra = parse_overrides(args.overrides)
    except ValueError as exc:
        p.error(str(exc))
    return args


def profile(args: argparse.Namespace) -> tuple[str, dict[str, dict[str, str]]]:
    """The parameters the nodes run with: the parameters files as shipped, or with --set."""
    return ("overrides", args.extra) if args.extra else ("shipped", {})


def run_with_retries(form: str, args: argparse.Namespace, root: Path) -> RunData:
    """Run one form; start it again (up to --attempts) when its nodes did not come up or died."""
    failed: list[str] = []
    name, extra = profile(args)
    for attempt in range(args.attempts):
        work = root / f"attempt_{attempt}"
        work.mkdir(parents=True, exist_ok=True)
        run = run_form(form, args, work, extra)
        run.profile = name
        if run.ok:
            break
        failed.append(run.error or "unknown error")
        print(f"    attempt {attempt + 1}: {run.error}", flush=True)
    run.failed_attempts = failed
    return run


def _on_signal(signum, _frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    # The probe's rclpy reads these at init: the network rule for this process too.
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.pop("ROS_STATIC_PEERS", None)
    signal.signal(signal.SIGTERM, _on_signal)
    load_before = os.getloadavg()
    runs: dict[str, list[RunData]] = {f: [] for f in args.form_list}
    started = time.monotonic()
    try:
        with contextlib.ExitStack() as stack:
            root = args.keep_work or Path(stack.enter_context(tempfile.TemporaryDirectory(
                prefix="bench_pipeline_")))
            for repeat in range(args.repeats):
                order = args.form_list if repeat % 2 == 0 else args.form_list[::-1]
                for form in order:
                    print(f"[{repeat + 1}/{args.repeats}] {form}: running ({args.seconds:g} s "
                          f"hold{' + jump' if args.jump else ''})", flush=True)
                    run = run_with_retries(form, args, root / f"{form}_{repeat}")
                    runs[form].append(run)
                    print(f"[{repeat + 1}/{args.repeats}] {form}: "
                          + (_one_line(run) if run.ok else f"FAILED: {run.error}"), flush=True)
    except KeyboardInterrupt as exc:  # Ctrl-C / SIGTERM: the nodes are stopped, no JSON
        print(f"interrupted ({exc or 'Ctrl-C'}): nodes stopped, nothing written",
              file=sys.stderr)
        return 130
    finally:
        _kill_leftovers()
    forms = {f: summarise_form(r) for f, r in runs.items()}
    ratios, recommendation = compare(forms)
    doc = {
        "benchmark": "bench_pipeline",
        "meta": {
            "host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "domain": args.domain,
            "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
            "seconds": args.seconds, "repeats": args.repeats, "forms": args.form_list,
            "parameters": args.extra or "the parameters files as shipped (config/)",
            "rt_threads": (f"experiment: all other threads of {', '.join(RT_PATH_NODES)} "
                           f"at SCHED_FIFO {args.rt_threads}" if args.rt_threads else "off"),
            "wall_s": time.monotonic() - started, "rate_hz": 1e9 / PERIOD_NS,
            "backend": "sim",
            "drive": ("'position', then the steady positioning hold in READY (PD + gravity "
                      f"compensation at q2_0) until {args.seconds:g} s from 'position', faults "
                      "reset and re-positioned, then "
                      + ("a jump ('start': burst, flight, landing, done) and 1.2 s of the "
                         "landed hold" if args.jump else "1.2 s more of the hold (no jump)")),
            "latency_definition": ("state_to_command: state stamp (the driver's cycle wake-up) "
                                   "-> the command answering it is available to the driver; "
                                   "composed: its publish time (computed in the cycle); "
                                   "processes: its arrival one DDS hop from the controller "
                                   "(probe's receive timestamp)"),
            "missed_definition": ("driver /diagnostics: commands_late (late_applied + "
                                  "late_dropped) + commands_missing, over the cycles between "
                                  "the first and last driver diagnostics in the window"),
        },
        "forms": forms,
        "comparison": ratios,
        "recommendation": recommendation,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
    print(f"recommendation: {recommendation['form']} ({recommendation['why']})")
    print(f"written: {args.out}")
    return 0 if all(f["ok"] for f in forms.values()) else 1


def _one_line(run: RunData) -> str:
    lat = latency_samples(run)
    p = percentiles_us(lat["state_to_command"])
    c = driver_counters(run) or {}
    cycles = max(1, c.get("cycles_total", 0))
    missed = c.get("commands_late", 0) + c.get("commands_missing", 0)

    def fmt(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.0f}"
    return (f"state->command median {fmt(p['median'])} us, p99 {fmt(p['p99'])} us; missed "
            f"{missed}/{c.get('cycles_total', 0)} ({100.0 * missed / cycles:.2f} %); "
            f"faults {len(run.faults)}; jump {'done' if run.jump_completed else 'not done'}")


if __name__ == "__main__":
    raise SystemExit(main())
