"""A scripted jump on the model's PlatformPlant, as the topic stream a real run records.

No ROS process involved: a reference recording for the analysis and the bag tools (tests,
demos). The script: hold q2_0 (PD, 'ready'), burst at the commanded Iq (the drive delivers
MotorModel.achievable_current) until the take-off-detection angle, PD to the flight angle,
touchdown, PD through the landing, done. Every cycle yields the motor state, the command
answering it and the simulated ground truth; every phase change a PhaseTransition.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from evrr_msgs_py.drive import CurrentCommand, MotorState
from evrr_msgs_py.jump import JumpPhase, PhaseTransition
from evrr_msgs_py.sim import SimTruth
from evrr_msgs_py.topics import TopicSpec

from evrr_msgs_py import topics

from ..model.plant import PlatformPlant
from ..platform_params import Platform, default_platform


@dataclass(frozen=True)
class ScriptedJump:
    q2_0: float = -2.27
    q2_takeoff_detect: float = -0.65
    q2_flight: float = -1.0
    iq_burst: float = 92.0
    ready_s: float = 0.2
    landing_s: float = 0.4
    kp: float = 600.0  # N m/rad at the joint
    kd: float = 25.0  # N m s/rad
    dt: float = 1e-3
    start_ns: int = 1_700_000_000_000_000_000
    max_s: float = 3.0


@dataclass(frozen=True)
class Event:
    spec: TopicSpec
    msg: Any  # rclpy message
    log_time_ns: int


def scripted_jump(platform: Platform | None = None, script: ScriptedJump | None = None,
                  with_truth: bool = True) -> Iterator[Event]:
    """The events of one jump in time order (log time = stamp + 0.2 ms)."""
    p = platform or default_platform()
    s = script or ScriptedJump()
    plant = PlatformPlant(p.leg, p.transmission, p.motor, p.plant_params, dt=s.dt, q2_0=s.q2_0)
    kt = p.kt
    phase, prev = JumpPhase.READY, JumpPhase.POSITIONING
    phase_since = 0.0
    was_flying = False
    state = plant.state
    period_ns = round(s.dt * 1e9)
    lag_ns = 200_000

    def transition(new: JumpPhase, reason: str, stamp: int) -> Event:
        nonlocal phase, prev, phase_since
        prev, phase = phase, new
        phase_since = state.t
        return Event(topics.JUMP_PHASE, PhaseTransition(new, prev, reason, stamp,
                                                        state.q2).to_msg(), stamp + lag_ns)

    yield Event(topics.JUMP_PHASE, PhaseTransition(JumpPhase.READY, JumpPhase.POSITIONING,
                                                   "settled", s.start_ns, s.q2_0).to_msg(),
                s.start_ns + lag_ns)
    iq_cmd = 0.0
    n_max = int(s.max_s / s.dt)
    for n in range(n_max):
        stamp = s.start_ns + n * period_ns
        k = float(p.transmission.ratio(state.q2))
        iq_act = p.motor.achievable_current(iq_cmd, state.omega_m)
        yield Event(topics.MOTOR_STATE, MotorState(stamp, state.theta_m, state.omega_m,
                                                   iq_act).to_msg(), stamp + lag_ns)
        if with_truth:
            yield Event(topics.SIM_TRUTH, SimTruth(
                stamp, state.q2, state.q2_dot, state.y_com, state.y_com_dot, state.hip_height,
                state.ground_force, state.in_contact).to_msg(), stamp + lag_ns)
        # The controller's answer to this state.
        if phase == JumpPhase.READY and state.t - phase_since >= s.ready_s:
            yield transition(JumpPhase.BURST, "start command", stamp)
        elif phase == JumpPhase.BURST and state.q2 >= s.q2_takeoff_detect:
            yield transition(JumpPhase.FLIGHT, "take-off angle reached", stamp)
        elif phase == JumpPhase.FLIGHT:
            was_flying = was_flying or not state.in_contact
            if was_flying and state.in_contact:
                yield transition(JumpPhase.LANDING, "touchdown", stamp)
        elif phase == JumpPhase.LANDING and state.t - phase_since >= s.landing_s:
            yield transition(JumpPhase.DONE, "settled", stamp)
            return
        if phase == JumpPhase.BURST:
            iq_cmd = s.iq_burst
        else:
            target = s.q2_0 if phase == JumpPhase.READY else s.q2_flight
            gravity = (p.leg.total_mass * p.plant_params.g * float(p.leg.com_jacobian(state.q2))
                       if state.in_contact else 0.0)
            tau_j = s.kp * (target - state.q2) - s.kd * state.q2_dot + gravity
            iq_cmd = max(-s.iq_burst, min(s.iq_burst, tau_j / (k * kt)))
        yield Event(topics.CURRENT_COMMAND, CurrentCommand(stamp, iq_cmd).to_msg(),
                    stamp + lag_ns + 100_000)
        state = plant.step(kt * p.motor.achievable_current(iq_cmd, state.omega_m))
        if not math.isfinite(state.q2):
            raise RuntimeError("scripted jump diverged")
