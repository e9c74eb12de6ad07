"""JumpStateMachine on scripted motor-state streams (no ROS, synthetic stamps 1 ms apart).

Every transition, every fault path, command acceptance and rejection, Iq = iq_peak during the
burst, take-off detection on the first sample past the angle, the load feed-forward against an
independent evaluation of evrr_model.md §3/§4, the k -> 0 guard, the cycle hook, step cost and
hypothesis invariants (|Iq| <= iq_limit_a always; nothing but zero after a fault until reset).
"""

from __future__ import annotations

import math
import statistics
import time

import pytest
from evrr_control.controller import JumpConfig, JumpStateMachine, make_cycle_hook
from evrr_control.controller.kinematics import KneeKinematics
from evrr_control.platform_params import default_platform
from evrr_msgs_py.drive import DriveRequestKind, DriveState, DriveStatus, MotorState
from evrr_msgs_py.jump import JumpCommandKind, JumpPhase
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

PLATFORM = default_platform()
MS = 1_000_000
ENABLED = DriveStatus(DriveState.OPERATION_ENABLED, 0x0027)
DISABLED = DriveStatus(DriveState.SWITCH_ON_DISABLED, 0x0040)
FAULTED = DriveStatus(DriveState.FAULT, 0x0008, error_code=0x2310, fault="over-current")
SAFE_STOPPED = DriveStatus(DriveState.OPERATION_ENABLED, 0x0027, fault="watchdog",
                           safe_stop=True)
QUICK_STOPPED = DriveStatus(DriveState.QUICK_STOP_ACTIVE, 0x0007)
# Short dwell times keep the scripted streams short; the logic is the same.
FAST = {"settle_time": 0.005, "landing_settle_time": 0.005, "auto_start_delay": 0.003}

P, S, A, R = (JumpCommandKind.POSITION, JumpCommandKind.START, JumpCommandKind.ABORT,
              JumpCommandKind.RESET)


# ----------------------------------------------------------------------------- independent model
def k_paper(q2: float) -> float:
    """evrr_model.md §3 written out: k(theta), theta = q2 + pi (delta_theta = 0)."""
    r, s0, lead = 0.047, 0.259, 0.010
    th = q2 + math.pi
    return 2 * math.pi * r * (s0 + r) * math.sin(th) / (
        lead * math.sqrt((s0 + r) ** 2 + r**2 - 2 * r * (s0 + r) * math.cos(th)))


def hold_current_paper(q2: float) -> float:
    """Iq holding the platform's load statically: M g J(q2) / (k K_T), §4 (l1 = l2) and §5."""
    l1 = l2 = 0.42
    m1, m2, m3 = 3.16, 1.77, 20.0
    M = m1 + m2 + m3
    C = (l1 / 2) * m1 + (l1 + l2 / 2) * m2 + (l1 + l2) * m3
    J = -(C / (2 * M)) * math.sin(q2 / 2)
    return M * 9.81 * J / (k_paper(q2) * (9.37 / 92.0))


# ----------------------------------------------------------------------------- scripted stream
class Stream:
    """A machine and a scripted motor-state stream (stamps 1 ms apart unless told)."""

    def __init__(self, **overrides) -> None:
        self.cfg = JumpConfig(**{**FAST, **overrides})
        self.sm = JumpStateMachine.from_platform(self.cfg, PLATFORM)
        self.tr = PLATFORM.transmission
        self.stamp = 7 * 10**9

    def raw(self, angle: float, speed: float = 0.0, iq: float = 0.0, dt_ms: float = 1.0,
            status: DriveStatus | None = ENABLED):
        self.stamp += int(dt_ms * MS)
        return self.sm.step(MotorState(self.stamp, angle, speed, iq), status)

    def step(self, q2: float, wj: float = 0.0, status: DriveStatus | None = ENABLED,
             dt_ms: float = 1.0):
        """A state at knee angle q2 moving at omega_J = wj (motor side via the transmission)."""
        return self.raw(float(self.tr.motor_angle(q2)), float(self.tr.ratio(q2)) * wj,
                        dt_ms=dt_ms, status=status)

    def hold(self, q2: float, n: int, **kw):
        return [self.step(q2, **kw) for _ in range(n)]

    def cmd(self, kind: JumpCommandKind):
        return self.sm.handle_command(kind)

    @property
    def phase(self) -> JumpPhase:
        return self.sm.phase

    # -- reaching each phase the regular way ------------------------------------------------
    def to_positioning(self):
        self.step(self.cfg.q2_0, status=DISABLED)
        assert self.cmd(P).accepted
        self.step(self.cfg.q2_0)  # the drive reports OPERATION_ENABLED
        assert self.phase is JumpPhase.POSITIONING

    def to_ready(self):
        self.to_positioning()
        for _ in range(100):
            if self.step(self.cfg.q2_0).transition is not None:
                break
        assert self.phase is JumpPhase.READY

    def to_burst(self):
        self.to_ready()
        assert self.cmd(S).accepted
        assert self.phase is JumpPhase.BURST

    def to_flight(self):
        self.to_burst()
        self.step(self.cfg.q2_takeoff_detect + 0.01, 20.0)
        assert self.phase is JumpPhase.FLIGHT

    def to_landing(self):
        self.to_flight()
        self.step(self.cfg.q2_flight)
        assert self.phase is JumpPhase.LANDING

    def to_done(self):
        self.to_landing()
        self.step(self.cfg.q2_landing - 0.1, -3.0)  # touchdown
        for _ in range(100):
            if self.step(self.cfg.q2_landing).transition is not None:
                break
        assert self.phase is JumpPhase.DONE

    def to_fault(self):
        self.to_ready()
        assert self.cmd(A).accepted
        assert self.phase is JumpPhase.FAULT

    def reach(self, phase: JumpPhase):
        {JumpPhase.IDLE: lambda: self.step(self.cfg.q2_0, status=DISABLED),
         JumpPhase.POSITIONING: self.to_positioning, JumpPhase.READY: self.to_ready,
         JumpPhase.BURST: self.to_burst, JumpPhase.FLIGHT: self.to_flight,
         JumpPhase.LANDING: self.to_landing, JumpPhase.DONE: self.to_done,
         JumpPhase.FAULT: self.to_fault}[phase]()
        assert self.phase is phase


ENERGIZED = [JumpPhase.POSITIONING, JumpPhase.READY, JumpPhase.BURST, JumpPhase.FLIGHT,
             JumpPhase.LANDING, JumpPhase.DONE]


def assert_fault(out, keyword: str) -> None:
    assert out.transition is not None and out.transition.phase is JumpPhase.FAULT, out
    assert keyword in out.transition.reason, out.transition.reason
    assert out.iq_command == 0.0
    assert out.drive_request is DriveRequestKind.QUICK_STOP


# ============================================================================ idle and positioning
def test_idle_commands_zero_and_changes_nothing():
    s = Stream()
    outs = [s.step(q, 0.0, status=DISABLED) for q in (-2.5, -2.27, -1.0, -0.5)]
    assert all(o.iq_command == 0.0 and o.transition is None and o.drive_request is None
               for o in outs)
    assert s.phase is JumpPhase.IDLE
    assert outs[1].q2 == pytest.approx(-2.27, abs=1e-9)  # inverse map of the motor angle


def test_position_requests_enable_and_waits_for_the_drive():
    s = Stream()
    s.step(-2.27, status=DISABLED)
    res = s.cmd(P)
    assert res.accepted and res.drive_request is DriveRequestKind.ENABLE
    assert res.transition.phase is JumpPhase.POSITIONING
    assert res.transition.previous is JumpPhase.IDLE
    waiting = s.hold(-2.27, 5, status=DISABLED)
    assert [o.iq_command for o in waiting] == [0.0] * 5  # nothing before OPERATION_ENABLED
    enabled = s.step(-2.27)
    assert enabled.iq_command > 10.0  # the load is now held (feed-forward)


def test_position_before_any_motor_state_is_rejected():
    s = Stream()
    res = s.cmd(P)
    assert not res.accepted and "no motor state received yet" in res.reason
    assert res.transition is None and res.drive_request is None
    assert s.phase is JumpPhase.IDLE
    s.step(-2.27, status=DISABLED)
    assert s.cmd(P).accepted


def test_enable_timeout_faults():
    s = Stream(enable_timeout=0.01)
    s.step(-2.27, status=DISABLED)
    s.cmd(P)
    outs = s.hold(-2.27, 15, status=DISABLED)
    faults = [o for o in outs if o.transition is not None]
    assert len(faults) == 1
    assert_fault(faults[0], "enable_timeout")
    assert s.phase is JumpPhase.FAULT


def test_positioning_ramps_then_settles_after_settle_time():
    s = Stream(positioning_speed=5.0)
    s.step(-2.6, status=DISABLED)
    s.cmd(P)
    first = s.step(-2.6)
    assert first.iq_command > 0.0  # extension towards q2_0 (load feed-forward + PD)
    # At q2_0 already, but the set point ramps from -2.6 at 5 rad/s: ~66 ms before it arrives.
    outs = s.hold(-2.27, 40)
    assert all(o.transition is None for o in outs)
    outs = s.hold(-2.27, 60)
    ready = [i for i, o in enumerate(outs) if o.transition is not None]
    assert len(ready) == 1 and outs[ready[0]].transition.phase is JumpPhase.READY
    # Settled = criteria held for settle_time (5 ms): 6 consecutive samples, 1 ms apart.
    assert ready[0] >= 5


def test_settle_timer_restarts_on_disturbance():
    s = Stream(settle_time=0.010)
    s.to_positioning()
    s.hold(-2.27, 8)  # 8 ms settled
    s.step(-2.27 + 0.05)  # disturbance beyond settle_angle_tol
    outs = s.hold(-2.27, 10)
    assert all(o.transition is None for o in outs)  # needs 11 fresh samples
    assert s.step(-2.27).transition.phase is JumpPhase.READY


def test_settle_requires_low_speed():
    s = Stream()
    s.to_positioning()
    outs = s.hold(-2.27, 30, wj=0.5)  # above settle_speed_tol
    assert all(o.transition is None for o in outs) and s.phase is JumpPhase.POSITIONING


@pytest.mark.parametrize("q2_0", [-2.27, -1.5, -0.9])
def test_ready_holds_the_load_with_the_model_feed_forward(q2_0):
    s = Stream(q2_0=q2_0, q2_takeoff_detect=q2_0 + 0.3)
    s.to_ready()
    out = s.step(q2_0)
    assert out.iq_command == pytest.approx(hold_current_paper(q2_0), rel=1e-6)
    # And PD around it: below the angle it pushes harder, above it less.
    assert s.step(q2_0 - 0.01).iq_command > out.iq_command > s.step(q2_0 + 0.01).iq_command


def test_gravity_compensation_gain_scales_the_feed_forward():
    s = Stream(gravity_compensation=0.5)
    s.to_ready()
    assert s.step(-2.27).iq_command == pytest.approx(0.5 * hold_current_paper(-2.27), rel=1e-6)


def test_positioning_current_is_clipped():
    s = Stream(positioning_iq_max=40.0, positioning_speed=10.0)
    s.step(-2.8, status=DISABLED)
    s.cmd(P)
    outs = s.hold(-2.8, 50)
    assert max(o.iq_command for o in outs) == 40.0


def test_positioning_timeout_faults():
    s = Stream(positioning_timeout=0.02)
    s.step(-2.6, status=DISABLED)
    s.cmd(P)
    outs = s.hold(-2.6, 30)  # never gets there
    faults = [o for o in outs if o.transition is not None]
    assert len(faults) == 1
    assert_fault(faults[0], "positioning timeout")


# ============================================================================ commands
@pytest.mark.parametrize("phase", [JumpPhase.IDLE, JumpPhase.POSITIONING, JumpPhase.DONE,
                                   JumpPhase.FAULT])
def test_start_rejected_unless_ready_and_nothing_moves(phase):
    s = Stream()
    s.reach(phase)
    before = s.step(-2.27).iq_command if phase is not JumpPhase.DONE else None
    res = s.cmd(S)
    assert not res.accepted and res.transition is None and res.drive_request is None
    assert "ready" in res.reason
    assert s.phase is phase
    if phase in (JumpPhase.IDLE, JumpPhase.FAULT):
        assert s.step(-2.27).iq_command == 0.0
    elif before is not None:
        assert s.step(-2.27).iq_command != s.cfg.iq_peak


@pytest.mark.parametrize("phase", [JumpPhase.BURST, JumpPhase.FLIGHT, JumpPhase.LANDING])
def test_second_start_during_a_jump_rejected(phase):
    s = Stream()
    s.reach(phase)
    res = s.cmd(S)
    assert not res.accepted and "already in progress" in res.reason
    assert s.phase is phase and res.transition is None


@pytest.mark.parametrize("phase", [p for p in JumpPhase if p is not JumpPhase.IDLE])
def test_position_only_from_idle(phase):
    s = Stream()
    s.reach(phase)
    res = s.cmd(P)
    assert not res.accepted and "idle" in res.reason and s.phase is phase


def test_position_rejected_while_the_drive_is_in_fault():
    s = Stream()
    s.step(-2.27, status=FAULTED)
    res = s.cmd(P)
    assert not res.accepted and "FAULT" in res.reason and s.phase is JumpPhase.IDLE


@pytest.mark.parametrize("phase", ENERGIZED)
def test_abort_safe_stops_from_every_energized_phase(phase):
    s = Stream()
    s.reach(phase)
    res = s.cmd(A)
    assert res.accepted and res.drive_request is DriveRequestKind.QUICK_STOP
    assert res.transition.phase is JumpPhase.FAULT and res.transition.previous is phase
    assert "abort" in res.transition.reason
    assert all(o.iq_command == 0.0 for o in s.hold(-2.0, 5))


def test_abort_in_idle_and_fault_is_accepted_without_transition():
    s = Stream()
    s.reach(JumpPhase.IDLE)
    res = s.cmd(A)
    assert res.accepted and res.transition is None and s.phase is JumpPhase.IDLE
    s.to_fault()
    res = s.cmd(A)
    assert res.accepted and res.transition is None
    assert res.drive_request is DriveRequestKind.QUICK_STOP


@pytest.mark.parametrize("phase", [JumpPhase.IDLE, JumpPhase.POSITIONING, JumpPhase.READY,
                                   JumpPhase.BURST, JumpPhase.FLIGHT, JumpPhase.LANDING])
def test_reset_rejected_outside_done_and_fault(phase):
    s = Stream()
    s.reach(phase)
    res = s.cmd(R)
    assert not res.accepted and s.phase is phase


def test_reset_from_done_disables_and_from_a_drive_fault_resets_it():
    s = Stream()
    s.to_done()
    res = s.cmd(R)
    assert res.accepted and res.transition.phase is JumpPhase.IDLE
    assert res.drive_request is DriveRequestKind.DISABLE
    assert s.step(-2.27, status=DISABLED).iq_command == 0.0

    s = Stream()
    s.to_ready()
    assert_fault(s.step(-2.27, status=FAULTED), "drive fault")
    res = s.cmd(R)
    assert res.accepted and res.drive_request is DriveRequestKind.FAULT_RESET
    # And the next jump can be prepared once the drive is out of fault.
    s.step(-2.27, status=DISABLED)
    assert s.cmd(P).accepted


def test_command_kind_from_string():
    s = Stream()
    s.step(-2.27, status=DISABLED)
    assert s.sm.handle_command("position").accepted
    with pytest.raises(ValueError):
        s.sm.handle_command("jump!")


# ============================================================================ burst
@pytest.mark.parametrize("iq_peak", [92.0, 60.0])
def test_burst_commands_iq_peak_until_the_first_sample_past_the_angle(iq_peak):
    s = Stream(iq_peak=iq_peak)
    s.to_ready()
    res = s.cmd(S)
    assert res.accepted and res.transition.phase is JumpPhase.BURST
    detect = s.cfg.q2_takeoff_detect
    n = 60
    angles = [s.cfg.q2_0 + (detect - 1e-5 - s.cfg.q2_0) * i / (n - 1) for i in range(n)]
    outs = [s.step(q, 10.0) for q in angles]
    assert [o.iq_command for o in outs] == [iq_peak] * n
    assert all(o.transition is None for o in outs)
    past = s.step(detect + 1e-5, 25.0)
    assert past.transition is not None and past.transition.phase is JumpPhase.FLIGHT
    assert past.transition.stamp_ns == s.stamp  # detected on this very sample
    assert "take-off" in past.transition.reason
    assert past.iq_command < 0.0  # already the flight law: braking the extension


def test_burst_timeout_faults():
    s = Stream(burst_timeout=0.01)
    s.to_burst()
    outs = s.hold(-1.5, 15)
    faults = [o for o in outs if o.transition is not None]
    assert len(faults) == 1
    assert_fault(faults[0], "burst timeout")


# ============================================================================ flight and landing
def test_flight_brakes_then_goes_to_landing_when_arrived():
    s = Stream()
    s.to_flight()
    out = s.step(-0.4, 20.0)
    assert out.iq_command == -s.cfg.iq_limit_a  # clipped at the drive's limit
    assert s.step(s.cfg.q2_flight + 0.2, 0.0).transition is None  # not there yet
    assert s.step(s.cfg.q2_flight + 0.01, 3.0).transition is None  # there, but fast
    out = s.step(s.cfg.q2_flight + 0.01, 0.1)
    assert out.transition.phase is JumpPhase.LANDING and "reached" in out.transition.reason


def test_flight_timeout_goes_to_landing():
    s = Stream(flight_timeout=0.01)
    s.to_flight()
    outs = s.hold(-0.5, 15)
    trs = [o.transition for o in outs if o.transition is not None]
    assert len(trs) == 1 and trs[0].phase is JumpPhase.LANDING
    assert "flight_timeout" in trs[0].reason


@pytest.mark.parametrize("touchdown", ["angle", "speed"])
def test_touchdown_switches_on_the_load_feed_forward_then_done(touchdown):
    s = Stream()
    s.to_landing()
    q_l = s.cfg.q2_landing
    airborne = s.step(q_l)
    assert airborne.iq_command == pytest.approx(0.0, abs=1e-9)  # no load in the air
    assert s.sm.touchdown_stamp_ns == 0
    if touchdown == "angle":
        s.step(q_l - s.cfg.touchdown_angle_error - 0.01, 0.0)
    else:
        s.step(q_l - 0.01, -(s.cfg.touchdown_speed + 0.1))
    assert s.sm.touchdown_stamp_ns == s.stamp
    out = s.step(q_l)
    assert out.iq_command == pytest.approx(hold_current_paper(q_l), rel=1e-6)
    outs = s.hold(q_l, 10)
    done = [o.transition for o in outs if o.transition is not None]
    assert len(done) == 1 and done[0].phase is JumpPhase.DONE
    # DONE keeps holding the load until reset.
    assert s.step(q_l).iq_command == pytest.approx(hold_current_paper(q_l), rel=1e-6)


def test_no_touchdown_below_the_thresholds():
    s = Stream(landing_timeout=0.02)
    s.to_landing()
    q_l = s.cfg.q2_landing
    outs = [s.step(q_l - 0.5 * s.cfg.touchdown_angle_error, -0.5 * s.cfg.touchdown_speed)
            for _ in range(15)]
    assert s.sm.touchdown_stamp_ns == 0 and all(o.transition is None for o in outs)
    outs = s.hold(q_l, 10)
    faults = [o for o in outs if o.transition is not None]
    assert len(faults) == 1
    assert_fault(faults[0], "no touchdown")


def test_landing_that_does_not_settle_faults():
    s = Stream(landing_timeout=0.03)
    s.to_landing()
    s.step(s.cfg.q2_landing - 0.2, -4.0)  # touchdown
    outs = [s.step(s.cfg.q2_landing - 0.2) for _ in range(40)]  # stays compressed
    faults = [o for o in outs if o.transition is not None]
    assert len(faults) == 1
    assert_fault(faults[0], "did not settle")


# ============================================================================ faults
FAULTS = {
    "range_low": (lambda s: s.step(-2.95, status=ENABLED), "joint range"),
    "range_high": (lambda s: s.step(-0.01, status=ENABLED), "joint range"),
    "motor_speed": (lambda s: s.raw(float(s.tr.motor_angle(-1.5)), 500.0), "motor speed"),
    "drive_fault": (lambda s: s.step(-1.5, status=FAULTED), "drive fault"),
    "drive_safe_stop": (lambda s: s.step(-1.5, status=SAFE_STOPPED), "safe stop"),
    "drive_left_enabled": (lambda s: s.step(-1.5, status=QUICK_STOPPED), "left OPERATION"),
    # A gap just beyond the configured stale limit.
    "stamp_gap": (lambda s: s.step(-1.5, dt_ms=JumpConfig().stale_state_ms + 5.0), "stale"),
    "stamp_backwards": (lambda s: s.step(-1.5, dt_ms=-3.0), "went back"),
    "nan_angle": (lambda s: s.raw(math.nan), "non-finite"),
    "nan_speed": (lambda s: s.raw(0.0, math.nan), "non-finite"),
    "inf_current": (lambda s: s.raw(0.0, 0.0, math.inf), "non-finite"),
}


@pytest.mark.parametrize("phase", ENERGIZED)
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_fault_path_from_every_energized_phase(phase, fault):
    s = Stream()
    s.reach(phase)
    make, keyword = FAULTS[fault]
    out = make(s)
    assert_fault(out, keyword)
    assert out.transition.previous is phase
    assert s.phase is JumpPhase.FAULT
    # Whatever comes next, nothing but zero and no new transition until a reset.
    later = [s.step(-2.27), s.step(-0.5, 30.0), s.raw(math.nan), s.step(-1.0)]
    assert all(o.iq_command == 0.0 and o.transition is None for o in later)
    assert not s.cmd(S).accepted and not s.cmd(P).accepted


def test_non_finite_state_faults_even_in_idle():
    s = Stream()
    s.step(-2.27, status=DISABLED)
    assert_fault(s.raw(math.nan, status=DISABLED), "non-finite")


def test_stale_watchdog_wall_clock():
    s = Stream(stale_state_ms=20.0)
    assert s.sm.check_stale(10.0) is None  # idle: nothing energized, nothing to stop
    s.to_ready()
    assert s.sm.check_stale(0.019) is None
    out = s.sm.check_stale(0.021)
    assert_fault(out, "stale motor state")
    assert s.sm.check_stale(1.0) is None  # once


def test_joint_range_is_not_checked_while_idle():
    s = Stream()
    assert s.step(-2.95, status=DISABLED).transition is None
    assert s.phase is JumpPhase.IDLE


# ============================================================================ auto start
def test_auto_start_positions_and_fires_once_without_commands():
    s = Stream(auto_start=True)
    first = s.step(-2.27, status=DISABLED)
    assert first.transition.phase is JumpPhase.POSITIONING
    assert first.transition.reason == "auto_start"
    assert first.drive_request is DriveRequestKind.ENABLE
    phases = []
    for _ in range(40):
        out = s.step(-2.27)
        if out.transition is not None:
            phases.append(out.transition.phase)
        if s.phase is JumpPhase.BURST:
            break
    assert phases == [JumpPhase.READY, JumpPhase.BURST]
    assert s.step(-2.0, 5.0).iq_command == s.cfg.iq_peak
    assert s.cmd(A).accepted and s.cmd(R).accepted
    assert s.step(-2.27, status=DISABLED).transition is None  # not again after a reset


def test_ready_waits_for_start_without_auto_start():
    s = Stream()
    s.to_ready()
    outs = s.hold(-2.27, 50)
    assert all(o.transition is None for o in outs) and s.phase is JumpPhase.READY


# ============================================================================ kinematics guard
def test_k_floor_keeps_outputs_finite_near_the_straight_leg():
    s = Stream(q2_limit_max=0.0)
    s.to_flight()
    out = s.raw(float(s.tr.motor_angle(-1e-4)), 300.0)  # k(-1e-4) ~ 0.003 < k_min
    assert math.isfinite(out.iq_command) and math.isfinite(out.omega_j)
    assert out.omega_j == pytest.approx(300.0 / s.cfg.k_min)
    assert abs(out.iq_command) <= s.cfg.iq_limit_a


@given(theta=st.floats(-1e4, 1e4), speed=st.floats(-1e4, 1e4))
def test_kinematics_never_returns_non_finite(theta, speed):
    kin = KneeKinematics(PLATFORM.transmission, PLATFORM.leg, PLATFORM.kt, 9.81, 0.5)
    q2, k, wj = kin.measure(theta, speed)
    assert -math.pi <= q2 <= 0.0 and k >= 0.5 and math.isfinite(wj)
    assert math.isfinite(kin.current_for_torque(kin.load_torque(q2), k))


# ============================================================================ cycle hook, cost
def test_cycle_hook_returns_the_machines_commands_and_reports_outputs():
    a, b = Stream(), Stream()
    seen = []
    status = {"now": DISABLED}
    hook = make_cycle_hook(b.sm, on_output=lambda st_, out: seen.append((st_.stamp_ns, out)),
                           drive_status=lambda: status["now"])
    a.step(-2.6, status=DISABLED)
    b.stamp = a.stamp
    hook(MotorState(b.stamp, float(b.tr.motor_angle(-2.6)), 0.0, 0.0))
    a.cmd(P)
    b.cmd(P)
    status["now"] = ENABLED
    for i in range(30):
        q = -2.6 + 0.01 * i
        direct = a.step(q, 0.3)
        b.stamp += MS
        iq = hook(MotorState(b.stamp, float(b.tr.motor_angle(q)), float(b.tr.ratio(q)) * 0.3,
                             0.0))
        assert iq == direct.iq_command
    assert len(seen) == 31 and seen[-1][0] == b.stamp


def test_step_cost_is_far_below_a_cycle():
    s = Stream()
    s.to_ready()
    states = [MotorState(s.stamp + (i + 1) * MS, float(s.tr.motor_angle(-2.27)), 0.0, 0.0)
              for i in range(3000)]
    step = s.sm.step
    costs = []
    for st_ in states:
        t0 = time.perf_counter_ns()
        step(st_, ENABLED)
        costs.append(time.perf_counter_ns() - t0)
    assert statistics.median(costs) < 50_000  # ns; measured ~5 us here


# ============================================================================ properties
_SCRIPTED = st.tuples(
    st.just("q2"),
    st.sampled_from(["q2_0", "q2_0", "q2_0", "detect+", "flight", "landing", "touch", "low",
                     "high"]),
    st.sampled_from([0.0, 0.0, 0.0, 0.05, 5.0, -5.0, 15.0]),  # omega_J, rad/s
    st.sampled_from([1.0] * 8 + [30.0, -2.0]),  # stamp step, ms
)
_RAW = st.tuples(st.just("raw"), st.floats(allow_nan=True, allow_infinity=True),
                 st.floats(allow_nan=True, allow_infinity=True),
                 st.floats(allow_nan=True, allow_infinity=True))
_STATUS = st.tuples(st.just("status"), st.sampled_from(
    [ENABLED, ENABLED, ENABLED, DISABLED, FAULTED, SAFE_STOPPED, QUICK_STOPPED]))
_CMD = st.tuples(st.just("cmd"), st.sampled_from([*JumpCommandKind, S, S, P]))
_HOSTILE = st.one_of(_SCRIPTED, _CMD, _RAW, _STATUS)
# A nominal jump as an event script; hypothesis inserts hostile events into it and drops
# some of its events, so every phase is reached and disturbed.
_NOMINAL = ([("cmd", P)] + [("q2", "q2_0", 0.0, 1.0)] * 3 + [("cmd", S)]
            + [("q2", "detect+", 15.0, 1.0), ("q2", "flight", 0.0, 1.0)]
            + [("q2", "landing", 0.0, 1.0), ("q2", "touch", -5.0, 1.0)]
            + [("q2", "landing", 0.0, 1.0)] * 3 + [("cmd", R)] + [("q2", "q2_0", 0.0, 1.0)])


@st.composite
def _event_streams(draw):
    events = list(_NOMINAL)
    for i in sorted(draw(st.sets(st.integers(0, len(_NOMINAL) - 1), max_size=3)),
                    reverse=True):
        del events[i]
    for _ in range(draw(st.integers(0, 12))):
        events.insert(draw(st.integers(0, len(events))), draw(_HOSTILE))
    return events


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=_event_streams(), auto=st.booleans())
def test_no_command_beyond_the_limit_and_only_zero_after_a_fault(events, auto):
    s = Stream(auto_start=auto, settle_time=0.0, landing_settle_time=0.0,
               auto_start_delay=0.0)
    cfg = s.cfg
    angle = {"q2_0": cfg.q2_0, "detect+": cfg.q2_takeoff_detect + 0.01,
             "flight": cfg.q2_flight, "landing": cfg.q2_landing,
             "touch": cfg.q2_landing - 0.2, "low": -3.0, "high": -0.005}
    status = ENABLED
    faulted = False
    for ev in events:
        if ev[0] == "status":
            status = ev[1]
            continue
        if ev[0] == "cmd":
            res = s.cmd(ev[1])
            if res.accepted and res.transition is not None:
                faulted = res.transition.phase is JumpPhase.FAULT or (
                    faulted and res.transition.phase is not JumpPhase.IDLE)
            continue
        before = s.phase
        if ev[0] == "q2":
            out = s.step(angle[ev[1]], ev[2], status=status, dt_ms=ev[3])
        else:
            out = s.raw(ev[1], ev[2], ev[3], status=status)
            if not all(math.isfinite(v) for v in ev[1:]):
                assert s.phase is JumpPhase.FAULT and out.iq_command == 0.0
        assert math.isfinite(out.iq_command) and abs(out.iq_command) <= cfg.iq_limit_a
        if out.transition is not None and out.transition.phase is JumpPhase.FAULT:
            faulted = True
        if faulted:
            assert out.iq_command == 0.0 and s.phase is JumpPhase.FAULT
        if before in ENERGIZED and ev[0] == "q2" and ev[1] in ("low", "high"):
            assert s.phase is JumpPhase.FAULT  # out of the joint range -> fault
        if s.phase in (JumpPhase.IDLE, JumpPhase.FAULT):
            assert out.iq_command == 0.0
