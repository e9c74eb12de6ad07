"""The jump controller's core stepped against the model's PlatformPlant: a whole jump.

The "drive" here is deliberately simple (no evrr_drivers): a command answers the state of
cycle n and is applied during cycle n+1 (as in the pipeline), clipped to the current the motor
can push at its speed (MotorModel.achievable_current: current limit, power and back-EMF
limits), an 18-bit encoder, and a CiA 402 power state reduced to what the controller sees:
OPERATION_ENABLED two cycles after an enable request, QUICK_STOP_ACTIVE (zero current) after
a quick stop, SWITCH_ON_DISABLED after a disable. The default parameters
(config/jump_controller.yaml) must take this plant through the whole phase sequence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from evrr_control.controller import JumpStateMachine, load_config
from evrr_control.model.plant import PlatformPlant
from evrr_control.platform_params import default_platform
from evrr_msgs_py.drive import DriveRequestKind, DriveState, DriveStatus, MotorState
from evrr_msgs_py.jump import JumpCommandKind, JumpPhase

PLATFORM = default_platform()
CONFIG_FILE = Path(__file__).resolve().parents[1] / "config" / "jump_controller.yaml"
ENCODER_STEP = 2 * math.pi / 2**18
DT = 1e-3
T0_NS = 3 * 10**9
JUMP = [JumpPhase.POSITIONING, JumpPhase.READY, JumpPhase.BURST, JumpPhase.FLIGHT,
        JumpPhase.LANDING, JumpPhase.DONE]


def file_values() -> dict:
    return yaml.safe_load(CONFIG_FILE.read_text())["jump_controller"]["ros__parameters"]


class SimpleDrive:
    def __init__(self) -> None:
        self.state = DriveState.SWITCH_ON_DISABLED
        self._enable_in: int | None = None
        self.iq = 0.0

    def request(self, kind: DriveRequestKind | None) -> None:
        if kind is DriveRequestKind.ENABLE:
            self._enable_in = 2
        elif kind is DriveRequestKind.QUICK_STOP:
            self.state, self._enable_in = DriveState.QUICK_STOP_ACTIVE, None
        elif kind in (DriveRequestKind.DISABLE, DriveRequestKind.FAULT_RESET):
            self.state, self._enable_in = DriveState.SWITCH_ON_DISABLED, None

    def status(self) -> DriveStatus:
        return DriveStatus(self.state, 0x0027 if self.state is DriveState.OPERATION_ENABLED
                           else 0x0040)

    def apply(self, iq_command: float, omega_m: float) -> float:
        """The current during the next period (zero unless OPERATION_ENABLED)."""
        if self._enable_in is not None:
            self._enable_in -= 1
            if self._enable_in <= 0:
                self.state, self._enable_in = DriveState.OPERATION_ENABLED, None
        cmd = iq_command if self.state is DriveState.OPERATION_ENABLED else 0.0
        self.iq = PLATFORM.motor.achievable_current(cmd, omega_m)
        return self.iq


@dataclass
class Sample:
    t: float
    phase: JumpPhase  # after the step (before a command handled in the same cycle)
    q2_measured: float
    q2: float  # plant truth
    omega_m: float
    iq_command: float
    iq_applied: float  # during the following period
    in_contact: bool
    y_com: float
    at_hard_stop: bool


@dataclass
class Run:
    machine: JumpStateMachine
    samples: list[Sample] = field(default_factory=list)
    transitions: list = field(default_factory=list)  # (sample index, PhaseTransition)

    @property
    def phases(self) -> list[JumpPhase]:
        return [tr.phase for _, tr in self.transitions]

    def during(self, *phases: JumpPhase) -> list[Sample]:
        return [s for s in self.samples if s.phase in phases]


def simulate(values: dict | None = None, q2_start: float = -2.27, t_end: float = 5.0,
             command_at: float = 0.2, inject=None) -> Run:
    """Run the controller on the plant; 'position' at command_at, 'start' once READY."""
    cfg = load_config(file_values() | (values or {}), PLATFORM)
    sm = JumpStateMachine.from_platform(cfg, PLATFORM)
    plant = PlatformPlant(PLATFORM.leg, PLATFORM.transmission, PLATFORM.motor,
                          PLATFORM.plant_params, dt=DT, q2_0=q2_start)
    drive = SimpleDrive()
    run = Run(sm)
    started = False
    ps = plant.state
    for i in range(int(t_end / DT)):
        t = i * DT
        if not cfg.auto_start and i == round(command_at / DT):
            res = sm.handle_command(JumpCommandKind.POSITION)
            assert res.accepted, res.reason
            drive.request(res.drive_request)
            run.transitions.append((len(run.samples), res.transition))
        theta = round(ps.theta_m / ENCODER_STEP) * ENCODER_STEP
        state = MotorState(T0_NS + i * 1_000_000, theta, ps.omega_m, drive.iq)
        out = sm.step(state, drive.status())
        drive.request(out.drive_request)
        phase = sm.phase  # the phase this command was computed in
        if out.transition is not None:
            run.transitions.append((len(run.samples), out.transition))
        if not started and not cfg.auto_start and sm.phase is JumpPhase.READY:
            started = True
            res = sm.handle_command(JumpCommandKind.START)
            assert res.accepted, res.reason
            run.transitions.append((len(run.samples), res.transition))
        if inject is not None:
            inject(t, sm, drive)
        iq = drive.apply(out.iq_command, ps.omega_m)
        run.samples.append(Sample(t, phase, out.q2, ps.q2, ps.omega_m, out.iq_command, iq,
                                  ps.in_contact, ps.y_com, ps.at_hard_stop))
        ps = plant.step(PLATFORM.kt * iq)
        if sm.phase in (JumpPhase.DONE, JumpPhase.FAULT) and len(run.samples) > 1 and \
                t > run.samples[run.transitions[-1][0]].t + 0.2:
            break
    return run


@pytest.fixture(scope="module")
def nominal() -> Run:
    return simulate()


def test_the_defaults_run_the_whole_phase_sequence(nominal):
    assert nominal.phases == JUMP, [(tr.phase.value, tr.reason) for _, tr in nominal.transitions]


def test_the_burst_commands_iq_peak_and_the_platform_takes_off(nominal):
    cfg = nominal.machine.config
    burst = nominal.during(JumpPhase.BURST)
    assert len(burst) > 100  # ~0.25 s at 1 kHz
    assert all(s.iq_command == cfg.iq_peak for s in burst)
    # Late in the burst the motor cannot push the command (back-EMF): actual < command.
    assert min(s.iq_applied for s in burst) < 0.8 * cfg.iq_peak
    airborne = [s for s in nominal.samples if not s.in_contact]
    assert airborne, "never left the ground"
    apex = max(s.y_com for s in nominal.samples)
    height = apex - PLATFORM.leg.com_height_straight
    assert height > 0.15, f"jump height {height:.3f} m"


def test_take_off_detected_on_the_first_sample_past_the_angle(nominal):
    cfg = nominal.machine.config
    idx, tr = next((i, tr) for i, tr in nominal.transitions if tr.phase is JumpPhase.FLIGHT)
    burst_start = next(i for i, tr in nominal.transitions if tr.phase is JumpPhase.BURST)
    first_past = next(i for i in range(burst_start + 1, len(nominal.samples))
                      if nominal.samples[i].q2_measured >= cfg.q2_takeoff_detect)
    assert idx == first_past
    assert tr.q2 >= cfg.q2_takeoff_detect
    assert nominal.samples[idx].iq_command < 0.0  # braking from that same cycle


def test_the_knee_is_braked_before_the_straight_hard_stop(nominal):
    after = nominal.during(JumpPhase.FLIGHT, JumpPhase.LANDING, JumpPhase.DONE)
    assert not any(s.at_hard_stop for s in after)
    assert max(s.q2 for s in after) < PLATFORM.plant_params.q2_max - 0.05


def test_limits_are_respected_throughout(nominal):
    cfg = nominal.machine.config
    assert max(abs(s.iq_command) for s in nominal.samples) <= cfg.iq_limit_a
    assert max(abs(s.omega_m) for s in nominal.samples) < 0.9 * cfg.motor_speed_limit
    q = [s.q2 for s in nominal.samples]
    assert cfg.q2_limit_min < min(q) and max(q) < cfg.q2_limit_max


def test_touchdown_is_detected_shortly_after_the_foot_lands(nominal):
    sm = nominal.machine
    first_air = next(i for i, s in enumerate(nominal.samples) if not s.in_contact)
    landed = next(i for i in range(first_air, len(nominal.samples))
                  if nominal.samples[i].in_contact)
    t_land = nominal.samples[landed].t
    t_detect = (sm.touchdown_stamp_ns - T0_NS) * 1e-9
    assert t_land - 0.002 <= t_detect <= t_land + 0.030, (t_land, t_detect)


def test_landing_settles_at_the_landing_angle(nominal):
    cfg = nominal.machine.config
    done = nominal.during(JumpPhase.DONE)
    assert done
    assert abs(done[-1].q2 - cfg.q2_landing) < cfg.landing_settle_tol
    assert all(s.in_contact for s in done)


def test_positioning_lifts_the_load_from_the_flexion_stop():
    run = simulate(q2_start=-2.79, t_end=6.0)
    assert run.phases == JUMP
    ready_idx = next(i for i, tr in run.transitions if tr.phase is JumpPhase.READY)
    assert abs(run.samples[ready_idx].q2 - run.machine.config.q2_0) < 0.02


def test_auto_start_jumps_without_commands():
    run = simulate({"auto_start": True, "auto_start_delay": 0.2}, t_end=5.0)
    assert run.phases == JUMP
    assert run.transitions[0][1].reason == "auto_start"


def test_a_drive_fault_mid_flight_zeroes_the_current_at_once():
    def fail_in_flight(t, sm, drive):
        if sm.phase is JumpPhase.FLIGHT:
            drive.state = DriveState.FAULT

    run = simulate(inject=fail_in_flight, t_end=3.0)
    assert run.phases[-1] is JumpPhase.FAULT and run.phases[:-1] == JUMP[:4]
    fault_idx = run.transitions[-1][0]
    assert all(s.iq_command == 0.0 and s.iq_applied == 0.0
               for s in run.samples[fault_idx:])


def test_the_defaults_also_jump_on_the_drivers_simulated_elmo():
    """Cross-check on evrr_drivers' sim backend (current-loop lag, per-mille current, encoder
    speed): the same defaults take it through the whole sequence. The controller itself never
    imports evrr_drivers; only this test does."""
    # Installed beside evrr_control by ros2_ws/evrr setup: a missing one fails, never skips.
    from evrr_drivers.driver import config as node_mod

    from evrr_drivers import drive as drive_mod

    values = {s.name: s.default for s in node_mod.ALL_PARAM_SPECS}
    drive = drive_mod.make_drive("sim", node_mod.drive_config("sim", values, PLATFORM, DT))
    drive.open()
    try:
        cfg = load_config(file_values(), PLATFORM)
        sm = JumpStateMachine.from_platform(cfg, PLATFORM)
        phases, iq, apex = [], 0.0, 0.0
        for i in range(6000):
            fb = drive.exchange(iq)
            status = DriveStatus(fb.state, fb.statusword, fb.error_code, fb.fault_text)
            out = sm.step(MotorState(T0_NS + i * 1_000_000, fb.motor_angle, fb.motor_speed,
                                     fb.iq_actual), status)
            results = [out]
            if i == 100 or (sm.phase is JumpPhase.READY and JumpPhase.BURST not in phases):
                results.append(sm.handle_command(
                    JumpCommandKind.POSITION if i == 100 else JumpCommandKind.START))
            for r in results:
                if r.drive_request is not None:
                    drive.request(r.drive_request)
                if r.transition is not None:
                    phases.append(r.transition.phase)
            apex = max(apex, drive.sim_truth().com_height)
            iq = out.iq_command
            if sm.phase in (JumpPhase.DONE, JumpPhase.FAULT):
                break
    finally:
        drive.close()
    assert phases == JUMP, [(tr.phase.value, tr.reason) for tr in sm.transitions]
    assert apex - PLATFORM.leg.com_height_straight > 0.15
