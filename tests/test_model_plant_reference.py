"""The fused plant integrator against a copy of the reference one it replaced (commit 3aafb16).

PlatformPlant's right-hand side was rewritten for the 1 kHz budget (issue 10): the leg's terms
as polynomials in 1 + cos q2 (Leg.plant_coefficients), k(q2) and k'(q2) inlined, the stance
and flight substeps run in locals with the evaluation inlined.  The algorithm is the same
(fixed-step RK4, substeps, the same event location), so over a whole simulated jump - the
positioning hold, the burst, take-off, flight, touchdown, the knee sinking into its lower hard
stop and out again - every reported quantity must stay within 1e-9 of the reference algorithm
kept verbatim below, and every phase switch must fall in the same step.  The reference takes
the leg's terms and k(q2), k'(q2) as it did then, from Leg.make_plant_terms and
mechanism.ratio_function (BallScrewCrank.ratio_and_derivative), both unchanged since 3aafb16 and
off the fused path (the plant still uses them for the touchdown impulse and energy()).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields

import pytest
from evrr_control.model import (
    BallScrewParams,
    FixedRatio,
    FixedRatioParams,
    Leg,
    LegParams,
    MotorModel,
    PlantParams,
    make_transmission,
    platform_leg,
    platform_mechanism,
)
from evrr_control.model.mechanism import ratio_function
from evrr_control.model.plant import PlantState, PlatformPlant

from tests.test_model_plant import MOTOR

TOL = 1e-9  # |new - reference| <= TOL * max(1, |reference|), every field, every step
STEPS = 1500  # 1.5 s at 1 kHz: hold, burst, flight, landing, the lower stop


# ---------------------------------------------------------------- the reference (verbatim)
class ReferencePlant:
    """PlatformPlant's integration as of 3aafb16: RK4, substeps, event location by linear
    interpolation of F_g / y_a, the same PlantState."""

    def __init__(self, leg: Leg, transmission, motor: MotorModel, params: PlantParams,
                 dt: float = 1e-3) -> None:
        self.leg, self.transmission, self.params, self.dt = leg, transmission, params, dt
        self._h = dt / params.substeps
        self._n_sub = params.substeps
        self._terms = leg.make_plant_terms()
        self._ratio = ratio_function(transmission)
        self._M = leg.total_mass
        self._Mg = leg.total_mass * params.g
        self._Jr = motor.rotor_inertia
        self._eta = params.screw_efficiency
        self._inv_eta = 1.0 / params.screw_efficiency
        self._cv, self._cc = params.track_viscous, params.track_coulomb
        self._v_eps = params.coulomb_velocity_scale
        self._q_min, self._q_max = params.q2_min, params.q2_max
        self._k_hs, self._d_hs = params.hard_stop_stiffness, params.hard_stop_damping
        self._e = params.ground_restitution
        self._accel = self._build_accel()

    def _build_accel(self):
        terms, ratio = self._terms, self._ratio
        M, Mg, Jr = self._M, self._Mg, self._Jr
        eta, inv_eta = self._eta, self._inv_eta
        cv, cc, v_eps = self._cv, self._cc, self._v_eps
        q_min, q_max, k_hs, d_hs = self._q_min, self._q_max, self._k_hs, self._d_hs

        def accel(q, qd, yad, tau_m, flight):
            _, J, Jp, _, hp, m_link, dm_link = terms(q)
            k, kp = ratio(q)
            m = m_link + Jr * k * k
            dm = dm_link + 2.0 * Jr * k * kp
            tau_j = k * tau_m * (eta if tau_m * qd >= 0.0 else inv_eta)
            tau = tau_j
            if q < q_min:
                t_hs = k_hs * (q_min - q) - d_hs * qd
                if t_hs > 0.0:
                    tau += t_hs
            elif q > q_max:
                t_hs = -k_hs * (q - q_max) - d_hs * qd
                if t_hs < 0.0:
                    tau += t_hs
            vh = yad + hp * qd
            f_fr = -(cv * vh + cc * vh / (abs(vh) + v_eps))
            MJ = M * J
            qd2 = qd * qd
            fq = tau + f_fr * hp - Mg * J - 0.5 * dm * qd2
            if not flight:
                qdd = fq / m
                return qdd, 0.0, MJ * qdd + M * Jp * qd2 + Mg - f_fr, tau_j
            fy = f_fr - Mg - M * Jp * qd2
            inv_det = 1.0 / (M * m - MJ * MJ)
            return (M * fq - MJ * fy) * inv_det, (m * fy - MJ * fq) * inv_det, 0.0, tau_j

        return accel

    def _rk4_stance(self, q, qd, h, tau_m, a1):
        acc = self._accel
        hh = 0.5 * h
        q2, qd2 = q + hh * qd, qd + hh * a1
        a2 = acc(q2, qd2, 0.0, tau_m, False)[0]
        q3, qd3 = q + hh * qd2, qd + hh * a2
        a3 = acc(q3, qd3, 0.0, tau_m, False)[0]
        q4, qd4 = q + h * qd3, qd + h * a3
        a4 = acc(q4, qd4, 0.0, tau_m, False)[0]
        s = h / 6.0
        return (q + s * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4),
                qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4))

    def _rk4_flight(self, q, qd, ya, yad, h, tau_m, a1, b1):
        acc = self._accel
        hh = 0.5 * h
        q2, qd2, yd2 = q + hh * qd, qd + hh * a1, yad + hh * b1
        a2, b2, _, _ = acc(q2, qd2, yd2, tau_m, True)
        q3, qd3, yd3 = q + hh * qd2, qd + hh * a2, yad + hh * b2
        a3, b3, _, _ = acc(q3, qd3, yd3, tau_m, True)
        q4, qd4, yd4 = q + h * qd3, qd + h * a3, yad + h * b3
        a4, b4, _, _ = acc(q4, qd4, yd4, tau_m, True)
        s = h / 6.0
        return (q + s * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4),
                qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
                ya + s * (yad + 2.0 * yd2 + 2.0 * yd3 + yd4),
                yad + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4))

    def _touchdown(self, q, qd, yad):
        _, J, _, _, _, m_link, _ = self._terms(q)
        k, _ = self._ratio(q)
        m = m_link + self._Jr * k * k
        yad_after = -self._e * yad if yad < 0.0 else yad
        if yad_after < 1e-3:
            yad_after = 0.0
        self._qd = qd + self._M * J * (yad - yad_after) / m
        self._q = q
        self._ya = 0.0
        self._yad = yad_after
        self._contact = yad_after == 0.0

    def _advance(self, h, tau_m, depth=0):
        q, qd, ya, yad = self._q, self._qd, self._ya, self._yad
        if self._contact:
            if self._k1 is not None:
                a1, fg0 = self._k1
            else:
                a1, _, fg0, _ = self._accel(q, qd, 0.0, tau_m, False)
            self._k1 = None
            if fg0 <= 0.0 and depth < 4:
                self._contact = False
                self._advance(h, tau_m, depth + 1)
                return
            q1, qd1 = self._rk4_stance(q, qd, h, tau_m, a1)
            a_end, _, fg1, _ = self._accel(q1, qd1, 0.0, tau_m, False)
            if fg1 > 0.0 or fg0 <= 0.0:
                self._q, self._qd = q1, qd1
                self._k1 = (a_end, fg1)
                return
            s = fg0 / (fg0 - fg1)
            self._q, self._qd = self._rk4_stance(q, qd, s * h, tau_m, a1)
            self._ya, self._yad = 0.0, 0.0
            self._contact = False
            rest = (1.0 - s) * h
            if rest > 0.0:
                self._advance(rest, tau_m, depth + 1)
            return
        a1, b1, _, _ = self._accel(q, qd, yad, tau_m, True)
        q1, qd1, ya1, yad1 = self._rk4_flight(q, qd, ya, yad, h, tau_m, a1, b1)
        if ya1 >= 0.0 or depth >= 4:
            self._q, self._qd, self._ya, self._yad = q1, qd1, ya1, yad1
            return
        s = ya / (ya - ya1) if ya > 0.0 else 0.0
        q_td, qd_td, _, yad_td = self._rk4_flight(q, qd, ya, yad, s * h, tau_m, a1, b1)
        self._touchdown(q_td, qd_td, min(yad_td, 0.0))
        rest = (1.0 - s) * h
        if rest > 0.0:
            self._advance(rest, tau_m, depth + 1)

    def reset(self, q2, q2_dot=0.0, foot_height=0.0, foot_velocity=0.0):
        self._q, self._qd = float(q2), float(q2_dot)
        self._ya = float(foot_height)
        self._yad = float(foot_velocity) if foot_height > 0.0 else 0.0
        self._contact = foot_height == 0.0
        self._t = 0.0
        self._last_tau_m = 0.0
        self._k1 = None
        self.state = self._make_state(0.0)
        return self.state

    def step(self, motor_torque):
        tau_m = float(motor_torque)
        if tau_m != self._last_tau_m:
            self._k1 = None
        self._last_tau_m = tau_m
        for _ in range(self._n_sub):
            self._advance(self._h, tau_m)
        self._t += self.dt
        self.state = self._make_state(tau_m)
        return self.state

    def _make_state(self, tau_m):
        q, qd, ya, yad = self._q, self._qd, self._ya, self._yad
        ycom, J, _, h, _, _, _ = self._terms(q)
        k, _ = self._ratio(q)
        if self._contact:
            _, _, f_g, tau_j = self._accel(q, qd, 0.0, tau_m, False)
            if f_g < 0.0:
                f_g = 0.0
        else:
            f_g = 0.0
            tau_j = self._accel(q, qd, yad, tau_m, True)[3]
        return PlantState(
            t=self._t, q2=q, q2_dot=qd,
            theta_m=float(self.transmission.motor_angle(q)), omega_m=k * qd,
            y_com=ya + ycom, y_com_dot=yad + J * qd, hip_height=ya + h,
            in_contact=self._contact, ground_force=f_g,
            phase="stance" if self._contact else "flight",
            at_hard_stop=q < self._q_min or q > self._q_max,
            foot_height=ya, foot_velocity=yad, joint_torque=tau_j,
        )


# ---------------------------------------------------------------- the jump
def jump_controller() -> Callable[[PlantState, float], float]:
    """Positioning (-2.0 -> -2.27 rad: gravity feed-forward + PD), at 0.3 s the burst (92 A
    at the motor, clipped by the envelope) until take-off, a flight PD to -1.2 rad, and after
    touchdown a soft knee that sinks into the lower hard stop."""
    flown = [False]

    def torque(s: PlantState, t: float) -> float:
        if t < 0.3:
            q_ref = -2.0 - 0.27 * min(t / 0.2, 1.0)
            tau = 1.9 + 40.0 * (q_ref - s.q2) - 1.2 * s.q2_dot
        elif not flown[0] and s.in_contact:
            tau = min(MOTOR.kt * 92.0, MOTOR.max_torque(s.omega_m))
        else:
            flown[0] = True
            if s.in_contact:
                tau = 0.3 + 3.0 * (-1.2 - s.q2) - 0.1 * s.q2_dot
            else:
                tau = 1.0 + 15.0 * (-1.2 - s.q2) - 0.5 * s.q2_dot
        return max(-9.37, min(9.37, tau))

    return torque


def run_pair(leg: Leg, transmission, params: PlantParams, q2_0: float = -2.0):
    """The same closed-loop jump on both plants; each plant's controller sees its own state."""
    new = PlatformPlant(leg, transmission, MOTOR, params, dt=1e-3, q2_0=q2_0)
    ref = ReferencePlant(leg, transmission, MOTOR, params)
    new.reset(q2_0)
    ref.reset(q2_0)
    c_new, c_ref = jump_controller(), jump_controller()
    pairs = []
    for i in range(STEPS):
        t = i * 1e-3
        pairs.append((new.step(c_new(new.state, t)), ref.step(c_ref(ref.state, t))))
    return pairs


def assert_within_reference(pairs) -> float:
    """Every field of every step within TOL (relative above 1); returns the worst ratio."""
    worst = 0.0
    for i, (a, b) in enumerate(pairs):
        for f in fields(PlantState):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(y, float):
                err = abs(x - y) / max(1.0, abs(y))
                assert err <= TOL, f"step {i}: {f.name} = {x!r}, reference {y!r}"
                worst = max(worst, err / TOL)
            else:
                assert x == y, f"step {i}: {f.name} = {x!r}, reference {y!r}"
    return worst


def events(pairs) -> dict[str, list[int]]:
    ref = [b for _, b in pairs]
    out: dict[str, list[int]] = {"take_off": [], "touchdown": [], "stop_in": [], "stop_out": []}
    for i in range(1, len(ref)):
        if ref[i - 1].in_contact and not ref[i].in_contact:
            out["take_off"].append(i)
        if not ref[i - 1].in_contact and ref[i].in_contact:
            out["touchdown"].append(i)
        if not ref[i - 1].at_hard_stop and ref[i].at_hard_stop:
            out["stop_in"].append(i)
        if ref[i - 1].at_hard_stop and not ref[i].at_hard_stop:
            out["stop_out"].append(i)
    return out


class OnlyTheProtocol:
    """A ball screw seen through the Transmission protocol alone (no stroke_law, no
    ratio_and_derivative): the plant calls ratio / ratio_derivative."""

    def __init__(self, inner) -> None:
        self._inner = inner

    def ratio(self, q2):
        return self._inner.ratio(q2)

    def ratio_derivative(self, q2):
        return self._inner.ratio_derivative(q2)

    def motor_angle(self, q2):
        return self._inner.motor_angle(q2)

    def joint_angle(self, theta_m):
        return self._inner.joint_angle(theta_m)


def test_the_platform_jump_matches_the_reference_integration():
    pairs = run_pair(Leg(platform_leg()), make_transmission(platform_mechanism()),
                     PlantParams())
    ev = events(pairs)
    # the run covers what the plant must get right: a stance hold, the take-off and the
    # touchdown located inside substeps, flight, the lower hard stop reached and left
    assert all(b.in_contact for _, b in pairs[:300])
    assert len(ev["take_off"]) == 1 and len(ev["touchdown"]) == 1
    assert 300 < ev["take_off"][0] < ev["touchdown"][0]
    assert ev["stop_in"] and ev["stop_out"] and ev["stop_in"][0] > ev["touchdown"][0]
    assert max(b.foot_height for _, b in pairs) > 0.05
    assert assert_within_reference(pairs) <= 1.0


@pytest.mark.parametrize("case", ["fixed_ratio", "protocol_only", "asymmetric_rotated_bouncy"])
def test_other_plants_match_the_reference_integration(case):
    leg, tr, params = Leg(platform_leg()), make_transmission(platform_mechanism()), {}
    if case == "fixed_ratio":
        tr = FixedRatio(FixedRatioParams(22.0))
    elif case == "protocol_only":
        tr = OnlyTheProtocol(tr)
    else:
        # l1 != l2 (no cancellation at full flexion), a crank assembled 0.2 rad off (the
        # rotated k(q2) path), a foot that bounces (restitution 0.3)
        leg = Leg(LegParams(l1=0.38, l2=0.46, m1=3.16, m2=1.77, m3=20.0))
        tr = make_transmission(BallScrewParams(r=0.047, S0=0.259, Q=0.01, delta_theta=0.2))
        params = {"ground_restitution": 0.3}
    pairs = run_pair(leg, tr, PlantParams(**params))
    ev = events(pairs)
    assert ev["take_off"] and ev["touchdown"]
    assert assert_within_reference(pairs) <= 1.0
