"""evrr_jump: the main job. Starts the pipeline (driver on the sim backend, jump controller,
monitor recording a bag), positions the knee, fires one jump, waits for landing, prints the
jump report next to the paper's measured figures, writes the analysis plot, exits 0.

--clock lockstep: the pipeline on the driver's simulation clock, and this operator a lockstep
participant that positions and starts at fixed simulation times (--position-at, --start-at)
and ends the run at --end-at (evrr_drivers.lockstep_schedule): the same report and the same
recorded payloads on any machine, idle or loaded.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import rclpy
from evrr_msgs_py.domain_lease import RUN_DOMAINS, DomainLease, DomainLeaseError, lease_domain
from evrr_msgs_py.lockstep import LockstepPermit, PermitPublisher
from evrr_msgs_py.ros_env import (
    DOMAIN_ID_MAX,
    DOMAIN_ID_VAR,
    RosEnvironmentError,
    apply_network_defaults,
    valid_domain_id,
)
from evrr_msgs_py.runtime import StopRequest
from evrr_msgs_py.stamps import header_stamp_ns
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from evrr_msgs_py import (
    JumpCommand,
    JumpCommandKind,
    JumpPhase,
    JumpReport,
    PhaseTransition,
    topics,
)

from .bringup import (
    BACKEND_CHOICES,
    BACKEND_HELP,
    CLOCKS,
    CONFIG_DIR_HELP,
    OVERRIDE_NODES,
    PIPELINE_FORMS,
    backend_refusal,
    config_dir,
    jump_pipeline,
    parse_overrides,
)
from .launcher import Launcher, failure_exit_code, failure_report
from .lockstep_schedule import LockstepSchedule, RecorderProgress, ScheduleError, run_schedule

# evrr_model.md §7: what the paper measured on the 1-DOF platform (its 63 cm jump height is
# set against the three heights, HEIGHT_ROWS).
PAPER_MEASURED = {
    "peak_joint_torque_nm": ("peak joint torque", 250.0, "N m"),
    "peak_joint_speed_rad_s": ("peak joint speed", 15.0, "rad/s"),
    "peak_joint_power_w": ("peak joint power", 1500.0, "W"),
    "max_motor_speed_rpm": ("max motor speed", 3000.0, "rpm"),
}
# The jump height three ways (evrr_model.md §10), as the monitor predicts them at take-off.
HEIGHT_ROWS = (
    ("estimated_height_m", "(a) H: CoM apex above its straight-leg height"),
    ("predicted_torso_rise_m", "(b) torso apex above its crouched start"),
    ("predicted_foot_clearance_m", "(c) foot apex clearance above the ground"),
)
PAPER_Q2_0 = -2.27  # rad: the paper's initial angle (130 deg of flexion, evrr_model.md §7)
TERMINAL = (JumpPhase.DONE, JumpPhase.FAULT)
OPERATOR_NAME = "evrr_jump_operator"
PERIOD_NS = 1_000_000  # config/driver.yaml control_rate_hz (the schedule's time grid)


class Operator(Node):
    """Sends the jump commands and watches the phase and report topics; with the lockstep
    clock it is a participant (evrr_drivers.lockstep_schedule.ScheduleOps)."""

    def __init__(self, state_subscribers: int, lockstep: bool = False) -> None:
        super().__init__(OPERATOR_NAME)
        self.state_subscribers = state_subscribers
        self.permits = PermitPublisher(self, OPERATOR_NAME) if lockstep else None
        self._answered_ns = -1
        self.recorder = RecorderProgress()
        if lockstep:
            self.create_subscription(topics.LOCKSTEP.msg_type, topics.LOCKSTEP.name,
                                     self._on_permit, topics.LOCKSTEP.qos)
        self.phases: list[PhaseTransition] = []
        self.report: JumpReport | None = None
        self.motor_states = 0
        self.knee_states = 0  # the monitor answers motor states: its recorder has the stream
        self.commands = 0  # the controller answers motor states
        self.changed = threading.Condition()
        self.cmd_pub = self.create_publisher(
            topics.JUMP_COMMAND.msg_type, topics.JUMP_COMMAND.name, topics.JUMP_COMMAND.qos)
        self.create_subscription(topics.JUMP_PHASE.msg_type, topics.JUMP_PHASE.name,
                                 self._on_phase, topics.JUMP_PHASE.qos)
        self.create_subscription(topics.JUMP_REPORT.msg_type, topics.JUMP_REPORT.name,
                                 self._on_report, topics.JUMP_REPORT.qos)
        if not lockstep:
            # Readiness in real time (pipeline_up); the lockstep clock waits for its
            # participants itself, and 1 kHz callbacks here would slow it down.
            self.create_subscription(topics.MOTOR_STATE.msg_type, topics.MOTOR_STATE.name,
                                     self._on_motor_state, topics.MOTOR_STATE.qos)
            self.create_subscription(topics.KNEE_STATE.msg_type, topics.KNEE_STATE.name,
                                     self._on_knee_state, topics.KNEE_STATE.qos)
        # Raw: only the stamp is read (the newest answered state, for the lockstep schedule).
        # (Transient-local in lockstep: the clock may reach the first command time before this
        # reader has matched; it then still sees that answer.)
        self.create_subscription(topics.CURRENT_COMMAND.msg_type, topics.CURRENT_COMMAND.name,
                                 self._on_command,
                                 topics.stream_qos(topics.CURRENT_COMMAND, lockstep), raw=True)

    def _on_motor_state(self, _msg) -> None:
        self.motor_states += 1
        if self.motor_states == 1:
            with self.changed:
                self.changed.notify_all()

    def _on_knee_state(self, _msg) -> None:
        self.knee_states += 1
        if self.knee_states == 1:
            with self.changed:
                self.changed.notify_all()

    def _on_command(self, data: bytes) -> None:
        self.commands += 1
        stamp = header_stamp_ns(data)
        if self.commands == 1 or (self.permits is not None and stamp > self._answered_ns):
            with self.changed:
                self._answered_ns = max(self._answered_ns, stamp)
                self.changed.notify_all()

    def _on_permit(self, msg) -> None:
        permit = LockstepPermit.from_msg(msg)
        with self.changed:
            self.recorder.add(permit.participant, permit.until_ns)
            self.changed.notify_all()

    # -- ScheduleOps (lockstep) -----------------------------------------------------------
    def recorded_ns(self) -> int:
        return self.recorder.recorded_ns()

    def permit(self, until_ns: int) -> None:
        self.permits.permit(until_ns)

    def answered_ns(self) -> int:
        return self._answered_ns

    def current_phase(self) -> JumpPhase | None:
        return self.phase

    def pipeline_up(self) -> bool:
        """Driver streaming, controller latched its phase and answering states, monitor
        computing (so recording) the state stream, our commands matched."""
        # The graph (count_subscribers) shows an endpoint before it is matched; on a loaded
        # machine the matching can take seconds, so also require data that has crossed: a
        # knee state (the monitor has the motor states), a current command (the controller
        # has them), and our jump-command publisher matched by controller and recorder.
        return (self.motor_states > 0 and self.phase is not None
                and self.knee_states > 0 and self.commands > 0
                and self.cmd_pub.get_subscription_count() >= 2
                and self.count_subscribers(topics.MOTOR_STATE.name) >= self.state_subscribers)

    def _on_phase(self, msg) -> None:
        t = PhaseTransition.from_msg(msg)
        with self.changed:
            if not self.phases or self.phases[-1] != t:
                self.phases.append(t)
                print(f"  phase {t.previous.value:>11} -> {t.phase.value:<11} ({t.reason})",
                      flush=True)
            self.changed.notify_all()

    def _on_report(self, msg) -> None:
        with self.changed:
            self.report = JumpReport.from_msg(msg)
            self.changed.notify_all()

    @property
    def phase(self) -> JumpPhase | None:
        return self.phases[-1].phase if self.phases else None

    def send(self, kind: JumpCommandKind) -> None:
        self.cmd_pub.publish(JumpCommand(kind).to_msg())

    def wait_for(self, predicate, timeout_s: float) -> bool:
        """Block until predicate() holds (checked on every change, and every 0.1 s)."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(min(left, 0.1))
        return True


def format_report(report: JumpReport, backend: str = "sim") -> str:
    # The sim backend simulates the platform; the canopen backend may drive the real one.
    run = "simulated" if backend in ("sim", "mujoco") else "this run"
    clock = {"lockstep": ", lockstep clock (simulation time)",
             "realtime": ", real-time clock"}.get(report.clock, "")
    lines = ["", f"Jump report (1-DOF platform, {backend} backend{clock})",
             f"  {'':<28} {run:>12}        paper measured"]
    for key, (label, measured, unit) in PAPER_MEASURED.items():
        value = getattr(report, key)
        lines.append(f"  {label:<28} {value:>12.3f} {unit:<6} {measured:>8g} {unit}")
    lines.append("  jump height, predicted at take-off (evrr_model.md §10):")
    for key, label in HEIGHT_ROWS:
        paper = "    0.63 m  (paper, see below)" if key == "predicted_torso_rise_m" else ""
        lines.append(f"    {label:<46} {getattr(report, key):>8.3f} m{paper}")
    lines.append("  " + paper_height_line(report.takeoff_angle_rad))
    lines.append(f"  {'take-off angle':<28} {report.takeoff_angle_rad:>12.3f} rad")
    lines.append(f"  {'take-off time':<28} {report.takeoff_time_s:>12.3f} s")
    lines.append(f"  {'take-off CoM velocity':<28} {report.takeoff_com_velocity_m_s:>12.3f} m/s")
    for phase, dur in report.phase_durations_s.items():
        lines.append(f"  time in {phase:<20} {dur:>12.3f} s")
    if not report.complete:
        lines.append(f"  PARTIAL report: {report.missing}")
    return "\n".join(lines)


def paper_height_line(takeoff_angle: float) -> str:
    """Which height the paper's 63 cm most plausibly is, and why (README "Jump height"),
    with the paper's platform and this run's take-off angle."""
    from evrr_control.monitor.heights import PAPER_JOINT_SPEED, paper_height_check
    from evrr_control.platform_params import default_platform

    q2_to = takeoff_angle if math.isfinite(takeoff_angle) else -0.65
    p = default_platform()
    c = paper_height_check(p.leg, p.plant_params.g, PAPER_Q2_0, q2_to)
    v = c.joint_speed_rad_s
    return (f"paper's 63 cm: most plausibly (b), as {c.stroke_m:.2f} m of the torso's rise is "
            f"the stance stroke: 63 cm needs {v['b']:.1f} rad/s at take-off (paper: ~"
            f"{PAPER_JOINT_SPEED:g} rad/s peak), as (a) or (c) {v['a']:.0f} or {v['c']:.0f} rad/s")


EPILOG = """\
exit codes:
  0        the jump landed: report printed, bag (and plot) written
  1        runtime failure: the pipeline did not come up, positioning or the jump timed out
           or faulted, a node crashed, no report within --timeout, the analysis failed
  2        bad input, before anything is enabled: an option, a params file, a --set
           override, or a node refusing its configuration (its own error message is shown)
  130/143  stopped by SIGINT/SIGTERM (the pipeline shut down in order)
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="evrr_jump", description=__doc__, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", choices=BACKEND_CHOICES, default="sim", help=BACKEND_HELP)
    parser.add_argument("--pipeline", choices=PIPELINE_FORMS, default="composed",
                        help="composed: controller stepped in the driver's 1 kHz cycle, one "
                        "process; processes: driver and controller as separate processes "
                        "(default: %(default)s)")
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="realtime: the 1 kHz loop on the machine's clock; "
                        "lockstep: simulation time owned by the driver, commands at fixed "
                        "simulation times, the same run on any machine (default: "
                        "%(default)s)")
    defaults = LockstepSchedule()
    parser.add_argument("--position-at", type=float, default=defaults.position_at_s,
                        metavar="S", help="lockstep: simulation time of 'position' "
                        f"(default {defaults.position_at_s:g} s)")
    parser.add_argument("--start-at", type=float, default=defaults.start_at_s, metavar="S",
                        help=f"lockstep: simulation time of 'start' (default "
                        f"{defaults.start_at_s:g} s)")
    parser.add_argument("--end-at", type=float, default=defaults.end_at_s, metavar="S",
                        help=f"lockstep: simulation time the run ends (default "
                        f"{defaults.end_at_s:g} s)")
    parser.add_argument("--real-time-factor", type=float, default=None, metavar="F",
                        help="lockstep: at most F simulated seconds per second (0: as fast as "
                        "the nodes allow, the default)")
    parser.add_argument("--out-dir", type=Path, default=None,
                        help="run directory (default runs/<UTC time>)")
    parser.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                        help=CONFIG_DIR_HELP)
    parser.add_argument("--timeout", type=float, default=60.0, metavar="S",
                        help="seconds the whole job may take, start-up to jump report; a "
                        "finite number > 0 (default: %(default)g)")
    parser.add_argument("--no-plot", action="store_true",
                        help="skip the analysis plot jump_analysis.png and the filmstrip "
                        "jump_filmstrip.png in the run directory (default: both are written "
                        "after a landed jump; a filmstrip MuJoCo cannot render is a warning)")
    parser.add_argument("--domain-id", default="auto", metavar="auto|env|N",
                        help="ROS domain of the run: auto (default) leases a domain no other "
                        f"run of ours on this host holds ({RUN_DOMAINS.start}.."
                        f"{RUN_DOMAINS.stop - 1}), so two jobs can never command each other; "
                        "env: ROS_DOMAIN_ID as set (to watch the run from another shell); "
                        f"N: that domain (0..{DOMAIN_ID_MAX})")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="NODE:PARAM=VALUE",
                        help="parameter override on top of the params files, e.g. "
                             "driver_node:canopen.emulate=true (NODE: "
                             f"{', '.join(OVERRIDE_NODES)}); repeatable (default: none)")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.timeout) and args.timeout > 0.0):
        parser.error(f"--timeout {args.timeout!r}: seconds for the whole job, a finite "
                     "number > 0")
    try:
        extra = parse_overrides(args.overrides)
        schedule = LockstepSchedule(args.position_at, args.start_at, args.end_at)
    except ValueError as exc:
        parser.error(str(exc))
    lockstep = args.clock == "lockstep"
    if args.real_time_factor is not None:
        if not lockstep:
            parser.error("--real-time-factor needs --clock lockstep")
        if not (math.isfinite(args.real_time_factor) and args.real_time_factor >= 0.0):
            parser.error(f"--real-time-factor {args.real_time_factor!r}: a number >= 0 "
                         "(0: as fast as the nodes allow)")
        extra.setdefault("driver_node", {})["lockstep.real_time_factor"] = \
            repr(float(args.real_time_factor))
    out_dir = args.out_dir or new_run_dir()
    bag_dir = out_dir / "bag"
    refusal = out_dir_refusal(out_dir)
    if refusal:  # before anything is taken or written: an earlier run's files stay as they are
        print(f"error: {refusal}; {OUT_DIR_HINT}", file=sys.stderr)
        return 2
    refusal = backend_refusal(args.backend, extra)
    if refusal:  # before any process starts: nothing has been enabled
        print(f"error: {refusal}", file=sys.stderr)
        return 2
    cfg = args.config_dir or config_dir()
    for name in ("platform_1dof.yaml", "driver.yaml", "jump_controller.yaml", "monitor.yaml"):
        if not (cfg / name).is_file():
            print(f"error: params file {cfg / name} missing", file=sys.stderr)
            return 2
    try:
        specs = jump_pipeline(cfg, args.backend, bag_dir, extra, form=args.pipeline,
                              clock=args.clock, operators=[OPERATOR_NAME] if lockstep else ())
    except ValueError as exc:
        parser.error(str(exc))
    try:  # the domain is leased once the input has passed every check
        apply_network_defaults()
        lease = choose_domain(args.domain_id)
    except (RosEnvironmentError, DomainLeaseError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # From here on a signal is a request to stop in order (controller, driver, monitor),
    # never an exception half-way through starting or stopping the pipeline.
    interrupted = StopRequest().install()
    refusal = claim_out_dir(out_dir)
    if refusal:
        print(f"error: {refusal}; {OUT_DIR_HINT}", file=sys.stderr)
        return 2
    launcher = Launcher(specs, log_dir=out_dir / "logs")
    print(f"[evrr_jump] starting pipeline ({args.pipeline}, {args.backend} backend, "
          f"{args.clock} clock, ROS domain {os.environ.get(DOMAIN_ID_VAR, '0')}"
          f"{' leased for this run' if lease is not None else ''}), "
          f"logs in {out_dir / 'logs'}", flush=True)
    code = 1
    t_end = time.monotonic() + args.timeout
    launcher.start()
    # --pipeline processes: driver_node starts unconfigured; configure + activate it here.
    brought = launcher.bring_up(interrupted.is_set)
    if brought is not None:  # it refused (its reason is shown): nothing was enabled
        codes = launcher.stop()
        interrupted.ignore_further()
        print(brought[1], file=sys.stderr, flush=True)
        print(f"[evrr_jump] nodes stopped: {codes}", flush=True)
        return brought[0]
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    op = Operator(state_subscribers=2 if args.pipeline == "composed" else 3, lockstep=lockstep)
    spinner = OperatorSpinner(op)
    try:
        if lockstep:
            code = run_lockstep(op, launcher, interrupted, schedule)
        else:
            code = run_sequence(op, launcher, interrupted, t_end)
        failed = launcher.failed()
        if code and failed is not None:
            code = failure_exit_code(failed)
    finally:
        spinner.stop()  # the spin thread ends before the node goes: no callback on a dead handle
        op.destroy_node()
        rclpy.try_shutdown()
        codes = launcher.stop()
        print(f"[evrr_jump] nodes stopped: {codes}", flush=True)
        interrupted.ignore_further()  # the stop is done; the report and plot are quick
    if interrupted.is_set():
        print(f"[evrr_jump] {interrupted.name}: run stopped, pipeline shut down "
              f"(bag: {bag_dir})", file=sys.stderr, flush=True)
        return 128 + interrupted.signum
    if op.report is not None:
        print(format_report(op.report, args.backend), flush=True)
    # out_dir was new or empty: a bag there is this run's, and none means none was recorded.
    print(f"[evrr_jump] bag: {bag_dir}" if bag_dir.exists() else
          f"[evrr_jump] no bag recorded (none in {out_dir})", flush=True)
    if code == 0 and not args.no_plot:
        code = analyse(bag_dir, out_dir)
    return code


def choose_domain(choice: str) -> DomainLease | None:
    """--domain-id: sets ROS_DOMAIN_ID for this process and the nodes it starts; the lease
    (auto) is held until the process ends."""
    if choice == "env":
        return None
    if choice == "auto":
        lease = lease_domain(RUN_DOMAINS)
        os.environ[DOMAIN_ID_VAR] = str(lease.domain_id)
        return lease
    if not valid_domain_id(choice):
        raise RosEnvironmentError(f"--domain-id {choice!r}: auto, env or an integer "
                                  f"0..{DOMAIN_ID_MAX}")
    os.environ[DOMAIN_ID_VAR] = choice
    return None


class OperatorSpinner:
    """Spins the operator node in a thread until stop(); stop() returns once the thread has
    left the executor, so destroying the node cannot race a callback."""

    def __init__(self, node: Node) -> None:
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(node)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="operator-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._done.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self._done.set()
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)  # before rclpy.shutdown, or the process aborts


def run_sequence(op: Operator, launcher: Launcher, interrupted: StopRequest,
                 t_end: float) -> int:
    def left() -> float:
        return max(0.0, t_end - time.monotonic())

    reported: list[str] = []

    def alive() -> bool:
        failed = launcher.failed()
        if failed is not None and not reported:  # once, with the cause from its log
            reported.append(failed.spec.name)
            print(failure_report(failed), file=sys.stderr)
        return failed is None and not interrupted.is_set()

    # Readiness: the driver streams motor state, the controller has latched its phase and the
    # monitor (recorder) publishes; only then does anything move.
    if not op.wait_for(lambda: op.pipeline_up() or not alive(), min(30.0, left())):
        print(f"error: the pipeline did not come up (motor states {op.motor_states}, phase "
              f"{op.phase}, knee states from the monitor {op.knee_states}, current commands "
              f"{op.commands}, jump-command subscribers {op.cmd_pub.get_subscription_count()})",
              file=sys.stderr)
        return 1
    if not alive():
        return 1
    # Graph discovery can precede endpoint matching by a moment: let the matches settle so
    # the bag holds the run from its first command.
    time.sleep(0.5)
    print("[evrr_jump] positioning", flush=True)
    op.send(JumpCommandKind.POSITION)
    if not op.wait_for(lambda: op.phase in (JumpPhase.READY, JumpPhase.FAULT) or not alive(),
                       min(20.0, left())):
        print(f"error: not positioned in time (phase {op.phase})", file=sys.stderr)
        return 1
    if op.phase != JumpPhase.READY:
        print(f"error: positioning ended in {op.phase}", file=sys.stderr)
        return 1
    print("[evrr_jump] jump", flush=True)
    op.send(JumpCommandKind.START)
    if not op.wait_for(lambda: op.phase in TERMINAL or not alive(), min(20.0, left())):
        print(f"error: the jump did not finish in time (phase {op.phase})", file=sys.stderr)
        return 1
    # The monitor reports once it has processed the jump's last state; on a loaded machine it
    # runs behind the stream, so wait for it as long as the job's time allows.
    if not op.wait_for(lambda: op.report is not None or not alive(), left()):
        print("error: no jump report from the monitor within the job's --timeout",
              file=sys.stderr)
        return 1
    if op.phase == JumpPhase.FAULT:
        print(f"error: the jump ended in a fault: {op.phases[-1].reason}", file=sys.stderr)
        return 1
    report = op.report
    if report is None or not math.isfinite(report.estimated_height_m):
        return 1
    return 0


def run_lockstep(op: Operator, launcher: Launcher, interrupted: StopRequest,
                 schedule: LockstepSchedule) -> int:
    """The jump on the lockstep clock (commands at fixed simulation times); then the report."""
    def alive() -> bool:
        return launcher.failed() is None and not interrupted.is_set()

    try:
        phase = run_schedule(op, schedule, PERIOD_NS, alive,
                             log=lambda text: print(f"[evrr_jump] {text}", flush=True))
    except ScheduleError as exc:
        failed = launcher.failed()
        if failed is not None:
            print(failure_report(failed), file=sys.stderr)
        print(f"error: {exc}", file=sys.stderr)
        return 1
    # The monitor has recorded the run's end (run_schedule waited for it): its report is out.
    if not op.wait_for(lambda: op.report is not None or not alive(), 30.0):
        print("error: no jump report from the monitor", file=sys.stderr)
        return 1
    if phase is JumpPhase.FAULT:
        print(f"error: the jump ended in a fault: {op.phases[-1].reason}", file=sys.stderr)
        return 1
    report = op.report
    return 0 if report is not None and math.isfinite(report.estimated_height_m) else 1


RUN_ENTRIES = ("bag", "logs", "jump_analysis.png", "jump_filmstrip.png")  # a run's --out-dir
OUT_DIR_HINT = ("nothing was started and nothing in it was changed; give --out-dir a directory "
                "that does not exist yet (or an empty one), or leave --out-dir out for a new "
                "runs/<UTC time>")


def new_run_dir(root: Path = Path("runs")) -> Path:
    """runs/<UTC time>, with -2, -3, ... when a run of the same second already has it."""
    base = root / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def out_dir_refusal(out_dir: Path) -> str:
    """Why out_dir cannot take this run ('' when it can). A run goes only into a new or empty
    directory: its logs would overwrite an earlier run's and its bag could not be written."""
    if not out_dir.exists():
        return ""
    if not out_dir.is_dir():
        return f"--out-dir {out_dir} exists and is not a directory"
    try:
        held = sorted(p.name for p in out_dir.iterdir())
    except OSError as exc:
        return f"--out-dir {out_dir}: cannot read it: {exc.strerror or exc}"
    if not held:
        return ""
    what = "already holds a run" if set(held) & set(RUN_ENTRIES) else "is not empty"
    shown = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
    return f"--out-dir {out_dir} {what} ({shown})"


def claim_out_dir(out_dir: Path) -> str:
    """Create out_dir/logs exclusively ('' on success, else why not): of two runs started on
    one directory at once, the second is refused here, before it opens any log."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "logs").mkdir()
    except FileExistsError:
        return out_dir_refusal(out_dir) or f"--out-dir {out_dir} is taken by another run"
    except OSError as exc:
        return f"--out-dir {out_dir}: cannot create it: {exc.strerror or exc}"
    return ""


def analyse(bag_dir: Path, out_dir: Path) -> int:
    """The analysis plot and the filmstrip of the run; a filmstrip that cannot be rendered
    (no MuJoCo or OSMesa here) is a warning: the jump and its report stand."""
    from evrr_control.analysis.analyze_cli import EXIT_FILMSTRIP, FILMSTRIP_NAME
    from evrr_control.analysis.analyze_cli import main as analyze_main

    png, film = out_dir / "jump_analysis.png", out_dir / FILMSTRIP_NAME
    code = analyze_main([str(bag_dir), "--png", str(png), "--filmstrip", str(film)])
    made = code == 0
    if code == EXIT_FILMSTRIP:
        print("[evrr_jump] warning: no filmstrip (the reason above); the jump, its report and "
              "the plot are complete", file=sys.stderr, flush=True)
        code = 0
    if code == 0:
        print(f"[evrr_jump] plot: {png}", flush=True)
    if made:
        print(f"[evrr_jump] filmstrip: {film}", flush=True)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
