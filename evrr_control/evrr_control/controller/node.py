"""jump_controller: the phase state machine on the topics (evrr_model.md §7).

Subscribes /evrr/motor_state (answers every state at once, from the callback, with a
/evrr/current_command stamped with the state's stamp), /evrr/drive_status (only the status of
its `axis`, default knee: a driver of N axes publishes one per axis) and /evrr/jump_command;
publishes every phase transition on /evrr/jump_phase (latched) and the power-state requests
the state machine makes on /evrr/drive_request. A timer faults the controller when the
motor-state stream stops for stale_state_ms (wall clock; simulation time with use_sim_time,
the driver's lockstep clock).

Composed (jump_pipeline), the controller is stepped inside the driver's cycle: it reads the
drive status from the cycle and hands its drive requests to it directly, so a request made
while answering state n acts at cycle n+1, as a command does. Separate, with use_sim_time
(lockstep), it is a lockstep participant (permit: unbounded; its answers pace the clock), and
everything it sends while answering a state reaches the driver before the answer: drive
requests are published first and acknowledged (reliable QoS) before the command goes out.

    jump_controller --ros-args --params-file FILE ... [-p jump_controller:executor:=single]

(parameter `executor`, default events: rclpy's EventsExecutor, the lowest state -> command
latency; read from the declared parameter like every node's: evrr_msgs_py.runtime.)

Exit codes (evrr_msgs_py.runtime): 0 clean, 2 bad parameters (before anything is published),
1 runtime failure.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

from evrr_msgs_py.drive import (
    ContractError,
    CurrentCommand,
    DriveRequest,
    DriveRequestKind,
    DriveStatus,
    MotorState,
)
from evrr_msgs_py.jump import JumpCommand, JumpCommandKind, JumpPhase, PhaseTransition
from evrr_msgs_py.lockstep import PermitPublisher
from evrr_msgs_py.node_help import ParamSection, help_requested, print_node_help, summary_of
from evrr_msgs_py.params import declare_parameters
from evrr_msgs_py.runtime import ConfigurationError, EvrrNode, run_node
from evrr_msgs_py.sched import raise_threads, restore_threads
from evrr_msgs_py.stamps import NS_PER_S
from evrr_msgs_py.topics import (
    CURRENT_COMMAND,
    DRIVE_REQUEST,
    DRIVE_STATUS,
    JUMP_COMMAND,
    JUMP_PHASE,
    MOTOR_STATE,
    TopicSpec,
    stream_qos,
)
from rclpy.duration import Duration
from rclpy.serialization import deserialize_message
from std_srvs.srv import Trigger

from evrr_msgs_py import qos

from ..platform_params import model_help_section
from ..recording.recorder import CdrTemplate, serialize_for_bag
from .config import (
    AXIS_PARAM,
    CONTROLLER_PARAM_SPECS,
    EXECUTOR_PARAM,
    NODE_NAME,
    PROCESS_PARAM_SPECS,
)
from .core import CommandResult, StepOutput, make_cycle_hook
from .factory import ALL_PARAM_SPECS, build_state_machine
from .outlet import OrderedOutlet

# Lockstep: how long a drive request may take to reach every reader before the answer goes out.
REQUEST_ACK_TIMEOUT = Duration(seconds=5.0)


class JumpControllerNode(EvrrNode):
    """composed=True: stepped by the driver's loop through cycle_hook() (no motor-state
    subscription, no command publisher: the driver publishes the commands it applies)."""

    def __init__(self, name: str = NODE_NAME, composed: bool = False) -> None:
        super().__init__(name)
        self.composed = composed
        self.lockstep = self.uses_sim_time
        self._cycle = None  # composed: the driver's cycle (bind_cycle)
        self._raised_threads: list[int] = []  # set to SCHED_FIFO here, set back in close()
        where = f"node '{self.get_fully_qualified_name()}'"
        # All validation first: a bad configuration raises before any topic exists.
        # Composed, the process and its executor are the driver's: no `executor` here (a -p
        # for it is refused as unknown rather than silently ignored).
        values = declare_parameters(self, [s for s in ALL_PARAM_SPECS
                                           if not (composed and s.name == EXECUTOR_PARAM)])
        self.machine = build_state_machine(values, where)
        self.axis = str(values[AXIS_PARAM])
        self._foreign_axes: set[str] = set()  # axes whose statuses were ignored (logged once)
        cfg = self.machine.config
        log = self.get_logger()

        self._cmd_pub = None if composed else self.create_publisher(
            CURRENT_COMMAND.msg_type, CURRENT_COMMAND.name,
            stream_qos(CURRENT_COMMAND, self.lockstep))
        self._phase_pub = self._publisher(JUMP_PHASE)
        # Lockstep: one sample of writer history, so every request carries a heartbeat and is
        # acknowledged within a round trip (see qos.ACKED_REQUEST).
        self._request_pub = self.create_publisher(
            DRIVE_REQUEST.msg_type, DRIVE_REQUEST.name,
            qos.ACKED_REQUEST if self.lockstep else DRIVE_REQUEST.qos)
        # Outgoing commands as exact CDR bytes from a template (no per-cycle message build, and
        # zeroed padding: the same run gives the same bytes).
        self._cmd_cdr = CdrTemplate(lambda st, v: CurrentCommand(st, v[0]).to_msg(), 1)
        # Last state: monotonic receive time [s], or (lockstep) its simulation-time stamp.
        self._last_rx = self._stale_clock()
        self._bad_states = 0
        self._outlet: OrderedOutlet[PhaseTransition] | None = None
        if composed:
            # The loop thread only enqueues; a thread of the outlet's publishes, in order (every
            # transition goes through it, whichever thread made it), with any executor.
            self._outlet = OrderedOutlet(
                self._publish_transition, f"{name}-transitions",
                lambda exc: log.error(f"phase transition not published: {exc}"))
        else:
            # Before the motor state: a status and a state ready together are served in
            # creation order, and the driver sends status n before state n.
            self._subscribe(DRIVE_STATUS, self._on_drive_status)
            # The contract's intake profile, not the stream's: see qos.STATE_INTAKE. Taken as
            # bytes: a state in the one-joint layout every driver publishes is read straight
            # from them (~1 us, where a message object costs ~15 us), anything else decoded.
            self._state_layout = CdrTemplate(lambda st, v: MotorState(st, *v).to_msg(), 3)
            self.create_subscription(
                MOTOR_STATE.msg_type, MOTOR_STATE.name, self._on_motor_state_bytes,
                qos.late_joining(qos.STATE_INTAKE) if self.lockstep else qos.STATE_INTAKE,
                raw=True)
            # The command's bytes straight to the publisher's handle (publish() adds a type
            # dispatch and a guard per call); callbacks end before the node is destroyed.
            self._publish_command = self._cmd_pub.handle.publish_raw
        self._subscribe(JUMP_COMMAND, self._on_jump_command)
        for kind in JumpCommandKind:  # the same commands with an answer
            self.create_service(Trigger, f"~/{kind.value}", self._command_service(kind))
        # The driver has its own (faster) command watchdog; this one catches a dead state stream.
        self.create_timer(max(0.002, cfg.stale_state_s / 2.0), self._watchdog)

        self._publish_transition(PhaseTransition(JumpPhase.IDLE, JumpPhase.IDLE,
                                                 "controller started",
                                                 self.get_clock().now().nanoseconds))
        if self.lockstep and not composed:
            # Ready: the clock may start; it then waits for our answer to every state.
            self._permits = PermitPublisher(self, self.get_name())
            self._permits.forever()
        # Last, so the middleware's threads exist; composed, the driver's loop set-up does it.
        # Not in lockstep: nothing there is real time.
        priority = 0 if self.lockstep else int(values["executor_sched_priority"])
        if priority and not composed:
            self._raised_threads, warnings = raise_threads(priority)
            for warning in warnings:
                log.warning(warning)
        log.info(f"jump controller ready: q2_0 = {cfg.q2_0:g} rad, take-off detection at "
                 f"{cfg.q2_takeoff_detect:g} rad, iq_peak = {cfg.iq_peak:g} A, auto_start = "
                 f"{cfg.auto_start}, clock {'lockstep (sim time)' if self.lockstep else 'realtime'}"
                 f", threads at SCHED_FIFO {priority}: {len(self._raised_threads)}")

    def close(self) -> None:
        # After the driver's close (run_nodes closes in reverse): its last cycles' transitions
        # are queued by now and published before the publishers go.
        if self._outlet is not None and not self._outlet.close():
            self.get_logger().warning("phase transitions still queued at close")
        restore_threads(self._raised_threads)
        self._raised_threads = []

    def _publisher(self, spec: TopicSpec):
        return self.create_publisher(spec.msg_type, spec.name, spec.qos)

    def _subscribe(self, spec: TopicSpec, callback, qos_profile=None) -> None:
        self.create_subscription(spec.msg_type, spec.name, callback,
                                 spec.qos if qos_profile is None else qos_profile)

    # -- callbacks ----------------------------------------------------------------------------
    def _stale_clock(self, stamp_ns: int | None = None) -> float:
        """Now [s] on the staleness clock: the monotonic clock, or simulation time (lockstep),
        where a state's own stamp is the time it arrived."""
        if not self.lockstep:
            return time.monotonic()
        ns = self.get_clock().now().nanoseconds if stamp_ns is None else stamp_ns
        return ns / NS_PER_S

    def _on_motor_state_bytes(self, data: bytes) -> None:
        decoded = self._state_layout.decode(data)
        if decoded is not None:
            stamp_ns, (angle, speed, iq) = decoded
            self._on_state(MotorState(stamp_ns, angle, speed, iq))
            return
        try:
            msg = deserialize_message(data, MOTOR_STATE.msg_type)
        except Exception as exc:  # not CDR of the contract type
            self._malformed_state(exc)
            return
        self._on_motor_state(msg)

    def _on_motor_state(self, msg) -> None:
        try:
            state = MotorState.from_msg(msg)
        except ContractError as exc:
            self._malformed_state(exc)
            return
        self._on_state(state)

    def _malformed_state(self, exc: Exception) -> None:
        # Not answered: the stale watchdog faults if only bad states keep coming.
        self._bad_states += 1
        if self._bad_states == 1 or self._bad_states % 1000 == 0:
            self.get_logger().error(f"malformed motor state ignored ({self._bad_states}): {exc}")

    def _on_state(self, state: MotorState) -> None:
        self._last_rx = self._stale_clock(state.stamp_ns)
        out = self.machine.step(state)
        # Effects first: the driver has a drive request before the command answering it.
        self._publish_effects(out)
        self._publish_command(self._cmd_cdr(state.stamp_ns, (out.iq_command,)))

    def bind_cycle(self, cycle) -> None:
        """Composed: the driver's DriverCycle, before its loop starts (DriverNode(bind_cycle=)).
        The cycle steps its hook with its first axis's state: ConfigurationError (the
        driver's configure fails with it) when that is not this controller's `axis`."""
        axes = tuple(cycle.axes)
        if axes[0] != self.axis:
            raise ConfigurationError(
                f"node '{self.get_fully_qualified_name()}': parameter '{AXIS_PARAM}' is "
                f"'{self.axis}', but composed the controller jumps the driver's first axis, "
                f"'{axes[0]}' (its axes: {', '.join(axes)})")
        self._cycle = cycle

    def cycle_hook(self):
        """The in-process hook for DriverNode(cycle_hook=...): state -> Iq command [A]."""
        lockstep = self.lockstep

        def on_output(state, out: StepOutput) -> None:
            self._last_rx = state.stamp_ns / NS_PER_S if lockstep else time.monotonic()
            if out.drive_request is not None and self._cycle is not None:
                # Straight to the cycle: applied at the next one, like the command.
                self._cycle.submit_request(out.drive_request)
                out = StepOutput(out.iq_command, out.q2, out.omega_j, out.transition)
            if out.transition is not None:
                self._outlet.put(out.transition)

        def drive_status():
            cycle = self._cycle
            # The first axis's: this controller's (bind_cycle checked it).
            return cycle.status if cycle is not None else None

        return make_cycle_hook(self.machine, on_output=on_output, drive_status=drive_status)

    def _on_drive_status(self, msg) -> None:
        try:
            status = DriveStatus.from_msg(msg)
        except ContractError as exc:
            self.get_logger().error(f"malformed drive status ignored: {exc}")
            return
        if status.axis != self.axis:
            # Another axis of the same driver: not ours (its fault safe-stops every axis,
            # and our own axis's status says so).
            if status.axis not in self._foreign_axes:
                self._foreign_axes.add(status.axis)
                self.get_logger().info(f"drive status of axis '{status.axis}' ignored (this "
                                       f"controller's axis: '{self.axis}')")
            return
        self.machine.set_drive_status(status)

    def _on_jump_command(self, msg) -> None:
        try:
            command = JumpCommand.from_msg(msg)
        except ContractError as exc:
            self.get_logger().warning(f"rejected jump command: {exc}")
            return
        self._execute(command.kind)

    def _execute(self, kind: JumpCommandKind) -> CommandResult:
        """One jump command, from the topic or a service: the result says accepted or why not."""
        log = self.get_logger()
        result = self.machine.handle_command(kind)
        if result.accepted:
            log.info(f"jump command '{kind.value}' accepted: {result.reason}")
        else:
            log.warning(f"rejected jump command '{kind.value}': {result.reason}")
        # The request before the transition: whoever waits for the transition (an operator
        # holding the lockstep clock) finds the request at the driver already.
        if result.drive_request is not None:
            self._request(result.drive_request)
        if result.transition is not None:
            self._publish_transition(result.transition)
        return result

    def _command_service(self, kind: JumpCommandKind):
        """~/position, ~/start, ~/abort, ~/reset (std_srvs/Trigger): success = accepted, the
        message = the reason (what was done, or why it was refused)."""
        def serve(request, response):
            result = self._execute(kind)
            response.success = result.accepted
            response.message = result.reason
            return response
        return serve

    def _watchdog(self) -> None:
        out = self.machine.check_stale(self._stale_clock() - self._last_rx)
        if out is not None:
            self._publish_effects(out)

    # -- outputs ------------------------------------------------------------------------------
    def _publish_effects(self, out: StepOutput) -> None:
        if out.drive_request is not None:
            self._request(out.drive_request)
        if out.transition is not None:
            if self._outlet is not None:
                self._outlet.put(out.transition)
            else:
                self._publish_transition(out.transition)

    def _request(self, kind: DriveRequestKind) -> None:
        if self._cycle is not None:  # composed: the driver's cycle takes it directly
            self._cycle.submit_request(kind)
            return
        self._request_pub.publish(DriveRequest(kind).to_msg())
        if self.lockstep and not self._request_pub.wait_for_all_acked(REQUEST_ACK_TIMEOUT):
            self.get_logger().warning(f"lockstep: drive request '{kind.value}' not acknowledged "
                                      f"within {REQUEST_ACK_TIMEOUT.nanoseconds / 1e9:g} s")

    def _publish_transition(self, tr: PhaseTransition) -> None:
        self._phase_pub.publish(serialize_for_bag(tr.to_msg()))
        text = f"phase {tr.previous.value} -> {tr.phase.value}: {tr.reason} (q2 = {tr.q2:.4f} rad)"
        if tr.phase is JumpPhase.FAULT:
            self.get_logger().error(text)
        else:
            self.get_logger().info(text)


def controller_help_section() -> ParamSection:
    return ParamSection("parameters of jump_controller (config/jump_controller.yaml; the "
                        "README's \"jump_controller\" table)",
                        [*CONTROLLER_PARAM_SPECS, *PROCESS_PARAM_SPECS])


HELP_SUMMARY = (
    f"{summary_of(__doc__)}\n\nTakes /evrr/jump_command (position | start | abort | reset): "
    "'position' enables the drive and moves the knee to q2_0 (READY), 'start' fires the burst "
    "(Iq = iq_peak) up to take-off detection, then flight PD and landing; with auto_start: "
    "true it positions and jumps by itself. Answers every /evrr/motor_state with a "
    "/evrr/current_command; every phase transition on /evrr/jump_phase.")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    if help_requested(args):  # before anything touches ROS: --help never starts the node
        return print_node_help(
            NODE_NAME, HELP_SUMMARY, [controller_help_section(), model_help_section()],
            example=f"{NODE_NAME} --ros-args --params-file config/platform_1dof.yaml "
                    "--params-file config/jump_controller.yaml -p jump_controller:q2_0:=-2.0")
    return run_node(JumpControllerNode, args)  # its declared `executor` (evrr_msgs_py.runtime)


if __name__ == "__main__":
    raise SystemExit(main())
