"""The hybrid platform plant (evrr_model.md §4): conservation, convergence, phases, sanity."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from evrr_control.model import (
    FixedRatio,
    FixedRatioParams,
    Leg,
    LegParams,
    ModelParameterError,
    MotorModel,
    MotorParams,
    PlantParams,
    default_motor,
    make_transmission,
    platform_leg,
    platform_mechanism,
)
from evrr_control.model.plant import PlantState, PlatformPlant
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

MOTOR = MotorModel(default_motor())
# Lossless: no screw loss, no track friction, undamped hard stops.
LOSSLESS = dict(screw_efficiency=1.0, track_viscous=0.0, track_coulomb=0.0,
                hard_stop_damping=0.0)
# The lower "hard stop" as a smooth linear knee spring over the whole motion (q2_min above the
# motion): the leg oscillates about its static equilibrium in stance, the foot loaded by gravity,
# with no contact kinks.  Flight tests reuse it (no stop is then ever crossed).
Q_EQ = -1.3
Q_SPRING = -0.3


def spring_stance(leg: LegParams) -> dict:
    """Stiffness putting the static equilibrium (K (q_min - q) = M g J(q)) at Q_EQ."""
    k = leg.total_mass * 9.81 * Leg(leg).com_jacobian(Q_EQ) / (Q_SPRING - Q_EQ)
    return dict(LOSSLESS, q2_min=Q_SPRING, q2_max=0.0, hard_stop_stiffness=k)


def plant(leg=None, mech=None, **params) -> PlatformPlant:
    return PlatformPlant(Leg(leg or platform_leg()), mech or make_transmission(platform_mechanism()),
                         MOTOR, PlantParams(**params))


def run(p: PlatformPlant, n: int, torque=0.0) -> list[PlantState]:
    return [p.step(torque(p.state) if callable(torque) else torque) for _ in range(n)]


def burst(state: PlantState) -> float:
    """92 A at the motor clipped by the envelope, until take-off; then zero."""
    if not state.in_contact or state.t > 0.5:
        return 0.0
    return min(MOTOR.kt * 92.0, MOTOR.max_torque(state.omega_m))


def relative_drift(p: PlatformPlant, n: int, torque=0.0) -> tuple[float, list[PlantState]]:
    e0 = p.energy()
    drift = 0.0
    states = []
    for _ in range(n):
        states.append(p.step(torque))
        drift = max(drift, abs(p.energy() - e0))
    return drift / abs(e0), states


legs = st.builds(LegParams, l1=st.floats(0.3, 0.5), l2=st.floats(0.3, 0.5),
                 m1=st.floats(1.0, 5.0), m2=st.floats(1.0, 5.0), m3=st.floats(5.0, 30.0))
mechs = st.one_of(st.builds(lambda r, s0: make_transmission(
    type(platform_mechanism())(r=r, S0=s0, Q=0.01)), st.floats(0.03, 0.07), st.floats(0.15, 0.3)),
    st.builds(lambda k: FixedRatio(FixedRatioParams(k)), st.floats(5.0, 40.0)))


NO_SHRINK = (Phase.explicit, Phase.reuse, Phase.generate)  # a failing 1 s run is not shrunk


@settings(max_examples=8, deadline=None, phases=NO_SHRINK)
@given(legs, mechs, st.floats(0.15, 0.3), st.floats(-1.0, 1.0))
def test_energy_conserved_over_one_second_of_stance(leg, mech, dq0, qd0):
    p = plant(leg, mech, **spring_stance(leg))
    p.reset(Q_EQ + dq0, qd0)
    drift, states = relative_drift(p, 1000)
    assert all(s.phase == "stance" and s.ground_force > 0 for s in states)
    assert np.ptp([s.q2 for s in states]) > 0.2  # it really moved
    assert drift < 1e-6


def test_energy_conserved_in_stance_with_real_hard_stop_bounces():
    """Default (stiff) stops, undamped: the kinks cost accuracy but stay far below 1e-4."""
    p = plant(**LOSSLESS)
    p.reset(-1.5, 2.0)
    drift, states = relative_drift(p, 1000)
    assert any(s.at_hard_stop for s in states)
    assert all(s.phase == "stance" for s in states)
    assert drift < 1e-4


@settings(max_examples=8, deadline=None, phases=NO_SHRINK)
@given(legs, mechs, st.floats(-2.0, -1.0), st.floats(-0.5, 0.5))
def test_energy_conserved_over_one_second_of_flight(leg, mech, q0, qd0):
    """Free knee in flight, no stop reached (stiffness 0): smooth dynamics."""
    p = plant(leg, mech, **dict(LOSSLESS, hard_stop_stiffness=0.0))
    p.reset(q0, qd0, foot_height=2.0, foot_velocity=4.5)  # stays airborne for 1 s
    drift, states = relative_drift(p, 1000)
    assert all(s.phase == "flight" for s in states)
    assert np.ptp([s.foot_height for s in states]) > 1.0
    assert drift < 1e-6


def test_energy_conserved_in_flight_with_real_hard_stop_bounces():
    p = plant(**LOSSLESS)
    p.reset(-1.2, 3.0, foot_height=2.0, foot_velocity=4.5)
    drift, states = relative_drift(p, 1000)
    assert all(s.phase == "flight" for s in states)
    assert any(s.at_hard_stop for s in states)
    assert drift < 1e-5


def test_motor_work_equals_energy_gain():
    """Lossless: the energy gained equals tau_m * (theta_m(t) - theta_m(0)) (k q2_d = omega_m)."""
    p = plant(**spring_stance(platform_leg()))
    p.reset(Q_EQ, 0.0)
    e0, th0 = p.energy(), p.state.theta_m
    tau = 0.8
    states = run(p, 300, tau)
    assert all(s.phase == "stance" for s in states)
    gain = p.energy() - e0
    assert abs(gain) > 1.0
    assert gain == pytest.approx(tau * (p.state.theta_m - th0), rel=1e-6)


def test_screw_efficiency_and_friction_dissipate():
    lossless = plant(**LOSSLESS)
    lossy = plant()  # default efficiency 0.9, track friction
    for p in (lossless, lossy):
        p.reset(-2.27)
        run(p, 150, lambda s: min(MOTOR.kt * 92.0, MOTOR.max_torque(s.omega_m)))
    assert lossy.energy() < lossless.energy()
    # zero torque with friction only: energy never rises
    p = plant(screw_efficiency=1.0, hard_stop_damping=0.0, track_viscous=50.0, track_coulomb=5.0)
    p.reset(-1.5, 3.0)
    energies = [p.energy()]
    for _ in range(300):
        p.step(0.0)
        energies.append(p.energy())
    assert np.all(np.diff(energies) <= 1e-9)
    assert energies[-1] < energies[0] - 1.0


def test_burst_from_crouch_takes_off_and_rises():
    p = plant()
    p.reset(-2.27)
    hip0 = p.state.hip_height
    states = run(p, 900, burst)
    phases = [s.phase for s in states]
    i_to = phases.index("flight")
    to = states[i_to - 1]
    assert to.y_com_dot > 1.0 and to.q2 > -1.5  # it extended and moves up
    assert states[i_to - 1].ground_force > 0.0
    assert max(s.hip_height for s in states) > hip0 + 0.3
    assert max(s.foot_height for s in states) > 0.05
    peak_w = max(abs(s.omega_m) for s in states[:i_to])
    assert peak_w < MOTOR.params.omega_no_load
    # touchdown later: back in stance, foot on the ground, the knee jolted into flexion
    assert "stance" in phases[i_to:]
    i_td = i_to + phases[i_to:].index("stance")
    assert states[i_td].foot_height == 0.0
    assert states[i_td].q2_dot < states[i_td - 1].q2_dot
    assert min(s.q2 for s in states) > -2.9  # the damped hard stops hold


def test_flight_com_is_ballistic_with_the_knee_actuated():
    p = plant(**LOSSLESS)
    p.reset(-1.5, 0.0, foot_height=0.5, foot_velocity=2.0)
    s0 = p.state
    states = run(p, 100, 2.0)  # the knee extends in flight
    s1 = states[-1]
    assert all(s.phase == "flight" for s in states)
    assert s1.q2 > s0.q2 + 0.05
    assert s1.y_com_dot - s0.y_com_dot == pytest.approx(-9.81 * (s1.t - s0.t), rel=1e-7)
    assert s1.y_com - s0.y_com == pytest.approx(
        s0.y_com_dot * s1.t - 0.5 * 9.81 * s1.t**2, rel=1e-7)


def test_plastic_touchdown_conserves_knee_momentum_and_dissipates():
    p = plant(**LOSSLESS)
    p.reset(-1.5, 0.0, foot_height=0.05)
    leg, mech = p.leg, p.transmission

    def knee_momentum(s: PlantState) -> float:
        m_link, _ = leg.generalized_inertia(s.q2)
        m = m_link + MOTOR.rotor_inertia * mech.ratio(s.q2) ** 2
        return leg.total_mass * leg.com_jacobian(s.q2) * s.foot_velocity + m * s.q2_dot

    p_before = knee_momentum(p.state)
    e_before = p.energy()
    states = run(p, 200, 0.0)
    i_td = [s.phase for s in states].index("stance")
    assert states[i_td].foot_velocity == 0.0
    # a free fall of 5 cm hits with ~1 m/s: the impact loses energy
    assert p.energy() < e_before - 1.0
    # the impulse acts on the foot only, so M J y_a_d + m q2_d is the same just before and just
    # after it; a tiny control step brackets the impact closely (the momentum drifts ~60/s)
    p2 = PlatformPlant(leg, mech, MOTOR, PlantParams(**LOSSLESS, substeps=1), dt=1e-5)
    p2.reset(-1.5, 0.0, foot_height=0.05)
    prev = p2.state
    for _ in range(20000):
        s = p2.step(0.0)
        if s.phase == "stance":
            break
        prev = s
    assert s.phase == "stance" and prev.foot_velocity < -0.9
    assert knee_momentum(s) == pytest.approx(knee_momentum(prev), rel=1e-3)
    assert p_before == 0.0


def test_convergence_halving_the_step():
    def final(substeps: int) -> PlantState:
        p = PlatformPlant(Leg(platform_leg()), make_transmission(platform_mechanism()), MOTOR,
                          PlantParams(substeps=substeps), dt=1e-3)
        p.reset(-2.27)
        # the envelope torque throughout (continuous in the state, unlike a phase-gated burst,
        # whose switching step could differ between the two runs): burst, take-off, flight
        states = run(p, 400, lambda s: min(MOTOR.kt * 92.0, MOTOR.max_torque(s.omega_m)))
        assert "flight" in {s.phase for s in states}
        return states[-1]

    a, b, c = final(10), final(20), final(40)
    # the knee ends resting in the stiff full-extension stop: looser there than the CoM
    assert abs(a.q2 - b.q2) < 1e-4
    assert abs(a.q2_dot - b.q2_dot) < 1e-2
    assert abs(a.y_com - b.y_com) < 1e-5
    assert abs(a.y_com_dot - b.y_com_dot) < 1e-4
    assert abs(a.hip_height - b.hip_height) < 1e-4
    assert abs(b.y_com - c.y_com) < abs(a.y_com - b.y_com)  # the error shrinks with the step


def test_fixed_ratio_plant_equals_plant_with_constant_k():
    class ConstantK:
        """A bare Transmission (protocol only: the plant takes its generic path)."""

        def ratio(self, q2):
            return 22.0

        def ratio_derivative(self, q2):
            return 0.0

        def motor_angle(self, q2):
            return 22.0 * q2

        def joint_angle(self, theta_m):
            return theta_m / 22.0

    a = plant(mech=FixedRatio(FixedRatioParams(22.0)))
    b = plant(mech=ConstantK())
    for p in (a, b):
        p.reset(-2.0)
        run(p, 300, burst)
    sa, sb = a.state, b.state
    assert (sa.q2, sa.q2_dot, sa.y_com, sa.omega_m, sa.theta_m) == pytest.approx(
        (sb.q2, sb.q2_dot, sb.y_com, sb.omega_m, sb.theta_m), rel=1e-12, abs=1e-12)
    assert sa.omega_m == pytest.approx(22.0 * sa.q2_dot)


def test_transmission_view_of_the_state():
    p = plant()
    p.reset(-2.0)
    s = run(p, 100, 5.0)[-1]
    mech = p.transmission
    assert s.theta_m == pytest.approx(mech.motor_angle(s.q2))
    assert s.omega_m == pytest.approx(mech.ratio(s.q2) * s.q2_dot)
    assert s.y_com == pytest.approx(p.leg.com_height(s.q2) + s.foot_height)
    assert s.joint_torque == pytest.approx(0.9 * mech.ratio(s.q2) * 5.0)


def test_deterministic():
    runs = []
    for _ in range(2):
        p = plant()
        p.reset(-2.27)
        runs.append([(s.q2, s.q2_dot, s.foot_height) for s in run(p, 500, burst)])
    assert runs[0] == runs[1]


def test_bad_inputs():
    with pytest.raises(ModelParameterError, match="q2"):
        plant().reset(0.5)
    with pytest.raises(ModelParameterError, match="motor_torque"):
        plant().step(math.nan)
    with pytest.raises(ModelParameterError, match="dt"):
        PlatformPlant(Leg(platform_leg()), make_transmission(platform_mechanism()), MOTOR,
                      PlantParams(), dt=0.0)
    with pytest.raises(ModelParameterError, match="q2"):
        PlatformPlant(Leg(platform_leg()), make_transmission(platform_mechanism()), MOTOR,
                      PlantParams(), q2_0=-4.0)


def test_step_is_cheap():
    """Median step well under 1 ms (the control period); ~90 us on an idle 2-core machine."""
    p = plant()
    p.reset(-2.27)
    times = []
    for i in range(600):
        t0 = time.perf_counter()
        p.step(9.37 if i < 200 else 0.0)
        times.append(time.perf_counter() - t0)
    assert float(np.median(times)) < 500e-6


def test_point_mass_limit_is_the_papers_simplified_model():
    """Negligible links, no rotor, lossless: stance obeys M (J q2_dd + J' q2_d^2) = tau_J/J - M g
    (evrr_model.md §4), integrated here independently with scipy."""
    from scipy.integrate import solve_ivp

    leg_p = LegParams(0.42, 0.42, 1e-6, 1e-6, 24.93, i1=0.0, i2=0.0)
    leg, mech = Leg(leg_p), make_transmission(platform_mechanism())
    motor = MotorModel(MotorParams(rotor_inertia=0.0))
    p = PlatformPlant(leg, mech, motor, PlantParams(**LOSSLESS), dt=1e-3)
    p.reset(-2.27)
    tau_m, M, g = 6.0, leg_p.total_mass, 9.81

    def rhs(_t, y):
        q, qd = y
        J, Jp = leg.com_jacobian(q), leg.com_jacobian_derivative(q)
        F = tau_m * mech.ratio(q) / J
        return [qd, ((F - M * g) / M - Jp * qd**2) / J]

    ref = solve_ivp(rhs, (0.0, 0.15), [-2.27, 0.0], rtol=1e-11, atol=1e-12)
    states = run(p, 150, tau_m)
    assert all(s.phase == "stance" for s in states)
    assert states[-1].q2 > -2.15  # it moved a good deal
    assert states[-1].q2 == pytest.approx(ref.y[0, -1], abs=1e-6)
    assert states[-1].q2_dot == pytest.approx(ref.y[1, -1], rel=1e-5)
