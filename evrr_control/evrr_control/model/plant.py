"""Higher-fidelity hybrid plant of the 1-DOF platform (evrr_model.md §4), for the simulated drive.

Coordinates: the knee angle q2 and the foot (ankle) height y_a above the ground; the hip slides on
the vertical track directly above the ankle (the platform keeps the leg in its vertical plane and
the ankle under the hip, also in flight).  Kinetic energy

    T = 1/2 M y_a_d^2 + M J(q2) y_a_d q2_d + 1/2 m(q2) q2_d^2,
    m(q2) = m_link(q2) + J_rotor k(q2)^2

(m_link: vertical and horizontal CoM motion of the links, their rotation as uniform rods, the
torso's vertical motion; the rotor's kinetic energy 1/2 J_rotor (k q2_d)^2, whose Lagrangian
term 1/2 m' q2_d^2 contains J_rotor k k' q2_d^2).  Potential M g (y_a + y_CoM(q2)).

Generalized forces on q2: the joint torque from the motor torque tau_m, k tau_m * eta when the
motor drives the joint (tau_m * q2_d >= 0) and k tau_m / eta when it is back-driven (the screw's
efficiency acts on the power flowing through it; the rotor's inertial torque is reflected
loss-free); the hard stops (stiff unilateral spring-dampers below q2_min and above q2_max); track
friction on the hip's vertical speed (viscous + smoothed Coulomb).

Phases:
- stance: y_a = 0 holds exactly (1 DOF); the ground force is the constraint force
  F_g = M (J q2_dd + J' q2_d^2 + g) - F_friction.  Take-off when F_g reaches zero (located within
  the substep by linear interpolation of F_g, the substep is re-integrated up to it).
- flight: 2 DOF (y_a, q2), the knee still actuated, the CoM ballistic (friction aside).
- touchdown: when the foot reaches the ground (located the same way) an impulse at the foot
  stops it (restitution ``ground_restitution``, 0 = plastic); the generalized momentum of q2,
  M J y_a_d + m q2_d, is conserved through the impulse, so the knee is jolted into flexion.

Integration: fixed-step RK4, ``params.substeps`` substeps per ``dt``, motor torque held over the
period; deterministic, pure-float inner loop (no arrays allocated per step).  For the 1 kHz
budget the right-hand side is fused (the leg's terms as polynomials in 1 + cos q2, k(q2)
inlined) and the substeps without a phase switch run in locals with the evaluation inlined; the
algorithm is unchanged, within 1e-9 of the reference it replaced over a whole jump
(tests/test_model_plant_reference.py keeps that reference).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .errors import ModelParameterError
from .leg import Leg
from .mechanism import FixedRatio, Transmission, make_transmission, ratio_function
from .motor import MotorModel
from .params import PLATFORM_1DOF, PlantParams, _positive, check_knee_angle

STANCE = "stance"
FLIGHT = "flight"
_MIN_BOUNCE_SPEED = 1e-3  # m/s: slower rebounds are treated as plastic (no Zeno bouncing)
_MAX_SWITCHES = 4  # phase switches allowed within one substep


@dataclass(slots=True)
class PlantState:
    """Plant state after a step.  Heights above the ground, m; velocities m/s and rad/s."""

    t: float
    q2: float
    q2_dot: float
    theta_m: float  # motor angle from the transmission, motor_angle(q2), homing applied
    omega_m: float  # k(q2) * q2_dot
    y_com: float
    y_com_dot: float
    hip_height: float
    in_contact: bool
    ground_force: float  # N, 0 in flight
    phase: str  # "stance" | "flight"
    at_hard_stop: bool
    foot_height: float = 0.0
    foot_velocity: float = 0.0
    joint_torque: float = 0.0  # N m, the motor's torque delivered at the knee (after efficiency)


class PlatformPlant:
    """The simulated platform: step(motor_torque) advances exactly dt."""

    def __init__(self, leg: Leg, transmission: Transmission, motor: MotorModel,
                 params: PlantParams, dt: float = 1e-3, q2_0: float = -2.27) -> None:
        self.leg = leg
        self.transmission = transmission
        self.motor = motor
        self.params = params
        self.dt = _positive("dt", dt)
        if self.dt > 0.1:
            raise ModelParameterError("dt", dt, "in (0, 0.1] s")
        self._h = self.dt / params.substeps
        self._n_sub = params.substeps
        self._terms = leg.make_plant_terms()
        self._ratio = ratio_function(transmission)
        self._M = leg.total_mass
        self._Mg = leg.total_mass * params.g
        self._Jr = motor.rotor_inertia
        self._eta = params.screw_efficiency
        self._inv_eta = 1.0 / params.screw_efficiency
        self._cv = params.track_viscous
        self._cc = params.track_coulomb
        self._v_eps = params.coulomb_velocity_scale
        self._q_min = params.q2_min
        self._q_max = params.q2_max
        self._k_hs = params.hard_stop_stiffness
        self._d_hs = params.hard_stop_damping
        self._e = params.ground_restitution
        self._accel, self._run, self._kin = self._build_accel()
        self.reset(q2_0)

    @classmethod
    def platform(cls, dt: float = 1e-3, q2_0: float = -2.27,
                 params: PlantParams | None = None) -> PlatformPlant:
        """The experiment's platform (§7) with the default motor."""
        return cls(Leg(PLATFORM_1DOF["leg"]()), make_transmission(PLATFORM_1DOF["mechanism"]()),
                   MotorModel(PLATFORM_1DOF["motor"]()),
                   params if params is not None else PLATFORM_1DOF["plant"](), dt, q2_0)

    # -- dynamics ---------------------------------------------------------------------------
    def _build_accel(self) -> tuple[Callable[[float, float, float, float, bool],
                                             tuple[float, float, float]],
                                    Callable[..., tuple[float, float, float, float, float,
                                                        float, int]],
                                    Callable[[float], tuple[float, float, float, float]]]:
        """The right-hand side as closures over constants: (accel, run, kin).

        Fused for the 1 kHz path: the leg's terms as polynomials in e = 1 + cos q2
        (Leg.plant_coefficients) and, for a ball screw on a crank (stroke_law) or a fixed
        ratio, k and k' inlined, so an evaluation is one cos, one sin, two sqrt and ~70 float
        operations with no call or tuple in between (the former calls into
        Leg.make_plant_terms and ratio_and_derivative, with the terms accel dropped, cost
        about as much again).  Other transmissions are called (ratio_and_derivative, or
        ratio and ratio_derivative).
        run integrates substeps of one phase with accel's stance / flight branch inlined (they
        must stay the same statements: the fast path and _advance then give the same numbers;
        one body for both phases measured within 3 % of a copy per phase); kin gives the reported
        kinematics (PlantState).
        """
        co = self.leg.plant_coefficients()
        L12, H0, H1, P0, Ps, K1, K2 = co.L12, co.H0, co.H1, co.P0, co.Ps, co.K1, co.K2
        N0, N1, N2, N3 = co.N0, co.N1, co.N2, co.N3
        dN2, dN3 = 2.0 * N2, 3.0 * N3  # N'(e) = N1 + dN2 e + dN3 e^2
        T0, Ts = L12 * P0, L12 * Ps  # L12 P = T0 + Ts e
        nL12, L4 = -L12, 4.0 * L12
        ratio = self._ratio
        law = getattr(self.transmission, "stroke_law", None)
        crank = law is not None
        fixed = not crank and isinstance(self.transmission, FixedRatio)
        k_fixed = self.transmission.k if fixed else 0.0
        A = B = C1 = nC1 = C2 = cd = sd = 0.0
        rotated = False
        if crank:
            # th = q2 + pi - delta: sin th = -sin(q2 - delta), cos th = -cos(q2 - delta);
            # k = c (B/2) sin th / L, k' = c (B/2) (cos th / L - (B/2) sin^2 th / L^3).
            A, B, c_mot, delta = law
            C1 = c_mot * 0.5 * B
            nC1, C2 = -C1, C1 * 0.5 * B
            cd, sd, rotated = math.cos(delta), math.sin(delta), delta != 0.0
        M, Mg, Jr, Jr2 = self._M, self._Mg, self._Jr, 2.0 * self._Jr
        g, m3, inv_m = self.params.g, co.m3, 1.0 / self._M
        eta, inv_eta = self._eta, self._inv_eta
        cv, cc, v_eps = self._cv, self._cc, self._v_eps
        q_min, q_max, k_hs, d_hs = self._q_min, self._q_max, self._k_hs, self._d_hs
        cos, sin, sqrt = math.cos, math.sin, math.sqrt

        def accel(q: float, qd: float, yad: float, tau_m: float,
                  flight: bool) -> tuple[float, float, float]:
            """(q2_dd, y_a_dd, ground force) at one state."""
            cq = cos(q)
            sq = sin(q)
            e = 1.0 + cq
            ih = 1.0 / sqrt(H0 + H1 * e)
            iH = ih * ih
            hp = nL12 * sq * ih
            t = (T0 + Ts * e) * iH
            g1 = ih * (K1 - t)  # M dy_CoM/de
            MJ = -sq * g1
            N = ((N3 * e + N2) * e + N1) * e + N0
            iH2 = iH * iH
            if crank:
                if rotated:  # cos, sin of (q2 - delta)
                    cth, sth = cq * cd + sq * sd, sq * cd - cq * sd
                else:
                    cth, sth = cq, sq
                iL2 = 1.0 / (A + B * cth)
                iL = sqrt(iL2)
                k = nC1 * sth * iL
                kp = -iL * (C1 * cth + C2 * sth * sth * iL2)
            elif fixed:
                k, kp = k_fixed, 0.0
            else:
                k, kp = ratio(q)
            m = N * iH2 + Jr * k * k
            dm = sq * iH2 * (L4 * N * iH - ((dN3 * e + dN2) * e + N1)) + Jr2 * k * kp
            tau = k * tau_m * (eta if tau_m * qd >= 0.0 else inv_eta)
            if q < q_min:
                t_hs = k_hs * (q_min - q) - d_hs * qd
                if t_hs > 0.0:
                    tau += t_hs
            elif q > q_max:
                t_hs = -k_hs * (q - q_max) - d_hs * qd
                if t_hs < 0.0:
                    tau += t_hs
            vh = yad + hp * qd  # hip vertical speed
            f_fr = -(cv * vh + cc * vh / (abs(vh) + v_eps))
            qd2 = qd * qd
            fq = tau + f_fr * hp - g * MJ - 0.5 * dm * qd2
            MJp = sq * sq * (nL12 * ih * iH * (K2 - 3.0 * t)) - cq * g1  # M dJ/dq2
            if not flight:
                qdd = fq / m
                return qdd, 0.0, MJ * qdd + MJp * qd2 + Mg - f_fr
            fy = f_fr - Mg - MJp * qd2
            inv_det = 1.0 / (M * m - MJ * MJ)
            return (M * fq - MJ * fy) * inv_det, (m * fy - MJ * fq) * inv_det, 0.0

        consts = (H0, H1, K1, K2, N0, N1, N2, N3, dN2, dN3, T0, Ts, nL12, L4, crank, fixed,
                  k_fixed, rotated, A, B, C1, nC1, C2, cd, sd, M, Mg, Jr, Jr2, g, eta, inv_eta,
                  cv, cc, v_eps, q_min, q_max, k_hs, d_hs)

        def run(flight: bool, q: float, qd: float, ya: float, yad: float, a1: float,
                fg0: float, h: float, tau_m: float,
                n: int) -> tuple[float, float, float, float, float, float, int]:
            """Up to n RK4 substeps of one phase; returns (q, qd, ya, yad, a1, fg0, substeps
            left).  Stance (flight False; ya = yad = 0, returned as given): from (q, qd) whose
            first stage (q2_dd a1, ground force fg0) is known, the end of a substep evaluated
            for the take-off test and returned as the next first stage; stops before a substep
            that starts or ends with the ground force <= 0 (take-off).  Flight (a1, fg0 unused):
            stops before a substep that ends below the ground (touchdown).  _advance redoes the
            substep it stopped before and locates the event.

            The right-hand side is accel's stance / flight branch, statement for statement (the
            same numbers), written once inside a loop over the stages and with every constant
            a local: no call per evaluation.
            """
            (H0, H1, K1, K2, N0, N1, N2, N3, dN2, dN3, T0, Ts, nL12, L4, crank, fixed,
             k_fixed, rotated, A, B, C1, nC1, C2, cd, sd, M, Mg, Jr, Jr2, g, eta, inv_eta,
             cv, cc, v_eps, q_min, q_max, k_hs, d_hs) = consts
            hh = 0.5 * h
            s = h / 6.0
            b = b1 = a2 = b2 = a3 = b3 = qd2 = qd3 = yds = yd2 = yd3 = fg1 = 0.0
            while n:
                if flight:
                    qs, qds, yds = q, qd, yad  # stage 1
                    stage = 1
                elif fg0 > 0.0:
                    qs, qds = q + hh * qd, qd + hh * a1  # stage 2 (stage 1 known)
                    stage = 2
                else:
                    break
                while True:
                    cq = cos(qs)
                    sq = sin(qs)
                    e = 1.0 + cq
                    ih = 1.0 / sqrt(H0 + H1 * e)
                    iH = ih * ih
                    hp = nL12 * sq * ih
                    t = (T0 + Ts * e) * iH
                    g1 = ih * (K1 - t)
                    MJ = -sq * g1
                    N = ((N3 * e + N2) * e + N1) * e + N0
                    iH2 = iH * iH
                    if crank:
                        if rotated:
                            cth, sth = cq * cd + sq * sd, sq * cd - cq * sd
                        else:
                            cth, sth = cq, sq
                        iL2 = 1.0 / (A + B * cth)
                        iL = sqrt(iL2)
                        k = nC1 * sth * iL
                        kp = -iL * (C1 * cth + C2 * sth * sth * iL2)
                    elif fixed:
                        k, kp = k_fixed, 0.0
                    else:
                        k, kp = ratio(qs)
                    m = N * iH2 + Jr * k * k
                    dm = sq * iH2 * (L4 * N * iH - ((dN3 * e + dN2) * e + N1)) + Jr2 * k * kp
                    tau = k * tau_m * (eta if tau_m * qds >= 0.0 else inv_eta)
                    if qs < q_min:
                        t_hs = k_hs * (q_min - qs) - d_hs * qds
                        if t_hs > 0.0:
                            tau += t_hs
                    elif qs > q_max:
                        t_hs = -k_hs * (qs - q_max) - d_hs * qds
                        if t_hs < 0.0:
                            tau += t_hs
                    vh = yds + hp * qds if flight else hp * qds
                    f_fr = -(cv * vh + cc * vh / (abs(vh) + v_eps))
                    qdsq = qds * qds
                    fq = tau + f_fr * hp - g * MJ - 0.5 * dm * qdsq
                    if flight:
                        MJp = sq * sq * (nL12 * ih * iH * (K2 - 3.0 * t)) - cq * g1
                        fy = f_fr - Mg - MJp * qdsq
                        inv_det = 1.0 / (M * m - MJ * MJ)
                        a = (M * fq - MJ * fy) * inv_det
                        b = (m * fy - MJ * fq) * inv_det
                        if stage == 1:
                            a1, b1 = a, b
                            qs, qds, yds = q + hh * qd, qd + hh * a, yad + hh * b
                        elif stage == 2:
                            a2, b2, qd2, yd2 = a, b, qds, yds
                            qs, qds, yds = q + hh * qds, qd + hh * a, yad + hh * b
                        elif stage == 3:
                            a3, b3, qd3, yd3 = a, b, qds, yds
                            qs, qds, yds = q + h * qds, qd + h * a, yad + h * b
                        else:
                            break
                    else:
                        a = fq / m
                        if stage == 2:
                            a2, qd2 = a, qds
                            qs, qds = q + hh * qds, qd + hh * a
                        elif stage == 3:
                            a3, qd3 = a, qds
                            qs, qds = q + h * qds, qd + h * a
                        elif stage == 4:  # the substep's end, evaluated next
                            qs = q + s * (qd + 2.0 * qd2 + 2.0 * qd3 + qds)
                            qds = qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a)
                        else:
                            MJp = sq * sq * (nL12 * ih * iH * (K2 - 3.0 * t)) - cq * g1
                            fg1 = MJ * a + MJp * qdsq + Mg - f_fr
                            break
                    stage += 1
                if flight:
                    ya1 = ya + s * (yad + 2.0 * yd2 + 2.0 * yd3 + yds)
                    if ya1 < 0.0:
                        break  # touchdown inside this substep
                    q, qd, ya, yad = (q + s * (qd + 2.0 * qd2 + 2.0 * qd3 + qds),
                                      qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a), ya1,
                                      yad + s * (b1 + 2.0 * b2 + 2.0 * b3 + b))
                else:
                    if fg1 <= 0.0:
                        break  # take-off inside this substep
                    q, qd, a1, fg0 = qs, qds, a, fg1
                n -= 1
            return q, qd, ya, yad, a1, fg0, n

        def kin(q: float) -> tuple[float, float, float, float]:
            """(y_CoM above the foot, J, hip height above the foot, k) at q2."""
            cq = cos(q)
            sq = sin(q)
            e = 1.0 + cq
            H = H0 + H1 * e
            ih = 1.0 / sqrt(H)
            if crank:
                if rotated:
                    cth, sth = cq * cd + sq * sd, sq * cd - cq * sd
                else:
                    cth, sth = cq, sq
                k = nC1 * sth / sqrt(A + B * cth)
            elif fixed:
                k = k_fixed
            else:
                k = ratio(q)[0]
            return ((P0 + Ps * e + m3 * H) * ih * inv_m,
                    -sq * ih * (K1 - (T0 + Ts * e) * ih * ih) * inv_m, H * ih, k)

        return accel, run, kin

    def _rk4_stance(self, q: float, qd: float, h: float, tau_m: float,
                    a1: float) -> tuple[float, float]:
        """One RK4 step of the constrained (stance) ODE; a1 is q2_dd at the start."""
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

    def _rk4_flight(self, q: float, qd: float, ya: float, yad: float, h: float, tau_m: float,
                    a1: float, b1: float) -> tuple[float, float, float, float]:
        """One RK4 step of the flight ODE; (a1, b1) are (q2_dd, y_a_dd) at the start."""
        acc = self._accel
        hh = 0.5 * h
        q2, qd2, yd2 = q + hh * qd, qd + hh * a1, yad + hh * b1  # no force depends on y_a
        a2, b2, _ = acc(q2, qd2, yd2, tau_m, True)
        q3, qd3, yd3 = q + hh * qd2, qd + hh * a2, yad + hh * b2
        a3, b3, _ = acc(q3, qd3, yd3, tau_m, True)
        q4, qd4, yd4 = q + h * qd3, qd + h * a3, yad + h * b3
        a4, b4, _ = acc(q4, qd4, yd4, tau_m, True)
        s = h / 6.0
        return (q + s * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4),
                qd + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
                ya + s * (yad + 2.0 * yd2 + 2.0 * yd3 + yd4),
                yad + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4))

    def _substeps(self, h: float, tau_m: float, n: int) -> int:
        """Up to n substeps of the current phase with the state in locals (run): _advance's
        branch, the same arithmetic, without its per-substep calls, tuples and attribute
        traffic.  Stops before a substep with a phase switch and returns how many substeps
        are left: _advance takes that one from the same state (in stance its first stage is
        handed over in _k1) and locates the take-off or touchdown."""
        q, qd = self._q, self._qd
        stance = self._contact
        a1 = fg0 = 0.0
        if stance:
            if self._k1 is not None:
                a1, fg0 = self._k1
            else:
                a1, _, fg0 = self._accel(q, qd, 0.0, tau_m, False)
        self._q, self._qd, self._ya, self._yad, a1, fg0, n = self._run(
            not stance, q, qd, self._ya, self._yad, a1, fg0, h, tau_m, n)
        if stance:
            self._k1 = (a1, fg0)
        return n

    def _touchdown(self, q: float, qd: float, yad: float) -> None:
        """Foot impulse at the ground; conserves the q2 momentum M J y_a_d + m q2_d."""
        _, J, _, _, _, m_link, _ = self._terms(q)
        k, _ = self._ratio(q)
        m = m_link + self._Jr * k * k
        yad_after = -self._e * yad if yad < 0.0 else yad
        if yad_after < _MIN_BOUNCE_SPEED:
            yad_after = 0.0
        self._qd = qd + self._M * J * (yad - yad_after) / m
        self._q = q
        self._ya = 0.0
        self._yad = yad_after
        self._contact = yad_after == 0.0

    def _advance(self, h: float, tau_m: float, depth: int = 0) -> None:
        """Advance one substep of length h, handling take-off and touchdown inside it.

        depth bounds the phase switches within one substep (no endless chattering).  In stance
        the evaluation at the end of a substep (needed for the take-off test) is kept as the
        next substep's first RK4 stage.
        """
        q, qd, ya, yad = self._q, self._qd, self._ya, self._yad
        if self._contact:
            if self._k1 is not None:
                a1, fg0 = self._k1
            else:
                a1, _, fg0 = self._accel(q, qd, 0.0, tau_m, False)
            self._k1 = None
            if fg0 <= 0.0 and depth < _MAX_SWITCHES:  # the ground cannot pull: leave it now
                self._contact = False
                self._advance(h, tau_m, depth + 1)
                return
            q1, qd1 = self._rk4_stance(q, qd, h, tau_m, a1)
            a_end, _, fg1 = self._accel(q1, qd1, 0.0, tau_m, False)
            if fg1 > 0.0 or fg0 <= 0.0:
                self._q, self._qd = q1, qd1
                self._k1 = (a_end, fg1)
                return
            # Take-off inside the substep: integrate up to F_g = 0, then fly the rest.
            s = fg0 / (fg0 - fg1)
            self._q, self._qd = self._rk4_stance(q, qd, s * h, tau_m, a1)
            self._ya, self._yad = 0.0, 0.0
            self._contact = False
            rest = (1.0 - s) * h
            if rest > 0.0:
                self._advance(rest, tau_m, depth + 1)
            return
        a1, b1, _ = self._accel(q, qd, yad, tau_m, True)
        q1, qd1, ya1, yad1 = self._rk4_flight(q, qd, ya, yad, h, tau_m, a1, b1)
        if ya1 >= 0.0 or depth >= _MAX_SWITCHES:
            self._q, self._qd, self._ya, self._yad = q1, qd1, ya1, yad1
            return
        # Touchdown inside the substep: fly up to y_a = 0, apply the impact, continue.
        s = ya / (ya - ya1) if ya > 0.0 else 0.0
        q_td, qd_td, _, yad_td = self._rk4_flight(q, qd, ya, yad, s * h, tau_m, a1, b1)
        self._touchdown(q_td, qd_td, min(yad_td, 0.0))
        rest = (1.0 - s) * h
        if rest > 0.0:
            self._advance(rest, tau_m, depth + 1)

    # -- public API -----------------------------------------------------------------------------
    def reset(self, q2: float, q2_dot: float = 0.0, foot_height: float = 0.0,
              foot_velocity: float = 0.0, t: float = 0.0) -> PlantState:
        """Place the leg at (q2, q2_dot); foot on the ground (stance) unless foot_height > 0."""
        self._q = check_knee_angle("q2", q2)
        if not math.isfinite(q2_dot):
            raise ModelParameterError("q2_dot", q2_dot, "a finite number (rad/s)")
        if not (math.isfinite(foot_height) and foot_height >= 0.0):
            raise ModelParameterError("foot_height", foot_height, ">= 0 m")
        if not math.isfinite(foot_velocity):
            raise ModelParameterError("foot_velocity", foot_velocity, "a finite number (m/s)")
        self._qd = float(q2_dot)
        self._ya = float(foot_height)
        self._yad = float(foot_velocity) if foot_height > 0.0 else 0.0
        self._contact = foot_height == 0.0
        self._t = float(t)
        self._last_tau_m = 0.0
        self._k1: tuple[float, float] | None = None
        self._state = self._make_state(0.0)
        return self._state

    def step(self, motor_torque: float) -> PlantState:
        """Hold motor_torque (N m at the motor shaft) for dt; return the new state.

        The torque is applied as given: envelope and current limits belong to the drive
        (MotorModel.achievable_current / max_torque).
        """
        tau_m = float(motor_torque)
        if not math.isfinite(tau_m):
            raise ModelParameterError("motor_torque", motor_torque, "a finite number (N m)")
        if tau_m != self._last_tau_m:
            self._k1 = None  # the cached first stage was computed with the old torque
        self._last_tau_m = tau_m
        h = self._h
        n = self._n_sub
        while n:
            # Substeps without a phase switch in locals; the one with a switch by _advance.
            n = self._substeps(h, tau_m, n)
            if n:
                self._advance(h, tau_m)
                n -= 1
        self._t += self.dt
        self._state = self._make_state(tau_m)
        return self._state

    @property
    def state(self) -> PlantState:
        return self._state

    def _make_state(self, tau_m: float) -> PlantState:
        q, qd, ya, yad, contact = self._q, self._qd, self._ya, self._yad, self._contact
        ycom, J, h, k = self._kin(q)
        tau_j = k * tau_m * (self._eta if tau_m * qd >= 0.0 else self._inv_eta)  # as accel's
        if contact:
            # After a stance substep the cache holds accel's ground force at this very state
            # (same inputs, same number): no evaluation of its own.
            k1 = self._k1
            f_g = k1[1] if k1 is not None else self._accel(q, qd, 0.0, tau_m, False)[2]
            if f_g < 0.0:
                f_g = 0.0
        else:
            f_g = 0.0
        # positional: a keyword call of the 15-field dataclass costs twice as much
        return PlantState(
            self._t, q, qd, float(self.transmission.motor_angle(q)), k * qd, ya + ycom,
            yad + J * qd, ya + h, contact, f_g, STANCE if contact else FLIGHT,
            q < self._q_min or q > self._q_max, ya, yad, tau_j)

    def energy(self) -> float:
        """Total mechanical energy (J): links, torso and rotor kinetic energy, gravity, and the
        hard stops' spring energy.  Ground at y = 0."""
        q, qd, ya, yad = self._q, self._qd, self._ya, self._yad
        ycom, J, _, _, _, m_link, _ = self._terms(q)
        k, _ = self._ratio(q)
        M = self._M
        m = m_link + self._Jr * k * k
        kinetic = 0.5 * M * yad * yad + M * J * yad * qd + 0.5 * m * qd * qd
        potential = self._Mg * (ya + ycom)
        if q < self._q_min:
            potential += 0.5 * self._k_hs * (self._q_min - q) ** 2
        elif q > self._q_max:
            potential += 0.5 * self._k_hs * (q - self._q_max) ** 2
        return kinetic + potential

    @property
    def takeoff_energy(self) -> float:
        """W = 1/2 M y_CoM_d^2 + M g y_CoM of the current state (paper Eq. 13)."""
        s = self._state
        return 0.5 * self._M * s.y_com_dot**2 + self._Mg * s.y_com

    def __repr__(self) -> str:
        return (f"PlatformPlant(dt={self.dt}, substeps={self._n_sub}, "
                f"transmission={self.transmission!r})")
