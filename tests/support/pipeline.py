"""The jump pipeline as real processes, for topic-level tests (tests/test_pipeline_integration.py).

- start_pipeline(): the nodes of evrr_drivers.bringup.jump_pipeline() (the description
  evrr_launch and jump.launch.py use) as NodeProcess children with the same executables and
  ros-args, on the real-time or the lockstep clock (the test's operator then a lockstep
  participant); stop_pipeline() stops them in the launcher's order, escalating to SIGKILL.
- PipelineObserver: the test's operator on an in-process RosSession: TopicProbes (deep QoS
  history, so a busy test process loses nothing) on every topic the assertions need, the jump
  command publisher, phase waits, and the lockstep operator's side
  (evrr_drivers.lockstep_schedule.ScheduleOps: permits, the newest answered state).
- read_recorded_bag(): the bag read with the independent rosbags reader into arrays.
- PlatformModel: the knee model and the configured angles/currents from config/ (read with
  plain YAML, not through the nodes' parameter code).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from evrr_drivers.launcher import STOP_ORDER
from evrr_msgs_py.stamps import header_stamp_ns
from rclpy.qos import HistoryPolicy, QoSProfile

from evrr_msgs_py import JumpCommand, JumpCommandKind, JumpPhase, PhaseTransition, topics

from .ros_processes import NodeProcess, RosSession, TopicProbe

PERIOD_NS = 1_000_000  # control_rate_hz = 1000 (config/driver.yaml)
OPERATOR = "pipeline_test_operator"  # the observer's node: a lockstep participant
JUMP_SEQUENCE = [JumpPhase.IDLE, JumpPhase.POSITIONING, JumpPhase.READY, JumpPhase.BURST,
                 JumpPhase.FLIGHT, JumpPhase.LANDING, JumpPhase.DONE]
MONITOR_DIAG = "evrr/monitor"
DRIVER_LOOP_DIAG = "evrr/driver_loop"
DRIVER_WATCHDOG_DIAG = "evrr/driver_watchdog"


class PipelineError(AssertionError):
    """The pipeline did not do what a run needs (with the nodes' log tails)."""


# --------------------------------------------------------------------------- processes
def start_pipeline(out_dir: Path, domain_id: int, form: str = "composed", backend: str = "sim",
                   extra: Mapping[str, Mapping[str, str]] | None = None,
                   clock: str = "lockstep") -> dict[str, NodeProcess]:
    """Start monitor (recording to out_dir/bag) + driver + controller; logs in out_dir/logs.
    On the lockstep clock the observer (OPERATOR) is one of the clock's participants."""
    from evrr_drivers.bringup import config_dir, jump_pipeline, resolve_executable

    specs = jump_pipeline(config_dir(), backend, out_dir / "bag",
                          extra={k: dict(v) for k, v in (extra or {}).items()}, form=form,
                          clock=clock, operators=[OPERATOR] if clock == "lockstep" else ())
    procs: dict[str, NodeProcess] = {}
    managed = [s for s in specs if s.lifecycle_goal is not None]
    spawner = None
    try:
        if managed:  # as the launchers do: clients first, then the processes, then the calls
            from evrr_drivers.lifecycle_spawner import LifecycleSpawner

            spawner = LifecycleSpawner([s.fqn for s in managed], domain_id)
        for spec in specs:
            argv = [resolve_executable(spec.package, spec.executable), *spec.ros_args()]
            procs[spec.name] = NodeProcess(argv, domain_id=domain_id,
                                           log_path=out_dir / "logs" / f"{spec.name}.log").start()
        for spec in managed:
            failure = spawner.bring_to(spec.fqn, spec.lifecycle_goal,
                                       lambda: all(p.running for p in procs.values()))
            if failure is not None or not all(p.running for p in procs.values()):
                raise PipelineError(f"{spec.name} not brought to {spec.lifecycle_goal}: "
                                    f"{failure.message if failure else 'a node ended'}\n"
                                    f"{log_tails(procs)}")
    except BaseException:
        stop_pipeline(procs)
        raise
    finally:
        if spawner is not None:
            spawner.close()
    return procs


def stop_pipeline(procs: Mapping[str, NodeProcess], timeout: float = 10.0) -> dict[str, int]:
    """SIGINT in the launcher's order (controller, driver, monitor); SIGKILL after timeout."""
    names = [n for n in STOP_ORDER if n in procs] + [n for n in procs if n not in STOP_ORDER]
    codes: dict[str, int] = {}
    for name in names:
        if procs[name].proc is not None:
            codes[name] = procs[name].stop(signal.SIGINT, timeout=timeout)
    return codes


def log_tails(procs: Mapping[str, NodeProcess], lines: int = 15) -> str:
    parts = []
    for name, proc in procs.items():
        tail = proc.output().splitlines()[-lines:]
        parts.append(f"--- {name} (pid {proc.proc.pid if proc.proc else '-'}, "
                     f"{'running' if proc.running else f'exit {proc.proc.returncode}'}):\n"
                     + "\n".join(tail))
    return "\n".join(parts)


# --------------------------------------------------------------------------- observer
def deep_qos(spec, depth: int = 20000, lockstep: bool = True) -> QoSProfile:
    """The topic's reliability and durability (on the lockstep clock: as its participants take
    it, topics.stream_qos) with a history deep enough for a whole run."""
    from evrr_msgs_py.topics import stream_qos

    profile = stream_qos(spec, lockstep)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=profile.reliability, durability=profile.durability)


def diag_values(probe: TopicProbe, name: str) -> dict[str, str] | None:
    """The newest DiagnosticStatus called `name` seen on /diagnostics, as {key: value}."""
    with probe._cond:
        received = list(probe.received)
    for r in reversed(received):
        for status in r.msg.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values}
    return None


class RawProbe:
    """A TopicProbe for the 1 kHz streams: a raw subscription keeping (receive time, CDR bytes),
    decoded after the run. Building a Python message per sample costs the test process CPU
    that the pipeline under test needs on a 2-core machine."""

    def __init__(self, node, spec, qos: QoSProfile) -> None:
        self.spec = spec
        self.received: list[tuple[int, bytes]] = []
        self.newest_stamp_ns = -1
        self.subscription = node.create_subscription(
            spec.msg_type, spec.name, self._on_data, qos, raw=True)

    def _on_data(self, data: bytes) -> None:
        self.received.append((time.monotonic_ns(), data))  # one append: atomic under the GIL
        self.newest_stamp_ns = max(self.newest_stamp_ns, header_stamp_ns(data))

    def decoded(self) -> list[tuple[int, Any]]:
        """(monotonic receive time [ns], contract value) per message, in arrival order."""
        from rclpy.serialization import deserialize_message

        spec = self.spec
        return [(t, spec.contract.from_msg(deserialize_message(d, spec.msg_type)))
                for t, d in list(self.received)]


class PipelineObserver:
    """The operator of a test run: probes + jump commands, on its own RosSession.

    The 1 kHz topics go to RawProbes (decoded after the run); the rare ones to TopicProbes."""

    PROBED = (topics.JUMP_PHASE, topics.DRIVE_STATUS, topics.JUMP_REPORT, topics.DIAGNOSTICS,
              topics.LOCKSTEP)
    FAST = (topics.MOTOR_STATE, topics.CURRENT_COMMAND)

    def __init__(self, session: RosSession) -> None:
        from evrr_msgs_py.lockstep import PermitPublisher

        self.session = session
        self.node = session.create_node(OPERATOR)
        self.permits = PermitPublisher(self.node, OPERATOR)
        self.probes: dict[str, TopicProbe | RawProbe] = {
            spec.name: TopicProbe(self.node, spec, qos=deep_qos(spec),
                                  decode=spec.contract is not None)
            for spec in self.PROBED
        }
        self.probes.update({spec.name: RawProbe(self.node, spec, deep_qos(spec))
                            for spec in self.FAST})
        self._cmd_pub = self.node.create_publisher(
            topics.JUMP_COMMAND.msg_type, topics.JUMP_COMMAND.name, topics.JUMP_COMMAND.qos)

    def state(self) -> str:
        """Probe counts, the spin thread's health and the machine's load, for failures."""
        counts = ", ".join(f"{n}: {len(p.received)}" for n, p in self.probes.items())
        alive = self.session._thread.is_alive()
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        return (f"test probes [{counts}]; test executor thread {'alive' if alive else 'DEAD'}; "
                f"load average {load} on {os.cpu_count()} CPUs")

    def decoded(self, spec) -> list[tuple[int, Any]]:
        """(receive time, contract value) of every message of a 1 kHz stream."""
        return self.probes[spec.name].decoded()

    def probe(self, spec) -> Any:
        return self.probes[spec.name]

    def send(self, kind: JumpCommandKind) -> None:
        self._cmd_pub.publish(JumpCommand(kind).to_msg())

    # -- ScheduleOps (the lockstep operator) --------------------------------------------------
    def permit(self, until_ns: int) -> None:
        self.permits.permit(until_ns)

    def answered_ns(self) -> int:
        return self.probe(topics.CURRENT_COMMAND).newest_stamp_ns

    def current_phase(self) -> JumpPhase | None:
        return self.phase

    def wait_for(self, predicate, timeout_s: float) -> bool:
        """Poll an observable condition (the probes fill from the session's thread)."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return True

    def newest_state_ns(self) -> int:
        return self.probe(topics.MOTOR_STATE).newest_stamp_ns

    def recorded_ns(self) -> int:
        from evrr_drivers.lockstep_schedule import RecorderProgress

        progress = RecorderProgress()
        for v in self.probe(topics.LOCKSTEP).values():
            progress.add(v.participant, v.until_ns)
        return progress.recorded_ns()

    def transitions(self) -> list[PhaseTransition]:
        return list(self.probe(topics.JUMP_PHASE).values())

    @property
    def phase(self) -> JumpPhase | None:
        tr = self.transitions()
        return tr[-1].phase if tr else None

    def wait_phase(self, phases: Iterable[JumpPhase], timeout: float) -> bool:
        wanted = set(phases)
        return self.probe(topics.JUMP_PHASE).wait_for(
            lambda r: bool(r) and r[-1].value.phase in wanted, timeout)

    def diag(self, name: str) -> dict[str, str] | None:
        return diag_values(self.probe(topics.DIAGNOSTICS), name)

@contextlib.contextmanager
def ros_session_on(domain_id: int):
    """A RosSession on domain_id with the network rule in os.environ for its lifetime (usable
    from module-scoped fixtures, where monkeypatch is not available). The default executor:
    rclpy's EventsExecutor blocks RosSession.create_node (add_node while spinning)."""
    import pytest

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_DOMAIN_ID", str(domain_id))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.delenv("ROS_STATIC_PEERS", raising=False)
        session = RosSession(domain_id)
        try:
            yield session
        finally:
            session.close()


# --------------------------------------------------------------------------- the bag
def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class RecordedBag:
    """A bag's 1 kHz topics as stamp-sorted arrays, read with rosbags."""

    counts: dict[str, int]
    motor: dict[str, np.ndarray]  # stamp, angle, speed, iq
    command: dict[str, np.ndarray]  # stamp, iq
    knee: dict[str, np.ndarray]  # stamp, q2, omega, tau
    transitions: list[PhaseTransition] = field(default_factory=list)
    reports: list[dict[str, str]] = field(default_factory=list)


def read_recorded_bag(bag_dir: Path) -> RecordedBag:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    rows: dict[str, list[tuple]] = {topics.MOTOR_STATE.name: [], topics.CURRENT_COMMAND.name: [],
                                    topics.KNEE_STATE.name: []}
    transitions: list[PhaseTransition] = []
    reports: list[dict[str, str]] = []
    with Reader(bag_dir) as reader:
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        wanted = [c for c in reader.connections
                  if c.topic in rows or c.topic in (topics.JUMP_PHASE.name,
                                                    topics.JUMP_REPORT.name)]
        for conn, _t, data in reader.messages(wanted):
            msg = store.deserialize_cdr(data, conn.msgtype)
            if conn.topic == topics.MOTOR_STATE.name:
                rows[conn.topic].append((_stamp_ns(msg.header), msg.position[0], msg.velocity[0],
                                         msg.effort[0]))
            elif conn.topic == topics.CURRENT_COMMAND.name:
                rows[conn.topic].append((_stamp_ns(msg.header), msg.effort[0]))
            elif conn.topic == topics.KNEE_STATE.name:
                rows[conn.topic].append((_stamp_ns(msg.header), msg.position[0], msg.velocity[0],
                                         msg.effort[0]))
            elif conn.topic == topics.JUMP_PHASE.name:
                transitions.append(PhaseTransition.from_msg(msg))
            else:
                reports.append({kv.key: kv.value for kv in msg.values})

    def arrays(topic: str, names: tuple[str, ...]) -> dict[str, np.ndarray]:
        data = sorted(rows[topic])
        out = {}
        for i, name in enumerate(names):
            col = [r[i] for r in data]
            out[name] = np.array(col, dtype=np.int64 if name == "stamp" else float)
        return out

    return RecordedBag(
        counts=counts,
        motor=arrays(topics.MOTOR_STATE.name, ("stamp", "angle", "speed", "iq")),
        command=arrays(topics.CURRENT_COMMAND.name, ("stamp", "iq")),
        knee=arrays(topics.KNEE_STATE.name, ("stamp", "q2", "omega", "tau")),
        transitions=transitions,
        reports=reports,
    )


def motor_arrays(states: Iterable[Any]) -> dict[str, np.ndarray]:
    """MotorState samples as stamp-sorted arrays, duplicates removed."""
    seen = {}
    for v in states:
        seen[v.stamp_ns] = (v.motor_angle, v.motor_speed, v.iq_actual)
    stamps = sorted(seen)
    return {
        "stamp": np.array(stamps, dtype=np.int64),
        "angle": np.array([seen[s][0] for s in stamps], dtype=float),
        "speed": np.array([seen[s][1] for s in stamps], dtype=float),
        "iq": np.array([seen[s][2] for s in stamps], dtype=float),
    }


def topic_payloads(bag_dir: Path, names: Iterable[str]) -> dict[str, list[bytes]]:
    """Each topic's recorded CDR messages, in recorded order (rosbags reader)."""
    from rosbags.rosbag2 import Reader

    out: dict[str, list[bytes]] = {n: [] for n in names}
    with Reader(bag_dir) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _t, data in reader.messages(conns):
            out[conn.topic].append(bytes(data))
    return out


def payload_differences(a: dict[str, list[bytes]], b: dict[str, list[bytes]]) -> list[str]:
    """Per topic: how the two recordings differ (count, first differing message); [] = equal."""
    problems = []
    for topic in a:
        x, y = a[topic], b.get(topic, [])
        if x == y:
            continue
        first = next((i for i, (p, q) in enumerate(zip(x, y, strict=False)) if p != q),
                     min(len(x), len(y)))
        problems.append(f"{topic}: {len(x)} vs {len(y)} messages, first difference at #{first}")
    return problems


# --------------------------------------------------------------------------- the model
class PlatformModel:
    """The knee and the jump settings the nodes are configured with (config/*.yaml)."""

    def __init__(self, config: Path | None = None) -> None:
        from evrr_control.platform_params import build_platform
        from evrr_drivers.bringup import config_dir

        cfg = config or config_dir()
        shared = _ros_params(cfg / "platform_1dof.yaml", "/**")
        self.controller = _ros_params(cfg / "jump_controller.yaml", "jump_controller")
        self.driver = _ros_params(cfg / "driver.yaml", "driver_node")
        self.platform = build_platform(shared)
        self.transmission = self.platform.transmission
        # K_T in the drive's convention: peak torque per peak current of the motor table.
        self.kt = float(shared["model.motor.tau_peak"]) / float(shared["model.motor.iq_peak"])
        self.iq_peak = float(self.controller["iq_peak"])
        self.q2_takeoff_detect = float(self.controller["q2_takeoff_detect"])
        self.current_loop_tau_s = float(self.driver["sim.current_loop_tau"])

    def q2(self, motor_angle: np.ndarray) -> np.ndarray:
        return np.asarray(self.transmission.joint_angle(np.asarray(motor_angle)), dtype=float)

    def tau_j(self, motor_angle: np.ndarray, iq: np.ndarray) -> np.ndarray:
        q2 = self.q2(motor_angle)
        return self.kt * np.asarray(iq) * np.asarray(self.transmission.ratio(q2), dtype=float)


def _ros_params(path: Path, section: str) -> dict[str, Any]:
    data = yaml.safe_load(path.read_text())
    return dict(data[section]["ros__parameters"])
