"""monitor: the knee's joint quantities, the jump report and the bag (evrr_model.md §6).

Subscribes /evrr/motor_state, /evrr/current_command, /evrr/jump_phase; publishes per motor
state /evrr/knee_state (q2, omega_J, tau_J), /evrr/joint_power and /evrr/com_velocity; the jump
report (latched) when the jump reaches done or fault, and a partial one at shutdown if the
jump was not finished. With record=true every contract topic (/evrr/* and /diagnostics) goes
raw into a rosbag2 MCAP bag (evrr_control.recording) written by its own thread, closed cleanly
on SIGINT/SIGTERM. Parameters: MONITOR_PARAM_SPECS below plus the shared 'model.*' table
(config/monitor.yaml and config/platform_1dof.yaml).

The report is built once a motor state stamped at or after the terminal transition has been
seen, from the samples stamped up to it: what arrives in which order on the two topics does
not change it.

With use_sim_time (the driver's lockstep clock) the monitor is a lockstep participant: its
permit on /evrr/lockstep is how far it has recorded the 1 kHz streams (the newest motor state,
and no further than the newest ground truth and the newest command) plus lockstep_lead_ms, and
it holds that permit while the bag writer has more than PERMIT_MAX_QUEUED messages queued. So
the driver can never be more than the lead ahead of the recording: with 10 s of history in every writer and reader
of the stream (qos.STATE_STREAM, subscription_depth), no sample can be overwritten before it
is recorded, whatever the machine's load. The bag's log times are then simulation time and
its metadata says which clock the run used (evrr.clock).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from evrr_msgs_py.drain import drain
from evrr_msgs_py.drive import ContractError, CurrentCommand, DriveStatus, MotorState
from evrr_msgs_py.jump import JumpReport, PhaseTransition
from evrr_msgs_py.knee import ComVelocity, JointPower, KneeState
from evrr_msgs_py.lockstep import PermitPublisher
from evrr_msgs_py.node_help import ParamSection, help_requested, print_node_help, summary_of
from evrr_msgs_py.params import ParamSpec, declare_parameters
from evrr_msgs_py.runtime import (
    EXECUTORS,
    ConfigurationError,
    EvrrNode,
    run_node,
)
from evrr_msgs_py.sched import raise_threads, restore_threads
from evrr_msgs_py.stamps import header_stamp_ns, time_from_ns
from rclpy.clock import Clock, ClockType
from rclpy.serialization import deserialize_message

from evrr_msgs_py import topics

from ..platform_params import MODEL_PARAM_SPECS, PREFIX, build_platform, model_help_section
from ..recording.mcap_bag import BagWriterError, McapBagWriter
from ..recording.recorder import (
    BagRecorder,
    CdrTemplate,
    recording_qos,
    serialize_for_bag,
)
from .formulas import DEFAULT_MIN_RATIO, KneeMonitorModel, KneeSample
from .report import TERMINAL_PHASES, JumpReportBuilder

NODE_NAME = "monitor"
DIAG_NAME = "evrr/monitor"
# The monitor's own outputs go into the bag straight from the node: recording them through a
# subscription to ourselves loses the first samples of the best-effort topics (Fast DDS) and
# costs a callback each.
OWN_OUTPUTS = (topics.KNEE_STATE, topics.JOINT_POWER, topics.COM_VELOCITY, topics.JUMP_REPORT)
# The inputs are taken raw once: the bytes go to the bag and are then decoded for the
# computation, so every recorded motor state has its knee state and vice versa.
INPUTS = (topics.MOTOR_STATE, topics.CURRENT_COMMAND, topics.JUMP_PHASE)

MONITOR_PARAM_SPECS: list[ParamSpec] = [
    ParamSpec("record", True, "record every /evrr topic and /diagnostics to a bag"),
    ParamSpec("bag_dir", "", "bag output directory (must not exist or be empty); "
              "'' = runs/<UTC time>/bag under the working directory"),
    ParamSpec("bag_chunk_size", 65536, "MCAP chunk size: a crash loses at most the chunk "
              "being filled", unit="bytes", min=1024, max=64 * 2**20),
    ParamSpec("bag_flush_period", 0.25, "longest time a message waits in an unfinished chunk",
              unit="s", min=0.001, max=60.0),
    ParamSpec("bag_queue_size", 200000, "messages the writer thread may fall behind before "
              "dropping (counted, warned)", min=1000, max=10_000_000),
    ParamSpec("subscription_depth", 10000, "history depth of the monitor's and the recorder's "
              "subscriptions: samples that may queue while the process is busy (10 s at 1 kHz)",
              min=10, max=100_000),
    ParamSpec("min_ratio", DEFAULT_MIN_RATIO, "floor of |k(q2)| in omega_J = omega_m / k "
              "(guarded division; k >= 1.28 inside the platform's travel)", min=1e-6, max=100.0),
    ParamSpec("report_max_samples", 120000, "motor-state samples kept for one jump's report",
              min=1000, max=10_000_000),
    ParamSpec("diagnostics_period", 1.0, "period of the monitor's /diagnostics status",
              unit="s", min=0.1, max=60.0),
    ParamSpec("executor", "events", "rclpy executor (events: least CPU per message)",
              choices=EXECUTORS),
    ParamSpec("sched_priority", 0,
              "SCHED_FIFO priority of the monitor's threads in real time, e.g. 30 (below the "
              "driver's 40 and 50): live outputs' lag p99 ~15 ms -> ~1.5 ms, for ~1.3x the CPU "
              "(a wake-up per message instead of batches; bench_monitor); 0: SCHED_OTHER. Not "
              "in lockstep", min=0, max=98),
    ParamSpec("lockstep_lead_ms", 500.0, "lockstep (use_sim_time): how far simulation time may "
              "run ahead of the newest recorded motor state; at most a quarter of "
              "subscription_depth cycles at 2 kHz", unit="ms", min=10.0, max=10_000.0),
]
PERMIT_EVERY = 50  # motor states between two lockstep permits
# The permit advances only while the bag writer has at most this many messages queued (~160
# cycles of the six 1 kHz streams): a crash of the monitor then loses at most the lead, this
# queue and the chunk being filled.
PERMIT_MAX_QUEUED = 1000
PERMIT_RECHECK_S = 0.05  # wall clock: a permit held back by the bag writer is retried this often
MAX_RATE_HZ = 2000  # the driver's control_rate_hz maximum
SWITCH_INTERVAL_S = 0.001  # GIL switch interval of the monitor process (see main)
PARAM_SPECS: list[ParamSpec] = MONITOR_PARAM_SPECS + MODEL_PARAM_SPECS
_SPECS = {s.name: s for s in PARAM_SPECS}


def default_bag_dir(now: datetime | None = None) -> Path:
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / stamp / "bag"


class MonitorNode(EvrrNode):
    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        values = declare_parameters(self, PARAM_SPECS)
        self.values = values
        self.lockstep = self.uses_sim_time
        self.clock_name = "lockstep" if self.lockstep else "realtime"
        lead_ms = float(values["lockstep_lead_ms"])
        if lead_ms * 1e-3 * MAX_RATE_HZ > int(values["subscription_depth"]) / 4:
            raise ConfigurationError(
                f"node '{NODE_NAME}': parameter 'lockstep_lead_ms' = {lead_ms:g} is more than a "
                f"quarter of subscription_depth = {values['subscription_depth']} cycles at "
                f"{MAX_RATE_HZ} Hz: the stream could overwrite unrecorded samples")
        self._lead_ns = round(lead_ms * 1e6)
        # Bag log times: simulation time in lockstep (as rosbag2 with use_sim_time).
        self._now_ns = (lambda: self.get_clock().now().nanoseconds) if self.lockstep \
            else time.time_ns
        platform = build_platform(values)
        self.model = KneeMonitorModel(platform.transmission, platform.leg, platform.kt,
                                      platform.plant_params.g, float(values["min_ratio"]))
        self.builder = JumpReportBuilder(self.model, int(values["report_max_samples"]))
        self._report_sent = False
        self._report_due_ns: int | None = None  # terminal transition waiting for its samples
        self._last_state_ns = -1
        self._writers_seen: set[str] = set()
        self._last_truth_ns = -1  # newest recorded ground truth (lockstep, recording)
        self._last_command_ns = -1
        self._drive_safe_stopped = False
        self.last_report: JumpReport | None = None
        self.bad_samples = 0
        self.commands = 0
        self.last_command: CurrentCommand | None = None
        self._last_warn = 0.0

        self.recorder: BagRecorder | None = None
        if values["record"]:
            self.recorder = self._start_recorder(values)

        self._knee_pub = self.create_publisher(
            topics.KNEE_STATE.msg_type, topics.KNEE_STATE.name, topics.KNEE_STATE.qos)
        self._power_pub = self.create_publisher(
            topics.JOINT_POWER.msg_type, topics.JOINT_POWER.name, topics.JOINT_POWER.qos)
        self._com_pub = self.create_publisher(
            topics.COM_VELOCITY.msg_type, topics.COM_VELOCITY.name, topics.COM_VELOCITY.qos)
        self._report_pub = self.create_publisher(
            topics.JUMP_REPORT.msg_type, topics.JUMP_REPORT.name, topics.JUMP_REPORT.qos)
        self._diag_pub = self.create_publisher(
            topics.DIAGNOSTICS.msg_type, topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.qos)
        # The 1 kHz outputs as CDR bytes patched from templates: published raw and written to
        # the bag as the same bytes (a fraction of the cost of message objects).
        self._knee_cdr = CdrTemplate(lambda st, v: KneeState(st, *v).to_msg(), 3)
        self._power_cdr = CdrTemplate(lambda st, v: JointPower(v[0]).to_msg(), 1,
                                      stamped=False)
        self._com_cdr = CdrTemplate(lambda st, v: ComVelocity(st, v[0]).to_msg(), 1)
        # Bytes straight to the publisher handle: rclpy's publish() adds a type dispatch and a
        # handle guard per call; the callbacks stop before the node (and its publishers) is
        # destroyed.
        self._publish_knee = self._knee_pub.handle.publish_raw
        self._publish_power = self._power_pub.handle.publish_raw
        self._publish_com = self._com_pub.handle.publish_raw

        # The contract QoS with a deeper history: a busy moment must not cost samples.
        depth = int(values["subscription_depth"])
        handlers = {topics.MOTOR_STATE.name: self._on_motor_state,
                    topics.CURRENT_COMMAND.name: self._on_command,
                    topics.JUMP_PHASE.name: self._on_phase}
        # The 1 kHz inputs in their usual one-joint layout are read straight from the bytes.
        fast = {topics.MOTOR_STATE.name: (
                    CdrTemplate(lambda st, v: MotorState(st, *v).to_msg(), 3),
                    self._on_motor_values),
                topics.CURRENT_COMMAND.name: (
                    CdrTemplate(lambda st, v: CurrentCommand(st, v[0]).to_msg(), 1),
                    self._on_command_values)}
        self._inputs = [
            self.create_subscription(spec.msg_type, spec.name,
                                     _RawInput(self, spec, handlers[spec.name],
                                               fast=fast.get(spec.name)),
                                     recording_qos(topics.stream_qos(spec, self.lockstep), depth),
                                     raw=True)
            for spec in INPUTS]
        self.create_timer(float(values["diagnostics_period"]), self._publish_diagnostics)
        self._permits: PermitPublisher | None = None
        if self.lockstep:
            self._permits = PermitPublisher(self, self.get_name())
            self._states_since_permit = 0
            self._update_permit()  # ready: the clock may start
            self.create_timer(PERMIT_RECHECK_S, self._update_permit,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        # Last, so the bag writer's and the middleware's threads exist. Not in lockstep:
        # nothing there is real time.
        priority = 0 if self.lockstep else int(values["sched_priority"])
        self._raised_threads: list[int] = []
        if priority:
            self._raised_threads, warnings = raise_threads(priority)
            for warning in warnings:
                self.get_logger().warning(warning)
        self.get_logger().info(
            f"threads at SCHED_FIFO {priority}: {len(self._raised_threads)}; "
            f"monitoring {topics.MOTOR_STATE.name}; K_T={platform.kt:.5g} N m/A, "
            f"M={self.model.total_mass:.4g} kg; "
            + (f"recording to {self.recorder.bag_dir.resolve()}" if self.recorder
               else "not recording (record=false)")
            + (f"; lockstep participant, lead {lead_ms:g} ms" if self.lockstep else ""))

    # -- set-up ---------------------------------------------------------------------------
    def _start_recorder(self, values: dict[str, Any]) -> BagRecorder:
        bag_dir = Path(str(values["bag_dir"])) if values["bag_dir"] else default_bag_dir()
        custom = {
            "evrr.recorded_by": "evrr_control monitor",
            "evrr.clock": self.clock_name,
            "evrr.model_parameters": json.dumps(
                {k: v for k, v in values.items() if k.startswith(PREFIX + ".")}, sort_keys=True),
        }
        try:
            writer = McapBagWriter(
                bag_dir, chunk_size=int(values["bag_chunk_size"]),
                flush_period_s=float(values["bag_flush_period"]),
                queue_size=int(values["bag_queue_size"]), custom_data=custom)
            writer.open()
        except BagWriterError as exc:
            raise ConfigurationError(f"node '{NODE_NAME}': parameter 'bag_dir': {exc}") from exc
        own = {t.name for t in OWN_OUTPUTS + INPUTS}
        others = [t for t in topics.ALL_TOPICS if t.name not in own]
        return BagRecorder(self, writer, others, depth_floor=int(values["subscription_depth"]),
                           message_info=values["executor"] != "events" and not self.lockstep,
                           now_ns=self._now_ns, lockstep=self.lockstep,
                           taps={topics.SIM_TRUTH.name: self._on_truth,
                                 topics.DRIVE_STATUS.name: _RawInput(
                                     self, topics.DRIVE_STATUS, self._on_drive_status,
                                     record=False)}
                           if self.lockstep else None)

    # -- lockstep -----------------------------------------------------------------------------
    def _update_permit(self) -> None:
        """The clock may run lockstep_lead_ms past the newest recorded state, unless the bag
        writer lags (then the permit stands until it has caught up)."""
        rec = self.recorder
        if rec is not None and rec.writer.queued > PERMIT_MAX_QUEUED:
            return
        self._permits.permit(max(self.recorded_ns(), 0) + self._lead_ns)

    def recorded_ns(self) -> int:
        """How far the driver's streams are recorded: the newest motor state, and with a
        simulated drive no further than the newest ground truth. The driver publishes both
        each cycle, but this node takes them from two subscriptions in no fixed order: a
        permit (and so the end of a run, lockstep_schedule.wait_recorded) on the motor state
        alone could stop the pipeline with the last truth samples still unrecorded."""
        newest = self._last_state_ns
        rec = self.recorder
        if rec is None or not self.lockstep:
            return newest
        if self._last_truth_ns >= 0 or self._published(topics.SIM_TRUTH.name):
            newest = min(newest, self._last_truth_ns)
        # On the lockstep clock every state is answered by a command (the driver waits for
        # it), so the command stream is recorded no further than this either, until a safe
        # stop: then the command source may be gone (the driver goes on without it).
        if not self._drive_safe_stopped and (
                self._last_command_ns >= 0 or self._published(topics.CURRENT_COMMAND.name)):
            newest = min(newest, self._last_command_ns)
        return newest

    def _on_truth(self, data: bytes) -> None:
        """Recorder tap (lockstep): how far the ground truth is recorded."""
        self._last_truth_ns = max(self._last_truth_ns, header_stamp_ns(data))

    def _on_drive_status(self, msg) -> None:
        try:
            self._drive_safe_stopped = DriveStatus.from_msg(msg).safe_stop
        except ContractError as exc:  # not the contract: the permit keeps waiting for commands
            self._warn(f"drive status not understood: {exc}")

    def _published(self, topic: str) -> bool:
        """A writer of topic is in the graph (a simulated drive's truth, the command
        source): its stream counts from the first cycle, before its first sample arrives."""
        if topic not in self._writers_seen and self.count_publishers(topic) > 0:
            self._writers_seen.add(topic)
        return topic in self._writers_seen

    # -- callbacks ----------------------------------------------------------------------------
    def _on_motor_state(self, msg) -> None:
        try:
            state = MotorState.from_msg(msg)
        except ContractError as exc:
            self.bad_samples += 1
            self._warn(f"motor state rejected ({self.bad_samples} so far): {exc}")
            return
        self._on_motor_values(state.stamp_ns, (state.motor_angle, state.motor_speed,
                                               state.iq_actual))

    def _on_motor_values(self, stamp_ns: int, values: tuple[float, ...]) -> None:
        """A motor state as (stamp, (angle, speed, Iq)): decoded from its CDR bytes directly
        (the one-joint layout every driver publishes) or from the message."""
        angle, speed, iq = values
        if not (math.isfinite(angle) and math.isfinite(speed) and math.isfinite(iq)):
            self.bad_samples += 1
            self._warn(f"non-finite motor state rejected ({self.bad_samples} so far)")
            return
        sample = self.model.sample(stamp_ns, angle, speed, iq)
        self._publish_sample(sample)
        self.builder.add_sample(sample)
        if stamp_ns > self._last_state_ns:
            self._last_state_ns = stamp_ns
        if self._report_due_ns is not None and stamp_ns >= self._report_due_ns:
            self.publish_report()
        if self._permits is not None:
            self._states_since_permit += 1
            if self._states_since_permit >= PERMIT_EVERY:
                self._states_since_permit = 0
                self._update_permit()

    def _publish_sample(self, s: KneeSample) -> None:
        knee = self._knee_cdr(s.stamp_ns, (s.q2, s.omega_j, s.tau_j))
        power = self._power_cdr(0, (s.power,))
        com = self._com_cdr(s.stamp_ns, (s.com_velocity,))
        self._publish_knee(knee)
        self._publish_power(power)
        self._publish_com(com)
        rec = self.recorder
        if rec is not None:
            now = self._now_ns()
            rec.record(topics.KNEE_STATE, knee, now)
            rec.record(topics.JOINT_POWER, power, now)
            rec.record(topics.COM_VELOCITY, com, now)

    def _on_command(self, msg) -> None:
        try:
            command = CurrentCommand.from_msg(msg)
        except ContractError as exc:
            self._warn(f"current command not understood: {exc}")
            return
        self._on_command_values(command.answers_stamp_ns, (command.iq_command,))

    def _on_command_values(self, answers_stamp_ns: int, values: tuple[float, ...]) -> None:
        self.last_command = CurrentCommand(answers_stamp_ns, values[0])
        self.commands += 1
        if answers_stamp_ns > self._last_command_ns:
            self._last_command_ns = answers_stamp_ns

    def _on_phase(self, msg) -> None:
        try:
            transition = PhaseTransition.from_msg(msg)
        except ContractError as exc:
            self._warn(f"jump phase not understood: {exc}")
            return
        new_jump = (transition.previous in TERMINAL_PHASES
                    and transition.phase not in TERMINAL_PHASES)
        if not self.builder.add_transition(transition):
            return
        if new_jump:
            self._report_sent = False
            self._report_due_ns = None
        self.get_logger().info(
            f"phase {transition.previous.value} -> {transition.phase.value} "
            f"({transition.reason}) at q2={transition.q2:.4f} rad")
        if transition.phase in TERMINAL_PHASES and not self._report_sent:
            if self.builder.sample_count == 0:
                self.get_logger().info("jump finished before any motor state arrived: "
                                       "no report")
                self._report_sent = True
                return
            if self._last_state_ns >= transition.stamp_ns:
                self.publish_report()
            else:  # its last samples are still on the way
                self._report_due_ns = transition.stamp_ns

    # -- outputs ------------------------------------------------------------------------------
    def publish_report(self) -> JumpReport:
        report = self.builder.build()
        report.clock = self.clock_name
        data = serialize_for_bag(report.to_msg())  # exact bytes, zeroed padding
        self._report_pub.publish(data)
        if self.recorder is not None:
            self.recorder.record(topics.JUMP_REPORT, data)
        self._report_sent = True
        self._report_due_ns = None
        self.last_report = report
        text = ", ".join(f"{k}={v:.4g}" for k, v in report.numeric_items())
        level = self.get_logger().info if report.complete else self.get_logger().warning
        level(("jump report: " if report.complete else f"partial jump report ({report.missing}): ")
              + text)
        return report

    def _publish_diagnostics(self) -> None:
        values = [
            KeyValue(key="samples", value=str(self.builder.samples_total)),
            KeyValue(key="rejected_samples", value=str(self.bad_samples)),
            KeyValue(key="commands", value=str(self.commands)),
            KeyValue(key="phase", value=self.builder.phase.value if self.builder.phase else ""),
        ]
        level = DiagnosticStatus.OK
        message = "monitoring"
        if self.recorder is not None:
            w = self.recorder.writer
            values += [
                KeyValue(key="bag_dir", value=str(self.recorder.bag_dir)),
                KeyValue(key="bag_received", value=str(self.recorder.received)),
                KeyValue(key="bag_written", value=str(w.written)),
                KeyValue(key="bag_queued", value=str(w.queued)),
                KeyValue(key="bag_dropped", value=str(w.dropped)),
            ]
            if w.dropped or w.error is not None:
                level = DiagnosticStatus.ERROR if w.error else DiagnosticStatus.WARN
                message = f"bag writer: {w.error!r}" if w.error else \
                    f"bag dropped {w.dropped} messages"
                self._warn(message)
        sources = self.count_publishers(topics.MOTOR_STATE.name)
        values.append(KeyValue(key="motor_state_publishers", value=str(sources)))
        if sources > 1:  # two pipelines (or a replay) on one domain: the bag mixes them
            level = DiagnosticStatus.ERROR
            message = (f"{sources} publishers on {topics.MOTOR_STATE.name}: this recording "
                       "mixes two sources")
            self._warn(message)
        status = DiagnosticStatus(level=level, name=DIAG_NAME, message=message,
                                  hardware_id=NODE_NAME, values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = time_from_ns(self._now_ns())
        self._diag_pub.publish(array)

    def _warn(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last_warn >= 1.0:  # at most once a second at 1 kHz
            self._last_warn = now
            self.get_logger().warning(text)

    # -- shutdown -----------------------------------------------------------------------------
    def close(self) -> None:
        # Everything already delivered first (the executor has stopped): the report and the
        # bag then end where the run ended, however far behind this node was.
        taken = drain(self._inputs + (self.recorder.subscriptions if self.recorder else []))
        if taken:
            self.get_logger().info(f"shutdown: took {taken} queued messages")
        if not self._report_sent and self.builder.sample_count > 0:
            self.publish_report()
        if self.recorder is not None:
            summary = self.recorder.close()
            counts = ", ".join(f"{n}={c}" for n, c in summary.counts().items())
            self.get_logger().info(
                f"bag closed: {summary.bag_dir.resolve()} ({summary.message_count} messages: "
                f"{counts}; dropped {summary.dropped})")
        restore_threads(self._raised_threads)
        self._raised_threads = []


class _RawInput:
    """Raw callback of an input topic: record the bytes, decode, hand the message on.
    record=False: decode only (a recorder tap: the recorder has written the bytes).
    fast: (template, handler of (stamp_ns, values)): bytes in the template's layout go to that
    handler without a message object; any other bytes are deserialized for `handler`."""

    def __init__(self, node: MonitorNode, spec, handler, record: bool = True,
                 fast: tuple[CdrTemplate, Any] | None = None) -> None:
        self.node = node
        self.spec = spec
        self.handler = handler
        self.msg_type = spec.msg_type
        self.record = record
        self._decode, self._fast_handler = (fast[0].decode, fast[1]) if fast else (None, None)

    def __call__(self, data: bytes) -> None:
        rec = self.node.recorder if self.record else None
        if rec is not None:
            rec.record(self.spec, data)
        if self._decode is not None:
            decoded = self._decode(data)
            if decoded is not None:
                self._fast_handler(*decoded)
                return
        try:
            msg = deserialize_message(data, self.msg_type)
        except Exception as exc:  # not CDR of the contract type: count it, keep running
            self.node.bad_samples += 1
            self.node._warn(f"{self.spec.name}: undecodable message ({exc})")
            return
        self.handler(msg)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    if help_requested(args):  # before anything touches ROS: --help never starts the node
        return print_node_help(
            NODE_NAME, summary_of(__doc__, 2),
            [ParamSection("parameters of monitor (config/monitor.yaml; the README's "
                          "\"monitor\" table)", MONITOR_PARAM_SPECS), model_help_section()],
            example=f"{NODE_NAME} --ros-args --params-file config/platform_1dof.yaml "
                    "--params-file config/monitor.yaml -p monitor:bag_dir:=runs/my_bag")
    # The bag writer thread holds the GIL while it writes a batch; CPython's default 5 ms
    # switch interval would let it hold back the live outputs that long.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    return run_node(MonitorNode, args)  # its declared `executor` (evrr_msgs_py.runtime)


if __name__ == "__main__":
    raise SystemExit(main())
